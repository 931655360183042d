"""The deep level's trainer: sampling, training, evaluation and saving/restoring of the active/passive DQN
(Algorithm 1), for one seed or for a batch of seeds trained together.

The loop owns the envs and the replay buffers and drives an RLlib ``Learner`` directly (no Algorithm, no EnvRunner,
no Ray cluster): it is a local learner, as in an Algorithm built with ``num_env_runners=0, num_learners=0``, so
``run_level`` runs unchanged in a Tune function trainable at 1 CPU and never calls ``ray.init``.

**Seeds trained together** (``batch_seeds`` of the experiment, see :mod:`multinav.rllib.batch`): one trainer holds
the seeds of a batch, one stacked module (one group of members per seed, see :mod:`multinav.rllib.module`) and one
learner. Each seed keeps its own env, evaluation env, replay buffer, random streams, counters, logs and checkpoints
in its own run directory; the seeds step in lockstep (the greedy actions of all of them are one call of the C++ kernels), and the seeds whose
update is due train in one learner call over their members. What a seed computes does not depend on the batch: its
random streams are children of its own level seed, each of its members' updates is that member's update alone (a
test checks it against the seed trained alone), and a seed's checkpoint is the checkpoint of that seed alone.

Per env step t (1-based) of a seed: its acting member acts ε-greedily (ε linear from ``epsilon`` to ``epsilon_end``
over ``epsilon_decay_steps``); the transition (s, a, r, r + F, s', terminated) enters its replay buffer (F from the
shaping wrapper; r + F = r without shaping). The replay schedule (from ``learning_starts`` on):

* ``update_on: steps`` (the paper's "4 optimizations per env step"): every ``rollout_fragment_length`` steps, K =
  ``updates_per_step`` × ``rollout_fragment_length`` SGD steps;
* ``update_on: episodes`` (what the reference's RLlib 1.13 settings realised, docs/reference.md §Replay ratio:
  ``batch_mode: complete_episodes`` makes each sample call one whole episode, then 16 SGD steps): K =
  ``updates_per_episode`` SGD steps after each completed training episode.

The K minibatches are sampled together (priorities refresh after the K steps: a K-step staleness RLlib 1.13's
per-minibatch loop did not have), then the TD errors of the member named by ``priority_from`` (or the larger of the
two) update the priorities. The target nets are synced every ``target_update_interval`` env steps (at the step
itself, after that step's update), whatever the schedule. Timeouts are truncations (bootstrapped) unless
``timeout_terminal``; the goal is terminal.

Evaluation, at step 0 and every ``evaluation.interval`` steps (and at the end): ``evaluation.episodes`` greedy
episodes of the output member (passive with shaping, or in a ``tandem``) and, on the same episode seeds, of the
acting member (the active one, whose greedy policy ρ̂^{b*}_0 is the curve the paper plots for "DQN + our RS"; with
one member, it is both), on a separate unshaped env, reset with the evaluation seeds of that step
(:mod:`multinav.rllib.seeds`). After training, ``evaluation.final_episodes`` greedy episodes per member go to
``final.csv``.

A seed's checkpoints (:mod:`multinav.rllib.checkpoints`) are written every ``checkpoint_interval`` steps and at the
end; ``run_level`` on the same directories resumes from the newest intact one, continuing as if never stopped.
"""

from __future__ import annotations

import json
import logging
import math
import os
import pickle
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME

from multinav.config import ConfigError, to_dict
from multinav.envs.product import TaskProduct
from multinav.evaluation import COLUMNS, EvaluationLog
from multinav.levels import LevelContext, LevelResult
from multinav.metrics import episode_success, run_episodes
from multinav.rllib.checkpoints import (CHECKPOINT_PREFIX, MODULE_SUBDIR, TMP_PREFIX, checkpoint_checksums,
                                       env_version_problem, list_checkpoints, newest_intact)
from multinav.rllib.config import DQNConfig
from multinav.rllib.learner import SHAPED_REWARDS, ActivePassiveDQNLearner
from multinav.rllib.module import OLD_LAYOUT, ActivePassiveQModule, OldCheckpointLayout
from multinav.rllib.policy import obs_batch, torch_setup
from multinav.rllib.replay import PrioritizedReplay
from multinav.rllib.seeds import (SEED_ENV, SEED_EVAL, SEED_EXPLORE, SEED_INIT, SEED_REPLAY, child_seed,
                                  evaluation_seeds, stored_eval_seed)
