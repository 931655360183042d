"""The deep level: sampling, training, evaluation and checkpoints of the active/passive DQN (Algorithm 1).

The loop owns the env and the replay buffer and drives an RLlib ``Learner`` directly (no Algorithm, no EnvRunner, no
Ray cluster): it is a local learner, as in an Algorithm built with ``num_env_runners=0, num_learners=0``, so
``run_level`` runs unchanged in a Tune function trainable at 1 CPU and never calls ``ray.init``.

Per env step t (1-based): the active member acts ε-greedily (ε linear from ``epsilon`` to ``epsilon_end`` over
``epsilon_decay_steps``); the transition (s, a, r, r + F, s', terminated) enters the replay buffer (F from the shaping
wrapper; r + F = r without shaping). The replay schedule (from ``learning_starts`` on):

* ``update_on: steps`` (the paper's "4 optimizations per env step"): every ``rollout_fragment_length`` steps, K =
  ``updates_per_step`` × ``rollout_fragment_length`` SGD steps;
* ``update_on: episodes`` (what the reference's RLlib 1.13 settings realised, facts §5: ``batch_mode:
  complete_episodes`` makes each sample call one whole episode, then 16 SGD steps): K = ``updates_per_episode`` SGD
  steps after each completed training episode.

The K minibatches are sampled together (priorities refresh after the K steps: a K-step staleness RLlib 1.13's
per-minibatch loop did not have), then the TD errors of the member named by ``priority_from`` (or the larger of the
two) update the priorities. The target nets are synced every ``target_update_interval`` env steps (at the step
itself, after that step's update), whatever the schedule. Timeouts are truncations (bootstrapped) unless
``timeout_terminal``; the goal is terminal.

Evaluation, at step 0 and every ``evaluation.interval`` steps (and at the end): ``evaluation.episodes`` greedy
episodes of the output member (passive with shaping) and, on the same episode seeds, of the acting member (the
active one, whose greedy policy ρ̂^{b*}_0 is the curve the paper plots for "DQN + our RS"; without shaping the one
member is both), on a separate unshaped env. After training, ``evaluation.final_episodes`` greedy episodes per member
go to ``final.csv``. **Evaluation seeds**: the episodes of the
evaluation at step s are reset with the seeds ``SeedSequence(E.entropy, spawn_key=E.spawn_key + (s,))
.generate_state(episodes)``, where E is the level's evaluation stream (child 4 of the level's SeedSequence). They
depend only on the level seed and s, so a checkpoint taken at step s (which stores E) reproduces its logged
evaluation exactly (:func:`test_episodes` with ``seed=None``), and evaluating never changes training.

Checkpoints (``models_dir/checkpoint_<step>``, written to a temporary directory and renamed into place) hold the
learner (both members, target nets, Adam state, RLlib's own layout: ``learner/rl_module/default_policy`` can be
loaded with ``RLModule.from_checkpoint``), the replay buffer, the random streams, the running training episode
(the pickled product env) and the logs so far; ``run_level`` on the same directories resumes from the latest one.
"""

from __future__ import annotations

import json
import logging
import math
import os
import pickle
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from multinav.config import to_dict
from multinav.evaluation import COLUMNS, EvaluationLog
from multinav.levels import LevelConfig, LevelContext, LevelResult
from multinav.rllib.config import DQNConfig
from multinav.rllib.replay import PrioritizedReplay

logger = logging.getLogger(__name__)

#: Children of the level's SeedSequence, one per random stream.
SEED_INIT, SEED_ENV, SEED_EXPLORE, SEED_REPLAY, SEED_EVAL = range(5)
CHECKPOINT_PREFIX = "checkpoint_"
MODULE_SUBDIR = Path("learner") / "rl_module" / "default_policy"
#: Training episodes; ``sink``: the automaton entered its failure sink; ``automaton``: its state at the episode's end.
EPISODE_COLUMNS = ["episode", "step", "length", "return", "shaped_return", "success", "sink", "automaton"]
#: A deep level's evaluation.csv: the output member's columns, then the acting member's on the same episodes.
ACTIVE_COLUMNS = ["active_length_mean", "active_success_rate", "active_return_mean"]
DEEP_COLUMNS = COLUMNS + ACTIVE_COLUMNS
FINAL_COLUMNS = ["member", "step", "total_step", "episodes", "length_mean", "length_std", "success_rate",
                 "return_mean"]
