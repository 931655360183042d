"""What every tabular level shares: the training/evaluation loop, greedy rollouts, exact evaluation, saving.

A tabular learner is any class ``Learner(cfg, model, potential, shaping_gamma, return_invariant, rng)`` with
``train(n_steps)``, ``output_q()``, ``tables()`` and ``episodes()`` (see :class:`multinav.tabular.q_learning.QLearning`).
"""

from __future__ import annotations

from typing import Iterator

import numba
import numpy as np

from multinav.evaluation import TABULAR_COLUMNS, EvaluationLog, atomic_write_text, save_arrays
from multinav.levels import LevelContext, LevelResult
from multinav.shaping import shape_level
from multinav.tabular.q_learning import sample_outcome
from multinav.tabular.value_iteration import exact_episode, greedy_policy, value_iteration


@numba.njit(cache=True)
def greedy_rollouts(next_state, cdf, reward, terminal, start_cdf, time_limit, policy, gamma, n_episodes, rng):
    """Episodes of a deterministic policy on the model: (lengths, discounted true returns, successes)."""
    lengths = np.zeros(n_episodes)
    returns = np.zeros(n_episodes)
    successes = np.zeros(n_episodes)
    for e in range(n_episodes):
        s = sample_outcome(start_cdf, rng.random())
        discount = 1.0
        for k in range(time_limit):
            a = policy[s]
            o = sample_outcome(cdf[s, a], rng.random())
            returns[e] += discount * reward[s, a, o]
            discount *= gamma
            lengths[e] = k + 1
            if terminal[s, a, o]:
                successes[e] = 1.0
                break
            s = next_state[s, a, o]
    return lengths, returns, successes


def exploring_start_distribution(env) -> np.ndarray:
    """Uniform over the states of a product env's model a training episode can be in (reachable from its start,
    not terminal) whose automaton state is not the failure sink: from the sink the task cannot be completed, so
    nothing is learned there that the level below could use."""
    model, dfa = env.model, env.task.dfa
    live = model.reachable.copy()
    if dfa.sink is not None:
        live &= np.arange(model.n_states) % dfa.n_states != dfa.sink  # product ids are inner_id·|Q| + q
    return live / live.sum()


def tabular_learner(learner_class, level, env, potential, rng: np.random.Generator):
    """The level's learner on its product model; with a potential, the shaped level as the registry builds it (the
    kernel reads Φ by state id, γ and the return-invariant flag off it). With ``exploring_starts`` the learner's
    model starts its episodes from :func:`exploring_start_distribution`; evaluation keeps the level's start."""
    cfg = level.algorithm
    model = env.model
    if getattr(cfg, "exploring_starts", False):
        model = model.with_start(exploring_start_distribution(env))
    if potential is None:
        return learner_class(cfg, model, None, cfg.gamma, False, rng)
    shaped = shape_level(env, potential, level.shaping, cfg.gamma)
    return learner_class(cfg, model, shaped.potential_table(), shaped.gamma, shaped.return_invariant, rng)


def evaluated_training(learner, model, level, eval_rng: np.random.Generator, step_offset: int) -> Iterator[dict]:
    """Train to ``total_steps``, evaluating the output policy at step 0 and every ``evaluation.interval`` steps
    (greedy rollouts, and exactly on the model against the level's optimum): one row per evaluation. Only the
    compiled kernels and the numpy between them run here (``bench tabular`` times this loop alone)."""
    cfg = level.algorithm
    _, q_star = value_iteration(model, cfg.gamma)
    optimal_length, optimal_value, _ = exact_episode(model, greedy_policy(q_star), cfg.gamma)

    def evaluate(step: int) -> dict:
        policy = greedy_policy(learner.output_q())
        lengths, returns, successes = greedy_rollouts(
            model.next_state, model.cdf, model.reward, model.terminal, model.start_cdf, model.time_limit, policy,
            cfg.gamma, level.evaluation.episodes, eval_rng)
        exact_length, exact_value, _ = exact_episode(model, policy, cfg.gamma)
        return {
            "step": step, "total_step": step + step_offset,
            "length_mean": float(lengths.mean()), "length_std": float(lengths.std()),
            "success_rate": float(successes.mean()), "return_mean": float(returns.mean()),
            "exact_length": exact_length, "optimal_length": optimal_length,
            "exact_value": exact_value, "optimal_value": optimal_value,
        }

    interval, total = level.evaluation.interval, cfg.total_steps
    yield evaluate(0)
    while learner.t < total:
        learner.train(min(interval - learner.t % interval, total - learner.t))
        yield evaluate(learner.t)


def run_tabular_level(ctx: LevelContext, learner_class) -> LevelResult:
    """Train a tabular level, evaluating its output policy every ``evaluation.interval`` steps exactly."""
    level = ctx.level
    env = ctx.make_env()
    learn_seed, eval_seed = ctx.seed.spawn(2)
    learner = tabular_learner(learner_class, level, env, ctx.potential, np.random.default_rng(learn_seed))
    log = EvaluationLog(ctx.logs_dir / "evaluation.csv", TABULAR_COLUMNS)
    for row in evaluated_training(learner, env.model, level, np.random.default_rng(eval_seed), ctx.step_offset):
        log.append(row)
        ctx.report({"level": level.name, **row})

    tables = learner.tables()
    if hasattr(learner, "visits"):  # which states the level valued: shaping.fill_unvisited reads it
        tables = {**tables, "visits": learner.visits()}
    save_arrays(ctx.models_dir, tables)
    _write_episodes(ctx.logs_dir / "episodes.csv", learner.episodes())
    log.write()
    value_table = learner.output_q().max(axis=1)
    return LevelResult(steps=level.algorithm.total_steps, value_table=value_table)


def _write_episodes(path, episodes: dict[str, np.ndarray]) -> None:
    """Training episodes: length and the discounted return seen by the acting and by the output learner (Fig. 3)."""
    names = list(episodes)
    row = ",".join(["{}", *["{:.6g}"] * len(names)]) + "\n"  # one format per row: half the time of a csv writer's
    columns = [episodes[name].tolist() for name in names]
    atomic_write_text(path, ",".join(["episode", *names]) + "\n" +
                      "".join(row.format(i, *values) for i, values in enumerate(zip(*columns))))