from multinav.shaping import shape_level

logger = logging.getLogger(__name__)

#: Training episodes; ``sink``: the automaton entered its failure sink; ``automaton``: its state at the episode's end.
EPISODE_COLUMNS = ["episode", "step", "length", "return", "shaped_return", "success", "sink", "automaton"]
#: A deep level's evaluation.csv: the output member's columns, then the acting member's on the same episodes.
ACTIVE_COLUMNS = ["active_length_mean", "active_success_rate", "active_return_mean"]
DEEP_COLUMNS = COLUMNS + ACTIVE_COLUMNS
FINAL_COLUMNS = ["member", "step", "total_step", "episodes", "length_mean", "length_std", "success_rate",
                 "return_mean"]
LEARNER_COLUMNS = ["step", "epsilon", "loss_active", "loss_passive", "td_abs_mean", "sgd_steps", "target_updates",
                   "env_steps_per_s", "updates_per_s"]


def automaton_sink(env) -> int | None:
    """The failure sink of the task automaton of a level's env (inside its wrappers), or None for an env of one's
    own without a task automaton (:class:`~multinav.rllib.algorithm.SingleBlock`): its episodes never enter one."""
    inner = env
    while isinstance(inner, gym.Wrapper) and not isinstance(inner, TaskProduct):
        inner = inner.env
    return inner.task.dfa.sink if isinstance(inner, TaskProduct) else None


# ====================================================================================================== learner
def build_learner(cfg: DQNConfig, observation_space, action_space, members: int, reward_columns: list[str],
                  init_seed: int | list[int]):
    """The RLlib learner (local, torch) holding the stacked module; ``members`` per seed (2 = active + passive);
    ``init_seed``: the seed's initialisation seed, or a list (a batch of seeds, one group of members each)."""
    algo_config = AlgorithmConfig().framework("torch").learners(num_learners=0, num_gpus_per_learner=0)
    algo_config.learner_config_dict = {
        "gamma": cfg.gamma, "lr": cfg.learning_rate, "adam_eps": cfg.adam_eps, "grad_clip": cfg.grad_clip,
        "huber_delta": cfg.huber_delta, "fused_adam": cfg.fused_adam, "reward_columns": list(reward_columns)}
    seeds = {"seeds": [int(s) for s in init_seed]} if isinstance(init_seed, list) else {"seed": int(init_seed)}
    spec = MultiRLModuleSpec(rl_module_specs={DEFAULT_MODULE_ID: RLModuleSpec(
        module_class=ActivePassiveQModule, observation_space=observation_space, action_space=action_space,
        model_config={"members": members, "hiddens": list(cfg.hiddens), "block_units": cfg.block_units,
                      "network": cfg.network, **seeds})})
    learner = ActivePassiveDQNLearner(config=algo_config, module_spec=spec)
    learner.build()
    return learner


# ====================================================================================================== one seed
class SeedRun:
    """One seed's part of a deep level's training: its envs, replay, random streams, counters and logs, and its
    group (index) in the trainer's stacked module."""

    def __init__(self, trainer: "DeepLevelTrainer", ctx: LevelContext, group: int):
        cfg = trainer.cfg
        self.ctx, self.group = ctx, group
        self.core_env = ctx.make_env()
        self.env = trainer.wrap(self.core_env, ctx)
        self.eval_env = ctx.make_env()
        self.eval_seed = child_seed(ctx.seed, SEED_EVAL)
        self.init_seed = int(child_seed(ctx.seed, SEED_INIT).generate_state(1)[0])
        state_dim = int(self.core_env.observation_space["state"].shape[0])
        self.replay = PrioritizedReplay(cfg.buffer_size, state_dim, cfg.priority_alpha, cfg.priority_beta,
                                        cfg.priority_eps, cfg.prioritized_replay)
        self.explore_rng = np.random.default_rng(child_seed(ctx.seed, SEED_EXPLORE))
        self.replay_rng = np.random.default_rng(child_seed(ctx.seed, SEED_REPLAY))
        self.step = 0
        self.obs, _ = self.env.reset(seed=int(child_seed(ctx.seed, SEED_ENV).generate_state(1)[0]))
        self.new_episode_stats()
        self.successes = 0  # training episodes that reached the goal (progress lines)
        self.episodes: list[dict] = []
        self.eval_rows: list[dict] = []
        self.learner_rows: list[dict] = []
        self.last_td: torch.Tensor | None = None
        self.last_losses: torch.Tensor | None = None
        self.timer = (time.perf_counter(), 0, 0)  # training throughput since the last evaluation (learner.csv)
        self.wall = (time.perf_counter(), 0)  # since the level started or resumed: the progress line's rate and ETA

    def new_episode_stats(self) -> None:
        self.ep_len, self.ep_return, self.ep_shaped, self.ep_discount, self.ep_sink = 0, 0.0, 0.0, 1.0, False