LEARNER_COLUMNS = ["step", "epsilon", "loss_active", "loss_passive", "td_abs_mean", "sgd_steps", "target_updates",
                   "env_steps_per_s", "updates_per_s"]


def child_seed(seed: np.random.SeedSequence, *keys: int) -> np.random.SeedSequence:
    """The child of ``seed`` at ``keys`` (== ``seed.spawn`` order for a fresh sequence), without mutating ``seed``."""
    return np.random.SeedSequence(seed.entropy, spawn_key=tuple(seed.spawn_key) + tuple(keys))


def evaluation_seeds(eval_seed: np.random.SeedSequence, step: int, episodes: int) -> list[int]:
    """Reset seeds of the evaluation episodes at training step ``step``."""
    return [int(s) for s in child_seed(eval_seed, step).generate_state(episodes)]


def obs_batch(obs: dict) -> dict:
    """A single product observation as an RLlib batch of one row."""
    return {"obs": {"state": torch.as_tensor(np.asarray(obs["state"], dtype=np.float32)).view(1, -1),
                    "automaton": torch.tensor([int(obs["automaton"])])}}


def _torch_threads() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


# ====================================================================================================== learner
def build_learner(cfg: DQNConfig, observation_space, action_space, members: int, reward_columns: list[str],
                  init_seed: int):
    """The RLlib learner (local, torch) holding the stacked module; ``members`` 2 = active + passive."""
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
    from ray.rllib.core import DEFAULT_MODULE_ID
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from multinav.rllib.learner import ActivePassiveDQNLearner
    from multinav.rllib.module import ActivePassiveQModule

    algo_config = AlgorithmConfig().framework("torch").learners(num_learners=0, num_gpus_per_learner=0)
    algo_config.learner_config_dict = {
        "gamma": cfg.gamma, "lr": cfg.learning_rate, "adam_eps": cfg.adam_eps, "grad_clip": cfg.grad_clip,
        "huber_delta": cfg.huber_delta, "fused_adam": cfg.fused_adam, "reward_columns": list(reward_columns)}
    spec = MultiRLModuleSpec(rl_module_specs={DEFAULT_MODULE_ID: RLModuleSpec(
        module_class=ActivePassiveQModule, observation_space=observation_space, action_space=action_space,
        model_config={"members": members, "hiddens": list(cfg.hiddens), "block_units": cfg.block_units,
                      "network": cfg.network, "seed": int(init_seed)})})
    learner = ActivePassiveDQNLearner(config=algo_config, module_spec=spec)
    learner.build()
    return learner


