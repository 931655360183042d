"""What every tabular level shares: the training/evaluation loop, greedy rollouts, exact evaluation, saving.

A tabular learner is any class ``Learner(cfg, model, potential, shaping_gamma, return_invariant, rng)`` with
``train(n_steps)``, ``output_q()``, ``tables()`` and ``episodes()`` (see :class:`multinav.tabular.q_learning.QLearning`).
"""

from __future__ import annotations

import csv
import io

import numba
import numpy as np

from multinav.evaluation import TABULAR_COLUMNS, EvaluationLog, atomic_write_text, save_arrays
from multinav.levels import LevelContext, LevelResult
from multinav.shaping import tabulate_potential
from multinav.tabular.q_learning import sample_outcome
from multinav.tabular.value_iteration import greedy_policy, value_iteration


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


@numba.njit(cache=True)
def exact_episode(next_state, prob, reward, terminal, start, time_limit, policy, gamma):
    """Expected length, discounted return and success probability of a deterministic policy's episodes from the
    start distribution, under the time limit: the exact counterparts of what greedy rollouts estimate.

    Finite-horizon recursion over the steps left: L_t = 1 + Σ p·(¬term)·L_{t−1}(s'), V_t = Σ p·(r + γ(¬term)·
    V_{t−1}(s')), P_t = Σ p·(term + (¬term)·P_{t−1}(s')), from L_0 = V_0 = P_0 = 0.
    """
    n_states, n_out = next_state.shape[0], next_state.shape[2]
    length, value, success = np.zeros(n_states), np.zeros(n_states), np.zeros(n_states)
    new_length, new_value, new_success = np.zeros(n_states), np.zeros(n_states), np.zeros(n_states)
    for _ in range(time_limit):
        for s in range(n_states):
            a = policy[s]
            l, v, p_succ = 1.0, 0.0, 0.0
            for k in range(n_out):
                p = prob[s, a, k]
                if p == 0.0:
                    continue
                v += p * reward[s, a, k]
                if terminal[s, a, k]:
                    p_succ += p
                else:
                    s2 = next_state[s, a, k]
                    l += p * length[s2]
                    v += p * gamma * value[s2]
                    p_succ += p * success[s2]
            new_length[s], new_value[s], new_success[s] = l, v, p_succ
        length, new_length = new_length, length
        value, new_value = new_value, value
        success, new_success = new_success, success
    return start @ length, start @ value, start @ success


def start_cdf(model) -> np.ndarray:
    cdf = np.cumsum(model.start)
    cdf[-1] = 1.0
    return cdf


def output_table_name(tables: dict[str, np.ndarray]) -> str:
    return "passive" if "passive" in tables else "q"


def run_tabular_level(ctx: LevelContext, learner_class) -> LevelResult:
    """Train a tabular level, evaluating its output policy every ``evaluation.interval`` steps exactly."""
    level, cfg = ctx.level, ctx.level.algorithm
    env = ctx.make_env()
    model = env.model
    learn_seed, eval_seed = ctx.seed.spawn(2)
    potential = None if ctx.potential is None else tabulate_potential(ctx.potential, env)
    shaping = level.shaping
    shaping_gamma = cfg.gamma if shaping is None or shaping.gamma is None else shaping.gamma
    learner = learner_class(cfg, model, potential, shaping_gamma, shaping is not None and shaping.return_invariant,
                            np.random.default_rng(learn_seed))

    # The optimum of the level, against which every evaluation is measured.
    _, q_star = value_iteration(model, cfg.gamma)

    def exact(policy: np.ndarray) -> tuple[float, float]:
        length, value, _ = exact_episode(model.next_state, model.prob, model.reward, model.terminal, model.start,
                                         model.time_limit, policy, cfg.gamma)
        return float(length), float(value)

    optimal_length, optimal_value = exact(greedy_policy(q_star))

    eval_rng = np.random.default_rng(eval_seed)
    cdf, s_cdf = model.cdf, start_cdf(model)
    log = EvaluationLog(ctx.logs_dir / "evaluation.csv", TABULAR_COLUMNS)

    def evaluate(step: int) -> None:
        policy = greedy_policy(learner.output_q())
        lengths, returns, successes = greedy_rollouts(
            model.next_state, cdf, model.reward, model.terminal, s_cdf, model.time_limit, policy, cfg.gamma,
            level.evaluation.episodes, eval_rng)
        exact_length, exact_value = exact(policy)
        row = {
            "step": step, "total_step": step + ctx.step_offset,
            "length_mean": float(lengths.mean()), "length_std": float(lengths.std()),
            "success_rate": float(successes.mean()), "return_mean": float(returns.mean()),
            "exact_length": exact_length, "optimal_length": optimal_length,
            "exact_value": exact_value, "optimal_value": optimal_value,
        }
        log.append(row)
        ctx.report({"level": level.name, **row})

    interval, total = level.evaluation.interval, cfg.total_steps
    evaluate(0)
    while learner.t < total:
        learner.train(min(interval - learner.t % interval, total - learner.t))
        evaluate(learner.t)

    tables = learner.tables()
    save_arrays(ctx.models_dir, tables)
    _write_episodes(ctx.logs_dir / "episodes.csv", learner.episodes())
    log.write()
    value_table = learner.output_q().max(axis=1)
    return LevelResult(steps=total, value=None, value_table=value_table)


def _write_episodes(path, episodes: dict[str, np.ndarray]) -> None:
    """Training episodes: length and the discounted return seen by the acting and by the output learner (Fig. 3)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    names = list(episodes)
    writer.writerow(["episode", *names])
    for i, values in enumerate(zip(*(episodes[n] for n in names))):
        writer.writerow([i, *(f"{v:.6g}" for v in values)])
    atomic_write_text(path, buf.getvalue())