# ====================================================================================================== trainer
class DeepLevelTrainer:
    """One deep level's training for one seed or a batch of seeds (``ctxs``: their level contexts, same level):
    the :class:`SeedRun` of each, and the learner of the stacked module of all."""

    def __init__(self, ctxs: LevelContext | list[LevelContext], open_ended: bool = False):
        """``open_ended``: train on past ``total_steps`` as long as :meth:`advance` is called (a user's algorithm,
        whose iterations Tune or the caller stops), with no checkpoints in the seeds' models dirs."""
        torch_setup()
        ctxs = [ctxs] if isinstance(ctxs, LevelContext) else list(ctxs)
        self.level = ctxs[0].level
        self.cfg: DQNConfig = self.level.algorithm
        cfg = self.cfg
        self.shaped = ctxs[0].potential is not None
        for ctx in ctxs[1:]:
            if to_dict(ctx.level) != to_dict(self.level) or (ctx.potential is not None) != self.shaped:
                raise ValueError("the seeds of a batch must train the same level with the same shaping setting")
        self.members = cfg.members(self.shaped)
        if self.members == 2:  # active, passive (the same reward, r, in a tandem)
            self.reward_columns = [SHAPED_REWARDS if self.shaped else "rewards", "rewards"]
        else:
            self.reward_columns = [SHAPED_REWARDS if self.shaped else "rewards"]
        self.runs = [SeedRun(self, ctx, group) for group, ctx in enumerate(ctxs)]
        env = self.runs[0].core_env
        self.spaces = (env.observation_space, env.action_space)
        self.n_actions = int(env.action_space.n)
        self.sink = automaton_sink(env)
        self.limit = None if open_ended else cfg.total_steps
        self.checkpoints = not open_ended
        seeds = [run.init_seed for run in self.runs]
        self.learner = build_learner(cfg, *self.spaces, self.members, self.reward_columns,
                                     seeds if len(seeds) > 1 else seeds[0])
        self.module_id = DEFAULT_MODULE_ID
        self.module = self.learner.module[DEFAULT_MODULE_ID].unwrapped()
        self._solo_learners: dict[int, Any] = {}  # per seed of a batch: a learner of that seed alone, for its files

    def wrap(self, core_env, ctx: LevelContext):
        if not self.shaped:
            return core_env
        # The true reward is the step reward (passive member); r + F comes in info["shaped_reward"] (active one).
        return shape_level(core_env, ctx.potential, self.level.shaping, self.cfg.gamma, reward="true")

    # ------------------------------------------------------------------------------------------------ acting
    def act(self, runs: list[SeedRun]) -> list[int]:
        """ε-greedy actions of ``runs``: each seed draws from its own exploration stream; the greedy ones come from
        one C++ call for the acting members of the seeds that act greedily (:meth:`_greedy_actions`), else from one
        forward pass of every seed's acting member."""
        actions: list[int | None] = []
        for run in runs:
            eps = self.cfg.epsilon_at(run.step)
            explore = run.explore_rng.random() < eps
            actions.append(int(run.explore_rng.integers(self.n_actions)) if explore else None)
        greedy = [(run, run.obs) for run, a in zip(runs, actions) if a is None]
        if greedy and self.module.qnet.members_call() is not None:
            chosen = iter(self._greedy_actions(greedy, self.module.acting_member))
            return [next(chosen) if a is None else a for a in actions]
        if greedy:
            states = np.stack([np.asarray(run.obs["state"], dtype=np.float32) for run in self.runs])
            obs = {"state": torch.from_numpy(states).unsqueeze(1),
                   "automaton": torch.tensor([[int(run.obs["automaton"])] for run in self.runs])}
            with torch.no_grad():
                greedy = self.module.forward_exploration({"obs": obs})["actions"][:, 0]
            actions = [int(greedy[run.group]) if a is None else a for run, a in zip(runs, actions)]
        return actions

    def output_action(self, run: SeedRun, obs: dict) -> int:
        """Greedy action of ``run``'s output member (passive with shaping)."""
        return self._greedy(run, obs, self.module.output_member)

    def acting_action(self, run: SeedRun, obs: dict) -> int:
        """Greedy action of ``run``'s acting member (active with shaping)."""
        return self._greedy(run, obs, self.module.acting_member)

    def _greedy(self, run: SeedRun, obs: dict, member: int) -> int:
        if self.module.qnet.members_call() is not None:
            return self._greedy_actions([(run, obs)], member)[0]
        with torch.no_grad():
            return int(self.module.q_values(obs_batch(obs)["obs"], group=run.group)[member, 0].argmax())

    def _greedy_actions(self, observations: list[tuple[SeedRun, dict]], member: int) -> list[int]:
        """Greedy actions of ``member`` (acting or output) of each run for its observation, in one C++ call
        (:class:`~multinav.rllib.per_state.MembersQ`): only those members' passes, the floats the module's forward
        gives them, no module forward per env step."""
        index = torch.tensor([run.group * self.members + member for run, _ in observations])
        states = torch.from_numpy(np.stack([np.asarray(obs["state"], dtype=np.float32) for _, obs in observations]))
        automata = torch.tensor([[int(obs["automaton"])] for _, obs in observations])
        _, greedy = self.module.qnet.members_call()(index, states.unsqueeze(1), automata, greedy=True)
        return greedy[:, 0].tolist()

    # ------------------------------------------------------------------------------------------------ training
    def train_until(self, stop: int) -> None:
        """Advance every seed that is behind ``stop`` to env step ``stop`` (in lockstep)."""
        cfg = self.cfg
        per_episode = cfg.update_on == "episodes"
        k = cfg.updates_per_episode if per_episode else cfg.updates_per_step * cfg.rollout_fragment_length
        stepping = [run for run in self.runs if run.step < stop]
        while stepping:
            due = []
            for run, action in zip(stepping, self.act(stepping)):
                done = self._env_step(run, action)
                if run.step >= cfg.learning_starts and len(run.replay) >= cfg.batch_size and (
                        done if per_episode else run.step % cfg.rollout_fragment_length == 0):
                    due.append(run)
            if due:
                self.update(due, k)
            sync = [run.group for run in stepping
                    if run.step % cfg.target_update_interval == 0 and self.learner.num_sgd_steps[run.group]]
            if sync:
                self.learner.sync_target_networks(None if len(sync) == len(self.runs) else sync)
            stepping = [run for run in stepping if run.step < stop]

    def _env_step(self, run: SeedRun, action: int) -> bool:
        """One env step of ``run`` into its replay buffer; True if it ended the episode."""
        obs = run.obs
        next_obs, reward, terminated, truncated, info = run.env.step(action)
        shaped = info.get("shaped_reward", reward)
        done = terminated or truncated
        run.replay.add(obs["state"], obs["automaton"], action, reward, shaped, next_obs["state"],
                       next_obs["automaton"], float(terminated or (truncated and self.cfg.timeout_terminal)))
        run.step += 1
        run.ep_len += 1
        run.ep_return += run.ep_discount * reward
        run.ep_shaped += run.ep_discount * shaped
        run.ep_discount *= self.cfg.gamma
        run.ep_sink = run.ep_sink or int(next_obs["automaton"]) == self.sink
        if done:
            success = episode_success(terminated, info)
            run.successes += success
            run.episodes.append({"episode": len(run.episodes), "step": run.step, "length": run.ep_len,
                                 "return": run.ep_return, "shaped_return": run.ep_shaped,
                                 "success": success, "sink": int(run.ep_sink),
                                 "automaton": int(next_obs["automaton"])})
            run.new_episode_stats()
            run.obs, _ = run.env.reset()
        else:
            run.obs = next_obs
        return done

    def update(self, due: list[SeedRun], n_minibatches: int) -> None:
        """``n_minibatches`` SGD steps of the members of ``due``, each seed on minibatches of its own replay."""
        cfg = self.cfg
        samples = [self._by_automaton_state(run.replay, *run.replay.sample(n_minibatches, cfg.batch_size,
                                                                           run.replay_rng)) for run in due]
        n_rows = n_minibatches * cfg.batch_size
        # Gathered seed after seed into one array per column, handed over rows-first (RLlib slices minibatches by
        # row) as a view: the module's groups-first view of it is contiguous, so no copy is made on the way to the
        # kernels (0.29 ms for 5 seeds' 1024 rows against 0.62 gathered then stacked rows-first).
        seeds_first = {name: np.empty((len(due), n_rows, *data.shape[1:]), dtype=data.dtype)
                       for name, data in due[0].replay.data.items()}
        for i, (run, (indices, _)) in enumerate(zip(due, samples)):
            run.replay.gather(indices, out={name: array[i] for name, array in seeds_first.items()})

        def column(name: str) -> torch.Tensor:  # rows-first, one column per seed
            return torch.from_numpy(seeds_first[name]).transpose(0, 1)

        batch = {
            "obs": {"state": column("state"), "automaton": column("automaton")},
            "new_obs": {"state": column("next_state"), "automaton": column("next_automaton")},
            "actions": column("action"), "rewards": column("reward"), SHAPED_REWARDS: column("shaped_reward"),
            "terminateds": column("terminated"),
            "weights": torch.from_numpy(np.stack([weights for _, weights in samples])).t(),
        }
        groups = None if len(due) == len(self.runs) else [run.group for run in due]
        self.learner.update_groups(
            groups, batch=MultiAgentBatch({self.module_id: SampleBatch(batch)}, env_steps=n_rows),
            minibatch_size=cfg.batch_size, num_epochs=1,
            timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: max(run.step for run in due)}, _no_metrics_reduce=True)
        td = self.learner.pop_td_errors()  # [members of due, rows]
        losses = self.learner.last_losses
        m = self.members
        for i, (run, (indices, _)) in enumerate(zip(due, samples)):
            member_td = td[i * m:(i + 1) * m]
            if m == 1 or cfg.priority_from == "active":
                priority = member_td[0]
            elif cfg.priority_from == "passive":
                priority = member_td[1]
            else:
                priority = member_td.max(dim=0).values
            run.replay.update_priorities(indices, priority.numpy())
            run.last_td, run.last_losses = member_td, losses[i * m:(i + 1) * m]

    def _by_automaton_state(self, replay, indices: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each minibatch's rows sorted by the automaton state of s, so the module's per-state layers take them as
        they come (:class:`~multinav.rllib.module.Routing`); the loss is a mean over a minibatch's rows, and the rows
        of a minibatch and their priority updates are the same set in any order."""
        n = self.cfg.batch_size
        order = replay.data["automaton"][indices].reshape(-1, n).argsort(axis=1, kind="stable")
        order += np.arange(0, len(indices), n).reshape(-1, 1)
        return indices[order.ravel()], weights[order.ravel()]

    # ------------------------------------------------------------------------------------------------ evaluation
    def greedy_episodes(self, run: SeedRun, policy: Callable[[Any], int], episodes: int) -> dict:
        """Mean length (and std), success rate and discounted true return of a greedy policy on the evaluation
        episodes of ``run``'s current step."""
        outcomes = run_episodes(run.eval_env, policy, evaluation_seeds(run.eval_seed, run.step, episodes),
                                self.cfg.gamma)
        lengths, returns, successes = (np.array(column, dtype=float) for column in zip(*outcomes))
        return {"length_mean": float(lengths.mean()), "length_std": float(lengths.std()),
                "success_rate": float(successes.mean()), "return_mean": float(returns.mean())}

    def _policies(self, run: SeedRun) -> list[tuple[str, Callable[[Any], int]]]:
        output = ("passive" if self.members == 2 else "single", lambda obs: self.output_action(run, obs))
        return [output, ("active", lambda obs: self.acting_action(run, obs))] if self.members == 2 else [output]

    def evaluate(self, run: SeedRun) -> dict:
        episodes = self.level.evaluation.episodes
        policies = self._policies(run)
        output = self.greedy_episodes(run, policies[0][1], episodes)
        acting = self.greedy_episodes(run, policies[1][1], episodes) if self.members == 2 else output
        row = {"step": run.step, "total_step": run.step + run.ctx.step_offset, **output,
               **{f"active_{key}": acting[key] for key in ("length_mean", "success_rate", "return_mean")}}
        run.eval_rows.append(row)
        self._log_learner(run)
        return row

    def final_evaluation(self, run: SeedRun, episodes: int) -> list[dict]:
        """``episodes`` greedy episodes per member at the end (the first ones are the last evaluation's)."""
        return [{"member": name, "step": run.step, "total_step": run.step + run.ctx.step_offset,
                 "episodes": episodes, **self.greedy_episodes(run, policy, episodes)}
                for name, policy in self._policies(run)]

    def progress(self, run: SeedRun) -> dict:
        """What a progress line shows besides the evaluation: training successes, env steps per second of wall
        clock since the level started or resumed (evaluations, checkpoints and the other seeds of a batch included:
        learner.csv's training-only rate made the time left 3-5x short), the time left at that rate, and how many
        members were evaluated (the acting member's success is shown when it is not the output)."""
        start, step0 = run.wall
        rate = (run.step - step0) / max(time.perf_counter() - start, 1e-9) if run.step > step0 else 0.0
        left = (self.cfg.total_steps - run.step) / rate if rate > 0 else math.nan
        return {"members": self.members, "train_successes": run.successes, "train_episodes": len(run.episodes),
                "env_steps_per_s": round(rate, 1), "eta_s": left}

    def _log_learner(self, run: SeedRun) -> None:
        now, steps0, sgd0 = run.timer
        elapsed = max(time.perf_counter() - now, 1e-9)
        sgd = self.learner.num_sgd_steps[run.group]
        losses = [float(v) for v in run.last_losses] if run.last_losses is not None else [math.nan]
        run.learner_rows.append({
            "step": run.step, "epsilon": self.cfg.epsilon_at(run.step), "loss_active": losses[0],
            "loss_passive": losses[-1] if self.members == 2 else math.nan,
            "td_abs_mean": float(run.last_td.mean()) if run.last_td is not None else math.nan,
            "sgd_steps": sgd, "target_updates": self.learner.num_target_updates[run.group],
            "env_steps_per_s": (run.step - steps0) / elapsed, "updates_per_s": (sgd - sgd0) / elapsed})
        run.timer = (time.perf_counter(), run.step, sgd)
        self.learner.metrics.reduce()  # keep RLlib's metric buffers bounded

    def write_logs(self, run: SeedRun) -> None:
        for name, columns, rows in (("evaluation.csv", DEEP_COLUMNS, run.eval_rows),
                                    ("episodes.csv", EPISODE_COLUMNS, run.episodes),
                                    ("learner.csv", LEARNER_COLUMNS, run.learner_rows)):
            log = EvaluationLog(run.ctx.logs_dir / name, columns)
            log.rows = [dict(r) for r in rows]
            log.write()

    # ------------------------------------------------------------------------------------------------ schedule
    def start(self) -> None:
        """Resume each seed that has a checkpoint in its models dir (from its newest intact one); evaluate the others
        at step 0. Seeds without a models dir (an algorithm built by a user) start at step 0."""
        name = self.level.name
        found = {}
        for run in self.runs:
            if run.ctx.models_dir is None:
                continue

            def notice(message: str, run=run) -> None:
                logger.warning("%s", message)
                run.ctx.report({"event": "notice", "level": name, "step": run.step, "message": message})

            path = newest_intact(run.ctx.models_dir, notice)
            if path is not None:
                logger.info("resuming level %s from %s", name, path)
                found[run.group] = path
        self.restore_checkpoints(found)
        for run in self.runs:
            if run.group not in found:
                row = self.evaluate(run)
                run.ctx.report({"level": name, **row, **self.progress(run)})

    def finished(self) -> bool:
        """Every seed has trained the level's ``total_steps`` (a level of the hierarchy; a user's algorithm trains
        on as long as it is called)."""
        return self.limit is not None and all(run.step >= self.limit for run in self.runs)

    def advance(self) -> list[SeedRun]:
        """Train the seeds furthest behind up to the next evaluation, checkpoint or the end, then evaluate and
        checkpoint those due; the seeds that moved."""
        cfg, evaluation, name = self.cfg, self.level.evaluation, self.level.name
        behind = [run for run in self.runs if self.limit is None or run.step < self.limit]
        low = min(run.step for run in behind)
        stops = [(low // evaluation.interval + 1) * evaluation.interval]
        if self.checkpoints:
            stops.append((low // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval)
        if self.limit is not None:
            stops.append(self.limit)
        stop = min(stops)
        moving = [run for run in behind if run.step < stop]
        self.train_until(stop)
        for run in moving:
            if run.step % evaluation.interval == 0 or run.step == self.limit:
                row = self.evaluate(run)
                run.ctx.report({"level": name, **row, **self.progress(run)})
            if self.checkpoints and (run.step % cfg.checkpoint_interval == 0 or run.step == self.limit):
                self.write_logs(run)
                self.save_checkpoint(run)
        return moving

    def finish(self) -> list[LevelResult]:
        """After the last :meth:`advance`: the logs, a last checkpoint, the final evaluation; each seed's result."""
        evaluation = self.level.evaluation
        results = []
        for run in self.runs:
            self.write_logs(run)
            saved = list_checkpoints(run.ctx.models_dir)
            if not saved or saved[-1].name != f"{CHECKPOINT_PREFIX}{run.step:09d}":
                self.save_checkpoint(run)
            if evaluation.final_episodes:
                log = EvaluationLog(run.ctx.logs_dir / "final.csv", FINAL_COLUMNS)
                log.rows = self.final_evaluation(run, evaluation.final_episodes)
                log.write()
            results.append(LevelResult(steps=run.step))
        return results

    # ------------------------------------------------------------------------------------------------ checkpoints
    def _solo_learner(self, run: SeedRun):
        """The learner of ``run``'s seed alone (its module's ctor args, its files): a batch's seed is saved and
        restored through it, so its checkpoint is exactly a lone seed's."""
        if run.group not in self._solo_learners:
            self._solo_learners[run.group] = build_learner(self.cfg, *self.spaces, self.members, self.reward_columns,
                                                           run.init_seed)
        return self._solo_learners[run.group]

    def save_checkpoint(self, run: SeedRun, keep: int = 2) -> Path:
        models = Path(run.ctx.models_dir)
        models.mkdir(parents=True, exist_ok=True)
        final = models / f"{CHECKPOINT_PREFIX}{run.step:09d}"
        tmp = models / f"{TMP_PREFIX}{run.step:09d}_{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            self._write_checkpoint(run, tmp)
        except BaseException as err:
            shutil.rmtree(tmp, ignore_errors=True)  # e.g. a disk that filled up: no half-written checkpoint left
            if isinstance(err, OSError) and err.errno is not None and err.filename is None:  # pyarrow's: say where
                raise OSError(err.errno, os.strerror(err.errno), str(final)) from err
            raise
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        for old in list_checkpoints(models)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def _write_checkpoint(self, run: SeedRun, tmp: Path) -> None:
        """Every file of a checkpoint into ``tmp``, fsynced, meta.json last."""
        tmp.mkdir()
        if len(self.runs) == 1:
            self.learner.save_to_path(tmp / "learner")
        else:
            solo = self._solo_learner(run)
            solo.set_state(self.learner.group_state(run.group))
            solo.save_to_path(tmp / "learner")
        np.savez(tmp / "replay.npz", **run.replay.get_state())
        state = self.seed_state(run)
        with open(tmp / "trainer.pkl", "wb") as f:
            pickle.dump(state, f)
        for path in tmp.rglob("*"):
            if path.is_file():
                with open(path, "rb") as f:
                    os.fsync(f.fileno())
        # meta.json last: the checksums of every file above (a checkpoint is complete when it has a meta.json).
        meta = {"step": run.step, "total_step": run.step + run.ctx.step_offset, "level": self.level.name,
                "members": self.members, "output_member": "passive" if self.members == 2 else "single",
                "algorithm": to_dict(self.cfg), "evaluation": to_dict(self.level.evaluation),
                "eval_seed": state["eval_seed"], "module": str(MODULE_SUBDIR), "checksums": checkpoint_checksums(tmp)}
        with open(tmp / "meta.json", "w") as f:
            f.write(json.dumps(meta, indent=1, default=str))
            f.flush()
            os.fsync(f.fileno())

    def restore_checkpoints(self, checkpoints: dict[int, Path]) -> None:
        """Restore seeds (by group) from their checkpoints, all learner slices in one load."""
        states = {}
        for group, path in checkpoints.items():
            run = self.runs[group]
            with open(path / "trainer.pkl", "rb") as f:
                state = pickle.load(f)
            if state["members"] != self.members:
                raise ValueError(f"checkpoint {path} has {state['members']} learner(s), this level has "
                                 f"{self.members}: was it trained with a different shaping setting?")
            try:
                if len(self.runs) == 1:
                    self.learner.restore_from_path(path.resolve() / "learner")
                else:
                    solo = self._solo_learner(run)
                    solo.restore_from_path(path.resolve() / "learner")
                    states[group] = solo.get_state(not_components="metrics_logger")
            except OldCheckpointLayout:
                raise ValueError(f"{path}: {OLD_LAYOUT}") from None
            with np.load(path / "replay.npz") as data:
                run.replay.set_state(dict(data))
            self.load_seed_state(run, state, str(path))
        if states:
            self.learner.set_group_states(states)
        for group in checkpoints:  # throughput (learner.csv, progress lines) is counted from here, not from step 0
            run = self.runs[group]
            run.timer = (time.perf_counter(), run.step, self.learner.num_sgd_steps[group])
            run.wall = (time.perf_counter(), run.step)

    def seed_state(self, run: SeedRun) -> dict:
        """What a seed's checkpoint holds besides its learner and its replay buffer (``trainer.pkl``)."""
        return {
            "step": run.step, "members": self.members, "shaped": self.shaped,
            "obs": run.obs, "env": pickle.dumps(run.core_env),
            "episode": (run.ep_len, run.ep_return, run.ep_shaped, run.ep_discount, run.ep_sink),
            "explore_rng": run.explore_rng.bit_generator.state, "replay_rng": run.replay_rng.bit_generator.state,
            "eval_seed": {"entropy": run.eval_seed.entropy, "spawn_key": tuple(run.eval_seed.spawn_key)},
            "eval_rows": run.eval_rows, "episodes": run.episodes, "learner_rows": run.learner_rows,
            "last_td": None if run.last_td is None else run.last_td.numpy(),
            "last_losses": None if run.last_losses is None else run.last_losses.numpy(),
            "torch_rng": torch.get_rng_state(),
        }

    def load_seed_state(self, run: SeedRun, state: dict, where: str) -> None:
        """Restore what :meth:`seed_state` gave (``where``: the checkpoint, for errors)."""
        run.step = state["step"]
        try:
            loaded = pickle.loads(state["env"])
        except (AttributeError, ImportError) as err:  # a class of the pickle this version does not have
            loaded, problem = None, f"{type(err).__name__}: {err}"
        else:
            problem = env_version_problem(loaded, run.core_env)
        if problem is not None:
            raise ConfigError(where, f"written by another version of multinav ({problem}); resume it with the "
                                     f"version that wrote it (its run.yaml: provenance.git_commit)")
        run.core_env = loaded
        run.env = self.wrap(run.core_env, run.ctx)
        run.obs = state["obs"]
        if self.shaped:  # the wrapper's Φ(s) of the running episode, recomputed from its observation
            run.env.resume(run.obs)
        run.ep_len, run.ep_return, run.ep_shaped, run.ep_discount, run.ep_sink = state["episode"]
        run.explore_rng.bit_generator.state = state["explore_rng"]
        run.replay_rng.bit_generator.state = state["replay_rng"]
        run.eval_seed = stored_eval_seed(state)  # the level's own unless it was drawn afresh (an algorithm without a seed)
        run.eval_rows, run.episodes = list(state["eval_rows"]), list(state["episodes"])
        run.successes = sum(int(e["success"]) for e in run.episodes)
        run.learner_rows = list(state["learner_rows"])
        run.last_td = None if state["last_td"] is None else torch.from_numpy(state["last_td"])
        run.last_losses = None if state.get("last_losses") is None else torch.from_numpy(state["last_losses"])
        torch.set_rng_state(state["torch_rng"])