# ====================================================================================================== trainer
class DeepLevelTrainer:
    """State of one deep level's training: env, learner, replay, streams, counters, logs."""

    def __init__(self, ctx: LevelContext):
        _torch_threads()
        self.ctx, self.level = ctx, ctx.level
        self.cfg: DQNConfig = ctx.level.algorithm
        cfg = self.cfg
        self.shaped = ctx.potential is not None
        self.members = 2 if self.shaped and cfg.passive else 1
        if self.members == 2:
            reward_columns = ["shaped_rewards", "rewards"]
        else:
            reward_columns = ["shaped_rewards" if self.shaped else "rewards"]
        self.core_env = ctx.make_env()
        self.env = self._wrap(self.core_env)
        self.eval_env = ctx.make_env()
        self.eval_seed = child_seed(ctx.seed, SEED_EVAL)
        space = self.core_env.observation_space
        self.state_dim = int(space["state"].shape[0])
        self.n_actions = int(self.core_env.action_space.n)
        self.sink = self.core_env.task.dfa.sink
        init_seed = int(child_seed(ctx.seed, SEED_INIT).generate_state(1)[0])
        self.learner = build_learner(cfg, space, self.core_env.action_space, self.members, reward_columns, init_seed)
        self.successes = 0  # training episodes that reached the goal (progress lines)
        from ray.rllib.core import DEFAULT_MODULE_ID
        self.module_id = DEFAULT_MODULE_ID
        self.module = self.learner.module[DEFAULT_MODULE_ID].unwrapped()
        self.replay = PrioritizedReplay(cfg.buffer_size, self.state_dim, cfg.priority_alpha, cfg.priority_beta,
                                        cfg.priority_eps, cfg.prioritized_replay)
        self.explore_rng = np.random.default_rng(child_seed(ctx.seed, SEED_EXPLORE))
        self.replay_rng = np.random.default_rng(child_seed(ctx.seed, SEED_REPLAY))
        self.step = 0
        self.obs, _ = self.env.reset(seed=int(child_seed(ctx.seed, SEED_ENV).generate_state(1)[0]))
        self._new_episode_stats()
        self.episodes: list[dict] = []
        self.eval_rows: list[dict] = []
        self.learner_rows: list[dict] = []
        self._last_td = None
        self._timer = (time.perf_counter(), 0, 0)

    # ------------------------------------------------------------------------------------------------ env
    def _wrap(self, core_env):
        if not self.shaped:
            return core_env
        from multinav.shaping import shape_level
        # The true reward is the step reward (passive member); r + F comes in info["shaped_reward"] (active one).
        return shape_level(core_env, self.ctx.potential, self.level.shaping, self.cfg.gamma, reward="true")

    def _new_episode_stats(self) -> None:
        self.ep_len, self.ep_return, self.ep_shaped, self.ep_discount, self.ep_sink = 0, 0.0, 0.0, 1.0, False

    # ------------------------------------------------------------------------------------------------ acting
    def act(self, obs: dict) -> int:
        eps = self.cfg.epsilon_at(self.step)
        if self.explore_rng.random() < eps:
            return int(self.explore_rng.integers(self.n_actions))
        with torch.no_grad():
            out = self.module.forward_exploration(obs_batch(obs))
        return int(out["actions"][0])

    def greedy_output_action(self, obs: dict) -> int:
        with torch.no_grad():
            out = self.module.forward_inference(obs_batch(obs))
        return int(out["actions"][0])

    def greedy_acting_action(self, obs: dict) -> int:
        with torch.no_grad():
            out = self.module.forward_exploration(obs_batch(obs))
        return int(out["actions"][0])

    # ------------------------------------------------------------------------------------------------ training
    def train_until(self, stop: int) -> None:
        """Advance training to env step ``stop``."""
        cfg = self.cfg
        fragment, gamma, per_episode = cfg.rollout_fragment_length, cfg.gamma, cfg.update_on == "episodes"
        env, replay = self.env, self.replay
        while self.step < stop:
            obs = self.obs
            action = self.act(obs)
            next_obs, reward, terminated, truncated, info = env.step(action)
            shaped = info.get("shaped_reward", reward)
            done = terminated or truncated
            replay.add(obs["state"], obs["automaton"], action, reward, shaped, next_obs["state"],
                       next_obs["automaton"], float(terminated or (truncated and cfg.timeout_terminal)))
            self.step += 1
            self.ep_len += 1
            self.ep_return += self.ep_discount * reward
            self.ep_shaped += self.ep_discount * shaped
            self.ep_discount *= gamma
            self.ep_sink = self.ep_sink or int(next_obs["automaton"]) == self.sink
            if done:
                self.successes += int(bool(terminated))
                self.episodes.append({"episode": len(self.episodes), "step": self.step, "length": self.ep_len,
                                      "return": self.ep_return, "shaped_return": self.ep_shaped,
                                      "success": int(bool(terminated)), "sink": int(self.ep_sink),
                                      "automaton": int(next_obs["automaton"])})
                self._new_episode_stats()
                self.obs, _ = env.reset()
            else:
                self.obs = next_obs
            if self.step >= cfg.learning_starts and len(replay) >= cfg.batch_size:
                if per_episode and done:
                    self.update(cfg.updates_per_episode)
                elif not per_episode and self.step % fragment == 0:
                    self.update(cfg.updates_per_step * fragment)
            if self.step % cfg.target_update_interval == 0 and self.learner.num_sgd_steps:
                self.learner.sync_target_networks()

    def update(self, n_minibatches: int) -> None:
        from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
        from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME

        cfg, replay = self.cfg, self.replay
        indices, weights = replay.sample(n_minibatches, cfg.batch_size, self.replay_rng)
        rows = replay.gather(indices)
        t = torch.from_numpy
        batch = {
            "obs": {"state": t(rows["state"]), "automaton": t(rows["automaton"])},
            "new_obs": {"state": t(rows["next_state"]), "automaton": t(rows["next_automaton"])},
            "actions": t(rows["action"]), "rewards": t(rows["reward"]), "shaped_rewards": t(rows["shaped_reward"]),
            "terminateds": t(rows["terminated"]), "weights": t(weights),
        }
        self.learner.update(batch=MultiAgentBatch({self.module_id: SampleBatch(batch)}, env_steps=len(indices)),
                            minibatch_size=cfg.batch_size, num_epochs=1,
                            timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: self.step}, _no_metrics_reduce=True)
        td = self.learner.pop_td_errors()  # [members, rows]
        if self.members == 1:
            priority = td[0]
        elif cfg.priority_from == "active":
            priority = td[0]
        elif cfg.priority_from == "passive":
            priority = td[1]
        else:
            priority = td.max(dim=0).values
        replay.update_priorities(indices, priority.numpy())
        self._last_td = td

    # ------------------------------------------------------------------------------------------------ evaluation
    def greedy_episodes(self, policy: Callable[[Any], int], episodes: int) -> dict:
        """Mean length (and std), success rate and discounted true return of a greedy policy on the evaluation
        episodes of the current step."""
        rows = run_episodes(self.eval_env, policy, evaluation_seeds(self.eval_seed, self.step, episodes),
                            self.cfg.gamma)
        lengths, returns, successes = (np.array(column, dtype=float) for column in zip(*rows))
        return {"length_mean": float(lengths.mean()), "length_std": float(lengths.std()),
                "success_rate": float(successes.mean()), "return_mean": float(returns.mean())}

    def evaluate(self) -> dict:
        episodes = self.level.evaluation.episodes
        output = self.greedy_episodes(self.greedy_output_action, episodes)
        acting = self.greedy_episodes(self.greedy_acting_action, episodes) if self.members == 2 else output
        row = {"step": self.step, "total_step": self.step + self.ctx.step_offset, **output,
               **{f"active_{key}": acting[key] for key in ("length_mean", "success_rate", "return_mean")}}
        self.eval_rows.append(row)
        self._log_learner()
        return row

    def final_evaluation(self, episodes: int) -> list[dict]:
        """``episodes`` greedy episodes per member at the end (the first ones are the last evaluation's)."""
        members = [("passive", self.greedy_output_action), ("active", self.greedy_acting_action)] \
            if self.members == 2 else [("single", self.greedy_output_action)]
        return [{"member": name, "step": self.step, "total_step": self.step + self.ctx.step_offset,
                 "episodes": episodes, **self.greedy_episodes(policy, episodes)} for name, policy in members]

    def progress(self) -> dict:
        """What a progress line shows besides the evaluation: training successes, throughput, time left."""
        rate = self.learner_rows[-1]["env_steps_per_s"] if self.learner_rows and self.step else 0.0
        left = (self.cfg.total_steps - self.step) / rate if rate > 0 else math.nan
        return {"train_successes": self.successes, "train_episodes": len(self.episodes),
                "env_steps_per_s": round(rate, 1), "eta_s": left}

    def _log_learner(self) -> None:
        now, steps0, sgd0 = self._timer
        elapsed = max(time.perf_counter() - now, 1e-9)
        sgd = self.learner.num_sgd_steps
        losses = getattr(self.learner, "_last_losses", None)
        losses = [float(v) for v in losses] if losses is not None else [math.nan]
        self.learner_rows.append({
            "step": self.step, "epsilon": self.cfg.epsilon_at(self.step), "loss_active": losses[0],
            "loss_passive": losses[-1] if self.members == 2 else math.nan,
            "td_abs_mean": float(self._last_td.mean()) if self._last_td is not None else math.nan,
            "sgd_steps": sgd, "target_updates": self.learner.num_target_updates,
            "env_steps_per_s": (self.step - steps0) / elapsed, "updates_per_s": (sgd - sgd0) / elapsed})
        self._timer = (time.perf_counter(), self.step, sgd)
        self.learner.metrics.reduce()  # keep RLlib's metric buffers bounded

    def write_logs(self) -> None:
        for name, columns, rows in (("evaluation.csv", DEEP_COLUMNS, self.eval_rows),
                                    ("episodes.csv", EPISODE_COLUMNS, self.episodes),
                                    ("learner.csv", LEARNER_COLUMNS, self.learner_rows)):
            log = EvaluationLog(self.ctx.logs_dir / name, columns)
            log.rows = [dict(r) for r in rows]
            log.write()

    # ------------------------------------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, keep: int = 2) -> Path:
        models = Path(self.ctx.models_dir)
        models.mkdir(parents=True, exist_ok=True)
        final = models / f"{CHECKPOINT_PREFIX}{self.step:09d}"
        tmp = models / f".tmp_{final.name}_{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        self.learner.save_to_path(tmp / "learner")
        np.savez(tmp / "replay.npz", **self.replay.get_state())
        state = {
            "step": self.step, "members": self.members, "shaped": self.shaped,
            "obs": self.obs, "env": pickle.dumps(self.core_env),
            "episode": (self.ep_len, self.ep_return, self.ep_shaped, self.ep_discount, self.ep_sink),
            "explore_rng": self.explore_rng.bit_generator.state, "replay_rng": self.replay_rng.bit_generator.state,
            "eval_seed": {"entropy": self.eval_seed.entropy, "spawn_key": tuple(self.eval_seed.spawn_key)},
            "eval_rows": self.eval_rows, "episodes": self.episodes, "learner_rows": self.learner_rows,
            "last_td": None if self._last_td is None else self._last_td.numpy(),
            "torch_rng": torch.get_rng_state(),
        }
        with open(tmp / "trainer.pkl", "wb") as f:
            pickle.dump(state, f)
        meta = {"step": self.step, "total_step": self.step + self.ctx.step_offset, "level": self.level.name,
                "members": self.members, "output_member": "passive" if self.members == 2 else "single",
                "algorithm": to_dict(self.cfg), "evaluation": to_dict(self.level.evaluation),
                "eval_seed": state["eval_seed"], "module": str(MODULE_SUBDIR)}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1, default=str))
        for path in tmp.rglob("*"):
            if path.is_file():
                with open(path, "rb") as f:
                    os.fsync(f.fileno())
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        for old in list_checkpoints(models)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def restore_checkpoint(self, path: Path) -> None:
        with open(path / "trainer.pkl", "rb") as f:
            state = pickle.load(f)
        if state["members"] != self.members:
            raise ValueError(f"checkpoint {path} has {state['members']} learner(s), this level has {self.members}: "
                             "was it trained with a different shaping setting?")
        self.learner.restore_from_path(path / "learner")
        with np.load(path / "replay.npz") as data:
            self.replay.set_state(dict(data))
        self.step = state["step"]
        self.core_env = pickle.loads(state["env"])
        self.env = self._wrap(self.core_env)
        self.obs = state["obs"]
        if self.shaped:  # the wrapper's Φ(s) of the running episode, recomputed from its observation
            self.env.resume(self.obs)
        self.ep_len, self.ep_return, self.ep_shaped, self.ep_discount, self.ep_sink = state["episode"]
        self.explore_rng.bit_generator.state = state["explore_rng"]
        self.replay_rng.bit_generator.state = state["replay_rng"]
        self.eval_rows, self.episodes = list(state["eval_rows"]), list(state["episodes"])
        self.successes = sum(int(e["success"]) for e in self.episodes)
        self.learner_rows = list(state["learner_rows"])
        self._last_td = None if state["last_td"] is None else torch.from_numpy(state["last_td"])
        torch.set_rng_state(state["torch_rng"])


def list_checkpoints(models_dir: Path) -> list[Path]:
    """Complete checkpoints of a level, oldest first."""
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        return []
    return sorted(p for p in models_dir.iterdir() if p.is_dir() and p.name.startswith(CHECKPOINT_PREFIX)
                  and (p / "meta.json").exists())


def run_episodes(env, policy: Callable[[Any], int], seeds: list[int], gamma: float,
                 render: bool = False) -> list[tuple[int, float, bool]]:
    """Episodes of a deterministic policy, episode i reset with ``seeds[i]``: (length, discounted return, success)."""
    results = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        length, ret, discount = 0, 0.0, 1.0
        if render:
            print(env.render())
        while True:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            length += 1
            ret += discount * reward
            discount *= gamma
            if render:
                print(env.render())
            if terminated or truncated:
                results.append((length, ret, bool(terminated)))
                break
    return results


# ====================================================================================================== entry points
def run_level(ctx: LevelContext) -> LevelResult:
    """Train (or resume) the deep level of ``ctx``; evaluations go to ``ctx.report`` and ``logs_dir``."""
    trainer = DeepLevelTrainer(ctx)
    cfg, evaluation = trainer.cfg, ctx.level.evaluation
    checkpoints = list_checkpoints(ctx.models_dir)
    if checkpoints:
        logger.info("resuming level %s from %s", ctx.level.name, checkpoints[-1])
        trainer.restore_checkpoint(checkpoints[-1])
    else:
        row = trainer.evaluate()
        ctx.report({"level": ctx.level.name, **row, **trainer.progress()})
    total = cfg.total_steps
    while trainer.step < total:
        next_eval = (trainer.step // evaluation.interval + 1) * evaluation.interval
        next_ckpt = (trainer.step // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
        stop = min(next_eval, next_ckpt, total)
        trainer.train_until(stop)
        if trainer.step % evaluation.interval == 0 or trainer.step == total:
            row = trainer.evaluate()
            ctx.report({"level": ctx.level.name, **row, **trainer.progress()})
        if trainer.step % cfg.checkpoint_interval == 0 or trainer.step == total:
            trainer.write_logs()
            trainer.save_checkpoint()
    trainer.write_logs()
    if not list_checkpoints(ctx.models_dir) or list_checkpoints(ctx.models_dir)[-1].name != \
            f"{CHECKPOINT_PREFIX}{trainer.step:09d}":
        trainer.save_checkpoint()
    if evaluation.final_episodes:
        log = EvaluationLog(ctx.logs_dir / "final.csv", FINAL_COLUMNS)
        log.rows = trainer.final_evaluation(evaluation.final_episodes)
        log.write()
    module = trainer.module

    def value(obs: Any) -> float:
        with torch.no_grad():
            return float(module.q_values(obs_batch(obs)["obs"])[module.output_member].max())

    return LevelResult(steps=trainer.step, value=value)


def latest_checkpoint(path: str | Path) -> Path:
    """``path`` itself if it is a checkpoint, else the latest checkpoint under it (a models dir); absolute (RLlib's
    pyarrow filesystem refuses relative paths)."""
    path = Path(path).resolve()
    if (path / "meta.json").exists():
        return path
    found = list_checkpoints(path)
    if not found:
        raise FileNotFoundError(f"no deep-level checkpoint ({CHECKPOINT_PREFIX}*/meta.json) at {path}")
    return found[-1]


def load_module(checkpoint_dir: str | Path):
    """The stacked Q-module of a checkpoint, restored without Ray; a class that does not load is an error."""
    from ray.rllib.core.rl_module.rl_module import RLModule

    from multinav.rllib.module import ActivePassiveQModule

    path = latest_checkpoint(checkpoint_dir) / MODULE_SUBDIR
    ctor_file = path / RLModule.CLASS_AND_CTOR_ARGS_FILE_NAME
    if not ctor_file.exists():
        raise FileNotFoundError(f"{path} is not an RLModule checkpoint (no {ctor_file.name})")
    try:
        with open(ctor_file, "rb") as f:
            cls = pickle.load(f)["class"]
    except (ImportError, AttributeError, pickle.UnpicklingError) as err:
        raise RuntimeError(f"cannot load the module class stored in {ctor_file}: {err!r}. The checkpoint needs "
                           "multinav's ActivePassiveQModule importable (same package version); refusing RLlib's "
                           "silent fallback to a bare RLModule.") from err
    if not (isinstance(cls, type) and issubclass(cls, ActivePassiveQModule)):
        raise RuntimeError(f"{path} holds a {cls!r}, not a multinav ActivePassiveQModule")
    module = cls.from_checkpoint(path)
    if not isinstance(module, ActivePassiveQModule):
        raise RuntimeError(f"restoring {path} gave a {type(module).__name__}, not an ActivePassiveQModule")
    module.eval()
    return module


def load_policy(checkpoint_dir: str | Path, member: str = "output") -> Callable[[Any], int]:
    """Greedy policy of a checkpoint's member (``output``: passive with shaping, the single one without;
    ``active``: the shaped learner that acted): ``policy(obs) -> action`` (no Ray)."""
    from multinav.config import ConfigError

    _torch_threads()
    module = load_module(checkpoint_dir)
    if member == "passive" and module.members == 1:
        raise ConfigError("--member", "this checkpoint has one member (no shaping): there is no passive learner")
    forward = module.forward_exploration if member == "active" else module.forward_inference

    def policy(obs: Any) -> int:
        with torch.no_grad():
            return int(forward(obs_batch(obs))["actions"][0])

    policy.module = module
    return policy


def test_episodes(run_level_cfg: LevelConfig, checkpoint: str | Path, episodes: int | None = None,
                  seed: int | np.random.SeedSequence | None = None,
                  render: bool = False, member: str = "output") -> list[tuple[int, float, bool]]:
    """Greedy episodes of a checkpoint's ``member`` (see :func:`load_policy`) on the level's unshaped env:
    (length, return, success).

    The episodes are those of the evaluation stream at the checkpoint's step (see the module docstring), so they
    reproduce the evaluation logged at that step: ``seed=None`` takes the stream stored in the checkpoint; an
    ``int`` is a *run seed*, placed at the same position of the run's seed tree as the stored stream (the
    hierarchy's ``SeedSequence(run_seed).spawn(levels)[i]`` then child 4), so the run's own seed reproduces the log
    and another seed gives that run's episodes; a ``SeedSequence`` is taken as the level's seed
    (``LevelContext.seed``). With more episodes than ``evaluation.episodes`` the logged ones come first (a
    SeedSequence's state words are a stream); ``episodes=None`` means ``evaluation.episodes``.
    """
    from multinav.envs.registration import make_env

    ckpt = latest_checkpoint(checkpoint)
    meta = json.loads((ckpt / "meta.json").read_text())
    step = int(meta["step"])
    if episodes is None:
        episodes = int(meta["evaluation"]["episodes"])
    stored_key = tuple(meta["eval_seed"]["spawn_key"])
    if seed is None:
        eval_seed = np.random.SeedSequence(meta["eval_seed"]["entropy"], spawn_key=stored_key)
    elif isinstance(seed, np.random.SeedSequence):
        eval_seed = child_seed(seed, SEED_EVAL)
    else:
        eval_seed = np.random.SeedSequence(int(seed), spawn_key=stored_key)
    env = make_env(run_level_cfg.env, run_level_cfg.task, f"levels.{run_level_cfg.name}",
                   render_mode="ansi" if render else None)
    policy = load_policy(ckpt, member)
    gamma = float(meta["algorithm"]["gamma"])
    return run_episodes(env, policy, evaluation_seeds(eval_seed, step, episodes), gamma, render=render)
