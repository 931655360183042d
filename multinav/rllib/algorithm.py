"""Algorithm 1 as an RLlib algorithm: :class:`ActivePassiveDQNConfig` builds :class:`ActivePassiveDQN`, registered
with Tune as ``"ActivePassiveDQN"``.

The algorithm is the deep level's trainer (:class:`multinav.rllib.level.DeepLevelTrainer`: its envs, flat
prioritised replay, random streams and the RLlib ``Learner`` of the stacked active/passive module) behind RLlib's
``Algorithm`` interface, and ``multinav train`` runs its deep levels through it (:func:`multinav.rllib.level.
train_levels`, one ``train()`` per evaluation or checkpoint of the level). One ``train()`` of an algorithm a user
built advances ``iteration_steps`` env steps and returns RLlib's result layout (:meth:`ActivePassiveDQN._result`):
``env_runners`` (the iteration's training episodes: ``episode_return_mean`` undiscounted, ``episode_len_mean``,
``success_rate`` only for an env that defines success), ``learners/<module id>`` (losses, SGD steps, target syncs)
and ``evaluation`` (each member's greedy evaluation on the unshaped env: ``passive`` and ``active`` with shaping,
``single`` without). ``save_to_path`` writes the learner as
RLlib lays it out (``learner/rl_module/default_policy`` loads with ``RLModule.from_checkpoint``) and the rest
(replay, envs, random streams, logs) in ``algorithm_state.pkl``, and last ``meta.json``: the sha256 of every file
and the settings it was trained with; ``restore_from_path`` / ``Algorithm.from_checkpoint`` verify the files (a
damaged one is one line naming it), refuse a restore into other settings (naming them), and continue exactly
where the saved algorithm was.

Envs: any env with a ``Discrete`` action space and either a 1-d ``Box`` observation (one per-state block: the env is
seen through :class:`SingleBlock`) or the ``Dict(state=Box, automaton=Discrete)`` of this project's continuous
levels (one block per automaton state). ``potential``: a finished run's level (a ``shaping`` section of a
registered id: ``{"from": run_dir, "level": name}``), a picklable callable on the env's observations, or None (plain
Dueling Double DQN, or a ``tandem``).

**Settings**: an ``AlgorithmConfig`` setting the algorithm does not use, set away from RLlib's default, is refused
in one line naming it (``<method>.<setting>``) and what to use instead (:meth:`ActivePassiveDQNConfig.
refuse_unused`), rather than taken and ignored. Every bad input is one ``ConfigError`` (a ``ValueError``) naming
``training.<field>``, ``environment.env``, ``debugging.seed`` or the checkpoint path; a potential that is not
finite on a state stops the iteration in one line naming that state (the shaping wrapper's check).

**Scaling**: ``num_env_runners > 0`` and ``num_learners > 0`` are refused (one line). The algorithm samples in its
learner's process, which measured faster on these small nets than remote env runners (docs/rllib.md §Throughput);
it scales over seeds, one Tune trial each (``tune.grid_search`` over ``debugging(seed=...)``), and the CLI trains
seeds together in one stacked module (:mod:`multinav.rllib.batch`).

**What of ``Algorithm`` is replaced, through public override points**: ``setup`` (no EnvRunnerGroup, LearnerGroup or
connectors: the trainer holds the envs and the learner), ``step`` (one trainer iteration; no ``training_step``, so
``min_*_per_iteration`` and ``evaluation_interval`` do not apply), ``log_result`` (RLlib's would time callbacks
with metrics that ``setup`` made: it calls ``on_train_result`` as RLlib's does, and ``setup`` calls
``on_algorithm_init``; other callbacks are refused; likewise ``save_checkpoint`` /
``load_checkpoint``, Tune's hooks, which call ``save_to_path`` / ``restore_from_path``), ``get_state`` / ``set_state`` /
``get_checkpointable_components`` / ``restore_from_path`` (the trainer's state instead of the runner groups'),
``evaluate`` (the trainer's greedy evaluation) and ``get_module`` (the learner's module). The training iteration
counter is restored through ``Algorithm.set_state`` with only its ``training_iteration`` key.
"""

from __future__ import annotations

import inspect
import json
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig, NotProvided
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.callbacks.utils import make_callback
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.env.env_context import EnvContext
from ray.rllib.utils import force_list
from ray.rllib.utils.checkpoints import Checkpointable
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    EVALUATION_RESULTS,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES_LIFETIME,
)
from ray.tune import Trainable
from ray.tune.registry import register_trainable
from ray.tune.search.sample import Domain

from multinav.config import ConfigError, EvaluationConfig, ShapingConfig, check, from_dict, to_dict
from multinav.envs.product import TaskProduct
from multinav.levels import LevelConfig, LevelContext, LevelResult
from multinav.rllib.checkpoints import checkpoint_checksums, checkpoint_problem
from multinav.rllib.config import DQNConfig
from multinav.rllib.level import DeepLevelTrainer
from multinav.run_potential import EnvShapingConfig, potential_from_run
from multinav.shaping import PotentialError, find_wrapper

NAME = "ActivePassiveDQN"
META = "meta.json"  # a save_to_path checkpoint's checksums (the name checkpoint_problem reads) and settings
LEARNER = "learner"
TRAINING_ITERATION = "training_iteration"
#: DQNConfig fields that are RLlib's own AlgorithmConfig attributes here (``lr`` is the YAML's ``learning_rate``).
RLLIB_FIELDS = {"learning_rate": "lr", "gamma": "gamma", "grad_clip": "grad_clip"}
#: RLlib DQN's names of settings the deep level has under its own name, with DQN's meaning.
DQN_NAMES = {"target_network_update_freq": "target_update_interval",
             "num_steps_sampled_before_learning_starts": "learning_starts", "train_batch_size": "batch_size",
             "adam_epsilon": "adam_eps"}
#: RLlib DQN's settings of what this algorithm always is: taken with that value, refused with another (and why).
DQN_FIXED = {"double_q": (True, "it is Double DQN"), "dueling": (True, "it is Dueling DQN"),
             "n_step": (1, "it learns from 1-step returns"), "tau": (1.0, "target nets are synced whole, every "
                                                                 "target_network_update_freq env steps"),
             "noisy": (False, "it explores ε-greedily"), "num_atoms": (1, "it is not distributional"),
             "td_error_loss_fn": ("huber", "its loss is the Huber loss (training(huber_delta=...))"),
             "store_buffer_in_checkpoints": (True, "its checkpoints always hold the replay buffer")}
#: RLlib DQN's replay_buffer_config keys, as the deep level's fields; its types, as prioritized_replay.
REPLAY_KEYS = {"capacity": "buffer_size", "alpha": "priority_alpha", "beta": "priority_beta"}
REPLAY_TYPES = {"PrioritizedEpisodeReplayBuffer": True, "EpisodeReplayBuffer": False}
#: RLlib DQNConfig's default ε schedule: the default on an env that is not this project's (RLlib's defaults there;
#: the paper's ε decays over the level's total_steps).
RLLIB_EPSILON = [(0, 1.0), (10000, 0.05)]
EPSILON_FIELDS = ("epsilon", "epsilon_end", "epsilon_decay_steps", "epsilon_schedule")
#: AlgorithmConfig's setting methods, in the order that decides which one names a setting two of them take.
SETTING_METHODS = ("environment", "env_runners", "learners", "training", "evaluation", "callbacks", "rl_module",
                   "debugging", "reporting", "checkpointing", "fault_tolerance", "offline_data", "multi_agent",
                   "resources", "framework", "api_stack", "experimental", "python_environment")
#: Settings whose attribute RLlib names otherwise (the rest: the setting's name, ``_<name>`` or ``callbacks_<name>``).
SETTING_ATTRIBUTES = {"framework": "framework_str", "custom_stats_cls_lookup": "stats_cls_lookup",
                      "dataset_num_iters_per_offline_eval_runner": "dataset_num_iters_per_eval_runner"}
#: The AlgorithmConfig settings the algorithm uses; any other one set away from RLlib's default is refused.
HONOURED = {"env", "env_config", "seed", "lr", "gamma", "grad_clip", "callbacks_class",
            "callbacks_on_algorithm_init", "callbacks_on_train_result"}
#: The RLlibCallback hooks the algorithm calls (a callbacks class overriding another one is refused).
CALLED_HOOKS = ("on_algorithm_init", "on_train_result")
SCALES = ("it scales over seeds, one Tune trial each (tune.grid_search over debugging(seed=...))")
#: What to use instead of a refused setting: by setting, else by the method that sets it.
INSTEAD = {
    "num_env_runners": f"must be 0: {NAME} samples in its learner's process (faster than remote runners on these "
                       f"small nets); {SCALES}",
    "num_learners": f"must be 0: {NAME} learns in one process; {SCALES}",
    "train_batch_size_per_learner": "use training(train_batch_size=...) (rows per SGD step, as DQN's)",
    "minibatch_size": "use training(train_batch_size=...) (rows per SGD step, as DQN's)",
    "num_epochs": "use training(updates_per_step=...) (SGD steps per env step)",
    "rollout_fragment_length": "use training(rollout_fragment_length=...) (env steps between learner calls)",
    "training": "training() takes lr, gamma, grad_clip, potential, iteration_steps, greedy_episodes and the deep "
                "level's fields (multinav.rllib.config.DQNConfig)",
    "evaluation": "each train() evaluates every member greedily on the unshaped env: training(greedy_episodes=..., "
                  "iteration_steps=...)",
    "rl_module": "the network is training(hiddens=..., block_units=..., network='paper' or 'reference')",
    "callbacks": f"only {' and '.join(CALLED_HOOKS)} are called: read train()'s result dict",
    "env_runners": "it samples one env in its learner's process: the env is environment(env=..., env_config=...)",
    "learners": "it learns with one local learner",
    "multi_agent": "it is single-agent",
    "offline_data": "it learns online only",
}


class SingleBlock(gym.ObservationWrapper):
    """A 1-d ``Box``-observation env as the deep level's ``Dict(state, automaton)``: one automaton state, so one
    per-state block, and the potential sees the env's own observation (:class:`StatePotential`)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        box = env.observation_space
        self.observation_space = gym.spaces.Dict({
            "state": gym.spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32),
            "automaton": gym.spaces.Discrete(1)})

    def observation(self, observation):
        return {"state": np.asarray(observation, dtype=np.float32), "automaton": 0}


class EpisodeRecord(gym.Wrapper):
    """Each finished episode's undiscounted return, and its success where the env reports one
    (``info["is_success"]``), as RLlib's env runners report episodes (the trainer's episode log holds discounted
    returns). Innermost of a user's env, so it sees the env's own reward, and pickled with the env into a
    checkpoint, so a restored algorithm reports the episodes the saved one had not yet reported."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.finished: list[dict] = []
        self._return = 0.0

    def reset(self, **kwargs):
        self._return = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += float(reward)
        if terminated or truncated:
            self.finished.append({"return": self._return, "success": info.get("is_success")})
        return obs, reward, terminated, truncated, info

    def take(self) -> list[dict]:
        """The episodes finished since the last call."""
        taken, self.finished = self.finished, []
        return taken


class StatePotential:
    """A user's Φ on a ``Box`` env's observations, on the :class:`SingleBlock` view of them."""

    def __init__(self, potential):
        self.potential = potential

    def __call__(self, obs: dict) -> float:
        return float(self.potential(obs["state"]))


def space_problem(observation_space: gym.Space, action_space: gym.Space) -> str | None:
    """Why the deep level cannot train on these spaces, or None."""
    if not isinstance(action_space, gym.spaces.Discrete):
        return f"needs a Discrete action space, got {action_space}"
    if isinstance(observation_space, gym.spaces.Box):
        return None if len(observation_space.shape) == 1 else \
            f"needs a 1-d Box observation, got shape {observation_space.shape}"
    if isinstance(observation_space, gym.spaces.Dict) and set(observation_space.spaces) == {"state", "automaton"}:
        state, automaton = observation_space["state"], observation_space["automaton"]
        if isinstance(state, gym.spaces.Box) and len(state.shape) == 1 and isinstance(automaton, gym.spaces.Discrete):
            return None
    return f"needs a 1-d Box observation or Dict(state=Box, automaton=Discrete), got {observation_space}"


def wrapper_in(env: gym.Env, cls: type) -> Any:
    """The outermost ``cls`` among ``env``'s wrappers, or None."""
    try:
        return find_wrapper(env, cls)
    except TypeError:
        return None


def episode_stats(recorded: list[dict] | None, logged: list[dict], project_env: bool) -> dict:
    """Means over an iteration's training episodes: ``recorded`` by :class:`EpisodeRecord` (a user's env; None on
    a level of the hierarchy), ``logged`` by the trainer (discounted returns, success)."""
    if not logged:
        return {}
    stats = {"episode_len_mean": float(np.mean([e["length"] for e in logged])),
             "episode_discounted_return_mean": float(np.mean([e["return"] for e in logged]))}
    if recorded:
        stats["episode_return_mean"] = float(np.mean([e["return"] for e in recorded]))
    if project_env or (recorded and all(e["success"] is not None for e in recorded)):
        stats["success_rate"] = float(np.mean([e["success"] for e in logged]))
    return stats


def search_space(value: Any) -> bool:
    """A Tune search space (``tune.grid_search``, ``tune.uniform``, ...): each trial's value is checked in its config."""
    return isinstance(value, Domain) or (isinstance(value, dict) and set(value) == {"grid_search"})


def check_own(**values: Any) -> None:
    """The values of the algorithm's own settings among ``potential``, ``iteration_steps``, ``greedy_episodes``."""
    for name in ("iteration_steps", "greedy_episodes"):
        if name in values:
            value = values[name]
            check(isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value > 0,
                  f"training.{name}", f"must be a positive integer, got {short(value)}")
    potential = values.get("potential")
    check(potential is None or isinstance(potential, dict) or callable(potential), "training.potential",
          f"must be a finished run's level ({{'from': run_dir, 'level': name}}), a callable or None, "
          f"got {short(potential)}")
    if isinstance(potential, dict):
        check("reward" not in potential, "training.potential.reward",
              "is not an option here: the active learner trains on r + F, the passive one on r")


def differs(name: str, value: Any, default: Any) -> bool:
    """Setting ``name``'s ``value`` is not RLlib's ``default`` (policies by their ids: a copied config's specs do not
    compare)."""
    if name == "policies":
        return set(value) != set(default)
    try:
        return bool(value != default)
    except Exception:  # e.g. arrays: compared by their text
        return repr(value) != repr(default)


def setting_attribute(param: str, attributes: dict) -> str | None:
    """The config attribute a setting method's parameter ``param`` sets: its name, private (rl_module(model_config=)
    sets ``_model_config``), callbacks(on_x=)'s ``callbacks_on_x``, or :data:`SETTING_ATTRIBUTES`; None for the
    deprecated ones RLlib refuses itself."""
    names = (SETTING_ATTRIBUTES.get(param, param), f"_{param}", f"callbacks_{param}")
    return next((n for n in names if n in attributes), None)


def short(value: Any) -> str:
    """``value`` in an error of one line."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 80 else text[:77] + "..."


@dataclass
class ScheduledDQNConfig(DQNConfig):
    """The deep level's config with RLlib DQN's piecewise-linear ε schedule of more than two points (``epsilon=[(t,
    ε), ...]``, constant after the last); the YAML's ε, and a schedule of two points, is linear."""

    epsilon_schedule: Any = None  # [(t, ε), ...] from t = 0, t increasing

    def epsilon_at(self, step: int) -> float:
        steps, values = zip(*self.epsilon_schedule)
        return float(np.interp(step, steps, values))


def epsilon_fields(schedule: Any) -> dict:
    """DQN's ``epsilon`` schedule as the deep level's fields: one or two points as its linear ε (the same floats),
    more as a :class:`ScheduledDQNConfig`'s ``epsilon_schedule``."""
    where = "training.epsilon"
    points = [tuple(p) if isinstance(p, (list, tuple)) else p for p in schedule]
    check(bool(points) and all(isinstance(p, tuple) and len(p) == 2 for p in points), where,
          f"must be a number or RLlib's schedule [(t, ε), ...], got {short(schedule)}")
    steps = [t for t, _ in points]
    check(steps[0] == 0 and all(isinstance(t, (int, np.integer)) for t in steps)
          and all(a < b for a, b in zip(steps, steps[1:])), where,
          f"a schedule starts at t = 0 and its t are increasing integers, got {short(schedule)}")
    values = [e for _, e in points]
    check(all(isinstance(e, (int, float, np.integer, np.floating)) and 0 <= e <= 1 for e in values), where,
          f"every ε must be in [0, 1], got {short(schedule)}")
    first, last = values[0], values[-1]
    fields_ = {"epsilon": first, "epsilon_end": last, "epsilon_decay_steps": steps[-1] or 1}
    return {**fields_, "epsilon_schedule": [list(p) for p in points]} if len(points) > 2 else fields_


def from_dqn_names(kwargs: dict) -> dict:
    """Pop RLlib DQN's names of settings from ``kwargs``: the deep level's fields they set (DQN's meaning)."""
    out = {ours: kwargs.pop(name) for name, ours in DQN_NAMES.items() if name in kwargs}
    for name, (value, why) in DQN_FIXED.items():
        if name in kwargs:
            given = kwargs.pop(name)
            check(given == value and isinstance(given, bool) == isinstance(value, bool), f"training.{name}",
                  f"must be {value!r}, got {short(given)}: {why}")
    if "replay_buffer_config" in kwargs:
        replay = kwargs.pop("replay_buffer_config")
        check(isinstance(replay, dict), "training.replay_buffer_config", f"must be a mapping, got {short(replay)}")
        unknown = sorted(set(replay) - set(REPLAY_KEYS) - {"type"})
        check(not unknown, f"training.replay_buffer_config.{unknown[0] if unknown else ''}",
              f"not used by {NAME} (known: type, {', '.join(REPLAY_KEYS)})")
        if "type" in replay:
            check(replay["type"] in REPLAY_TYPES, "training.replay_buffer_config.type",
                  f"must be one of {list(REPLAY_TYPES)}, got {short(replay['type'])}")
            out["prioritized_replay"] = REPLAY_TYPES[replay["type"]]
        out.update({REPLAY_KEYS[key]: value for key, value in replay.items() if key in REPLAY_KEYS})
    if isinstance(kwargs.get("epsilon"), (list, tuple)):
        out.update(epsilon_fields(kwargs.pop("epsilon")))
    return out


class ActivePassiveDQNConfig(AlgorithmConfig):
    """Config of :class:`ActivePassiveDQN`. ``training()`` takes RLlib's ``lr``, ``gamma``, ``grad_clip`` and every
    other field of the deep level's YAML ``algorithm`` section by its YAML name (:class:`multinav.rllib.config.
    DQNConfig`; ``learning_rate`` is ``lr``), validated as the YAML is (one-line errors naming ``training.<field>``),
    plus the fields below. RLlib DQN's names are taken with DQN's meaning, so a ``DQNConfig().training(...)`` call
    ports by changing the class name (:data:`DQN_NAMES`, ``replay_buffer_config``'s capacity, alpha, beta and type,
    ``epsilon=[(t, ε), ...]``; :data:`DQN_FIXED` at the value this algorithm is, refused otherwise). A number as
    ``epsilon`` is the YAML's: ε at step 0, linear to ``epsilon_end``. Defaults: the paper's on this project's envs,
    RLlib DQN's ε schedule on others (:meth:`dqn_config`)."""

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or ActivePassiveDQN)
        register()  # again: Tune's registry of names lives in the Ray session, and a new session starts it empty
        defaults = DQNConfig()
        self.lr, self.gamma, self.grad_clip = defaults.learning_rate, defaults.gamma, defaults.grad_clip
        self.dqn: dict[str, Any] = {}  # the other DQNConfig fields set through training(), by YAML name
        self.potential = None  # Φ: None, a finished run's level ({"from": run_dir, "level": name}), or a callable
        self.iteration_steps = 1000  # env steps per train(), then each member's greedy evaluation
        self.greedy_episodes = 10  # greedy episodes per member and evaluation (an "evaluation_" name would be RLlib's)
        self.level_contexts = None  # the hierarchy's seeds of one level (ActivePassiveDQN.for_levels); in-process

    def training(self, *, potential=NotProvided, iteration_steps=NotProvided, greedy_episodes=NotProvided,
                 learning_rate=NotProvided, **kwargs) -> "ActivePassiveDQNConfig":
        """Values are checked here, as well as in ``validate``: RLlib's copy of a config (``get_state``) drops any
        attribute equal to -1 (its ``DEPRECATED_VALUE``), so ``lr=-1`` would become the default unseen."""
        names = {f.name for f in fields(DQNConfig)} - set(RLLIB_FIELDS)
        dqn_named = from_dqn_names(kwargs)
        ours = {key: kwargs.pop(key) for key in list(kwargs) if key in names}
        both = sorted(set(ours) & set(dqn_named))
        check(not both, f"training.{both[0] if both else ''}", "given twice, under its name and under RLlib DQN's")
        ours.update(dqn_named)
        if set(ours) & set(EPSILON_FIELDS) and "epsilon_schedule" not in ours:  # a linear ε replaces a schedule
            self.dqn.pop("epsilon_schedule", None)
        if learning_rate is not NotProvided:
            kwargs["lr"] = learning_rate
        known = set(inspect.signature(AlgorithmConfig.training).parameters) - {"self"}
        unknown = sorted(set(kwargs) - known)
        check(not unknown, f"training.{unknown[0] if unknown else ''}",
              f"unknown setting (known: lr, gamma, grad_clip, potential, iteration_steps, greedy_episodes, "
              f"{', '.join(sorted(names))}; RLlib DQN's {', '.join([*DQN_NAMES, *DQN_FIXED])}, "
              f"replay_buffer_config, epsilon=[(t, ε), ...])")
        given = {name: value for name, value in (("potential", potential), ("iteration_steps", iteration_steps),
                                                 ("greedy_episodes", greedy_episodes)) if value is not NotProvided}
        self.dqn_config({name: kwargs[attr] for name, attr in RLLIB_FIELDS.items()
                         if attr in kwargs and not search_space(kwargs[attr])})
        check_own(**{name: value for name, value in given.items() if not search_space(value)})
        super().training(**kwargs)
        self.dqn = {**self.dqn, **ours}
        for name, value in given.items():
            setattr(self, name, value)
        return self

    def debugging(self, *, seed=NotProvided, **kwargs) -> "ActivePassiveDQNConfig":
        # Checked here, not in validate: RLlib's copy of a config (get_state) drops a seed of -1, its DEPRECATED_VALUE.
        if seed is not NotProvided:
            check(seed is None or (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0),
                  "debugging.seed", f"must be an integer >= 0 or None (unseeded), got {seed!r}")
        return super().debugging(seed=seed, **kwargs)

    def dqn_config(self, body: dict | None = None, project_env: bool = True) -> DQNConfig:
        """The deep level's algorithm config these fields make (or those of ``body`` on the defaults); a ConfigError
        naming ``training.<field>`` by the name the user gave (``lr`` for the YAML's ``learning_rate``). Defaults
        are the paper's on this project's envs (``project_env``), else RLlib DQN's ε schedule (:data:`RLLIB_EPSILON`)
        instead of the paper's decay over ``total_steps``."""
        if body is None:
            body = {**self.dqn, **{name: getattr(self, attr) for name, attr in RLLIB_FIELDS.items()}}
            if not project_env:
                body = {**epsilon_fields(RLLIB_EPSILON), **body}
        try:
            return from_dict(ScheduledDQNConfig if "epsilon_schedule" in body else DQNConfig, body, "training")
        except ConfigError as err:
            raise ConfigError(err.where.replace("training.learning_rate", "training.lr"), err.what) from None

    def validate(self) -> None:
        if not self.in_evaluation:  # RLlib's evaluation copy of a checked config sets its own settings
            self.refuse_unused()
        check(self.env is not None or self.level_contexts is not None, "environment.env",
              "required: a gymnasium id, a registered name or an env class (environment(env=...))")
        self.dqn_config()  # before RLlib's own checks, whose errors (a bad lr) are not one line naming the field
        check_own(potential=self.potential, iteration_steps=self.iteration_steps, greedy_episodes=self.greedy_episodes)
        super().validate()

    def refuse_unused(self) -> None:
        """Every AlgorithmConfig setting away from RLlib's default that the algorithm does not use: one line naming
        it (``<method>.<setting>``) and what to use instead, rather than a setting silently taken and ignored."""
        default, seen = vars(AlgorithmConfig()), set()  # attributes, not properties (some raise, deprecated)
        for method in SETTING_METHODS:
            for param in inspect.signature(getattr(AlgorithmConfig, method)).parameters:
                name = setting_attribute(param, default)
                if name is None or name in HONOURED or name in seen:
                    continue
                seen.add(name)
                value = vars(self)[name]
                check(not differs(name, value, default[name]), f"{method}.{param}",
                      f"{short(value)} is not used by {NAME}; {INSTEAD.get(param, INSTEAD.get(method, 'leave it unset'))}")
        for cls in force_list(self.callbacks_class):
            uncalled = [hook for hook in vars(RLlibCallback) if hook.startswith("on_") and hook not in CALLED_HOOKS
                        and getattr(cls, hook, None) is not getattr(RLlibCallback, hook)]
            check(not uncalled, "callbacks.callbacks_class", f"{cls.__name__} overrides {', '.join(uncalled)}, which "
                  f"{NAME} does not call; {INSTEAD['callbacks']}")


class ActivePassiveDQN(Algorithm):
    """Algorithm 1 (active/passive Dueling Double DQN with prioritised replay) as an RLlib ``Algorithm``."""

    @classmethod
    def get_default_config(cls) -> ActivePassiveDQNConfig:
        return ActivePassiveDQNConfig()

    @classmethod
    def for_levels(cls, ctxs: list[LevelContext]) -> "ActivePassiveDQN":
        """The algorithm of a deep level of the hierarchy for the seeds ``ctxs`` (trained together): it trains to
        the level's ``total_steps``, resumes from and checkpoints into each seed's models dir."""
        cfg: DQNConfig = ctxs[0].level.algorithm
        body = {k: v for k, v in to_dict(cfg).items() if k != "kind" and k not in RLLIB_FIELDS}
        config = ActivePassiveDQNConfig().training(
            **body, **{attr: getattr(cfg, name) for name, attr in RLLIB_FIELDS.items()})
        config.level_contexts = list(ctxs)
        return config.build_algo()

    # ------------------------------------------------------------------------------------------------ setup
    def setup(self, config: AlgorithmConfig) -> None:

        self.callbacks = [cls() for cls in force_list(self.config.callbacks_class)]
        self.env_runner_group = self.eval_env_runner_group = self.offline_eval_runner_group = None
        self.offline_data = None
        self._iteration_start: dict[int, int] = {}  # per seed: its env step when the current iteration began
        contexts = self.config.level_contexts
        with potential_errors():  # the first reset's Φ(s0)
            self.trainer = DeepLevelTrainer(contexts or [self._user_context()], open_ended=contexts is None)
        self.trainer.start()
        make_callback("on_algorithm_init", self.callbacks, self.config.callbacks_on_algorithm_init,
                      kwargs=dict(algorithm=self, metrics_logger=self.metrics))

    def _make_env(self) -> gym.Env:
        env = EpisodeRecord(self.env_creator(EnvContext(self.config.env_config, worker_index=0)))
        return env if isinstance(env.observation_space, gym.spaces.Dict) else SingleBlock(env)

    def _user_context(self) -> LevelContext:

        config = self.config
        check(self.env_creator is not None, "environment.env", "required: a gymnasium id, a registered name or a class")
        raw = self.env_creator(EnvContext(config.env_config, worker_index=0))
        problem = space_problem(raw.observation_space, raw.action_space)
        check(problem is None, "environment.env", f"{config.env!r} {problem}")
        probe = raw if isinstance(raw.observation_space, gym.spaces.Dict) else SingleBlock(raw)
        dqn = config.dqn_config(project_env=probe is raw)
        potential, shaping = config.potential, None
        if isinstance(potential, dict):
            section = from_dict(EnvShapingConfig, potential, "training.potential")
            source = potential_from_run(section.source, section.level, "training.potential.from")
            potential = source.on(probe, "training.potential.from")
            shaping = ShapingConfig(source=section.source, return_invariant=section.return_invariant,
                                    gamma=source.gamma if section.gamma is None else section.gamma)
        elif potential is not None:
            potential = potential if probe is raw else StatePotential(potential)
            shaping = ShapingConfig(source="training.potential")  # F's γ: the level's own
        name = config.env if isinstance(config.env, str) else getattr(config.env, "__name__", str(config.env))
        level = LevelConfig(name=name, env=None, task=None, algorithm=dqn, shaping=shaping,
                            evaluation=EvaluationConfig(interval=config.iteration_steps,
                                                        episodes=config.greedy_episodes))
        return LevelContext(level, np.random.SeedSequence(config.seed), logs_dir=None, models_dir=None,
                            make_env=self._make_env, potential=potential, step_offset=0, report=lambda row: None)

    # ------------------------------------------------------------------------------------------------ training
    def step(self) -> dict:
        with potential_errors():
            self.trainer.advance()
        results = [self._result(run) for run in self.trainer.runs]
        result = dict(results[0])
        if len(results) > 1:  # a batch of the hierarchy's seeds: the first one's above, each one's here
            result["seeds"] = results
        return result

    def _result(self, run) -> dict:
        """RLlib's result layout. ``env_runners``: the iteration's training episodes, ``episode_return_mean``
        undiscounted (a user's env: :class:`EpisodeRecord`), ``episode_discounted_return_mean`` with the level's γ;
        ``success_rate`` only where the env defines success (``info["is_success"]``, or this project's task
        accepted). ``learners`` keyed by module id. ``evaluation``: :meth:`_evaluation`."""
        recent = [e for e in run.episodes if e["step"] > self._iteration_start.get(run.group, 0)]
        self._iteration_start[run.group] = run.step
        project = wrapper_in(run.core_env, TaskProduct) is not None  # success: the task's acceptance
        recorder = wrapper_in(run.core_env, EpisodeRecord)
        env_runners = {NUM_ENV_STEPS_SAMPLED_LIFETIME: run.step, NUM_EPISODES_LIFETIME: len(run.episodes),
                       "num_episodes": len(recent),
                       **episode_stats(recorder.take() if recorder else None, recent, project)}
        learner = dict(run.learner_rows[-1]) if run.learner_rows else {}
        return {
            ENV_RUNNER_RESULTS: env_runners,
            LEARNER_RESULTS: {self.trainer.module_id: learner},
            EVALUATION_RESULTS: self._evaluation(run),
            NUM_ENV_STEPS_SAMPLED_LIFETIME: run.step,
        }

    def _evaluation(self, run) -> dict:
        """The last evaluation of ``run``: each member's greedy episodes on the unshaped env, named as the training
        episodes are (:meth:`_result`), and the output member's again under RLlib's ``env_runners`` (what a Tune
        stop on ``evaluation/env_runners/episode_return_mean`` reads)."""
        project = wrapper_in(run.core_env, TaskProduct) is not None
        row = run.eval_rows[-1]
        members = [("passive", row), ("active", {k[len("active_"):]: v for k, v in row.items()
                                                 if k.startswith("active_")})] \
            if self.trainer.members == 2 else [("single", row)]
        greedy = wrapper_in(run.eval_env, EpisodeRecord)
        # The evaluation's episodes, output member first (DeepLevelTrainer.evaluate's order), then the acting one.
        episodes = self.trainer.level.evaluation.episodes
        last = greedy.take()[-episodes * len(members):] if greedy else None
        evaluation = {}
        for i, (name, m) in enumerate(members):
            evaluation[name] = {"episode_len_mean": m["length_mean"], "episode_discounted_return_mean": m["return_mean"]}
            if last is not None:
                evaluation[name]["episode_return_mean"] = float(np.mean(
                    [e["return"] for e in last[i * episodes:(i + 1) * episodes]]))
            if project or (last is not None and all(e["success"] is not None for e in last)):
                evaluation[name]["success_rate"] = m["success_rate"]
        return {ENV_RUNNER_RESULTS: evaluation[members[0][0]], **evaluation}

    def evaluate(self, *args, **kwargs) -> dict:
        """Each member's greedy episodes now, on the unshaped env (the evaluation seeds of the current step, as a
        train() ending here would use): what ``train()`` reports under ``evaluation``."""
        (run,) = self.trainer.runs
        self.trainer.evaluate(run)
        return self._evaluation(run)

    def get_module(self, module_id: str = DEFAULT_MODULE_ID):
        """The stacked RLModule of both members (None for another id): ``forward_inference`` gives the output
        member's greedy actions (passive with shaping), ``forward_exploration`` the acting member's, on observations
        as the module sees them (``{"state": [B, d], "automaton": [B]}``; a ``Box`` env's: automaton 0)."""
        return self.trainer.module if module_id == self.trainer.module_id else None

    def log_result(self, result: dict) -> None:
        # RLlib's own times the callback with metrics its setup makes; the callbacks are called as it calls them.
        make_callback("on_train_result", self.callbacks, self.config.callbacks_on_train_result,
                      kwargs=dict(algorithm=self, metrics_logger=self.metrics, result=result))
        Trainable.log_result(self, result)

    # ------------------------------------------------------------------------------------------------ checkpoints
    def get_checkpointable_components(self) -> list[tuple[str, Checkpointable]]:
        return [(LEARNER, self.trainer.learner)]

    def get_ctor_args_and_kwargs(self):
        check(self.config.level_contexts is None, "save_to_path",
              "a level of the hierarchy checkpoints into its seeds' models dirs")
        return super().get_ctor_args_and_kwargs()

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        def wanted(name: str) -> bool:
            listed = [components] if isinstance(components, str) else components
            skipped = [not_components] if isinstance(not_components, str) else (not_components or [])
            return (listed is None or name in listed) and name not in skipped

        (run,) = self.trainer.runs
        state = {}
        if wanted(LEARNER):
            state[LEARNER] = self.trainer.learner.get_state()
        if wanted("seed"):
            state["seed"] = self.trainer.seed_state(run)
            state["replay"] = run.replay.get_state()
            state[TRAINING_ITERATION] = self.training_iteration
        return state

    def set_state(self, state: dict) -> None:
        (run,) = self.trainer.runs
        if LEARNER in state:
            self.trainer.learner.set_state(state[LEARNER])
        if "seed" in state:
            run.replay.set_state(state["replay"])
            self.trainer.load_seed_state(run, state["seed"], "restore_from_path")
            self._iteration_start = {run.group: run.step}
            super().set_state({TRAINING_ITERATION: state[TRAINING_ITERATION]})

    @classmethod
    def from_checkpoint(cls, path, *args, **kwargs) -> "ActivePassiveDQN":
        # Verified before RLlib unpickles the saved config from it.
        return super().from_checkpoint(checkpoint_dir(path, "from_checkpoint"), *args, **kwargs)

    def restore_from_path(self, path, *args, **kwargs) -> None:
        """Verified, and refused if the checkpoint was trained with other settings than this algorithm's: RLlib
        would restore the learner's optimiser with the saved lr while ``config.lr`` says another, or fail on
        another replay size. ``iteration_steps``, ``greedy_episodes`` and the potential may change."""
        where = "restore_from_path"
        resolved = checkpoint_dir(path, where)
        if "://" not in resolved:
            saved = json.loads((Path(resolved) / META).read_text())["settings"]
            current = self._settings()
            changed = [k for k in current if saved.get(k) != current[k]]
            check(not changed, where, f"{path} was trained with other settings: " + "; ".join(
                f"training.{RLLIB_FIELDS.get(k, k)} {short(saved.get(k))} there, {short(current[k])} here"
                for k in changed) + " (Algorithm.from_checkpoint restores it with its own)")
        # Algorithm's own version syncs its env runner groups, which this algorithm does not have.
        Checkpointable.restore_from_path(self, resolved, *args, **kwargs)

    def save_to_path(self, path=None, *args, **kwargs) -> str:
        """RLlib's checkpoint, plus ``meta.json``: the sha256 of every file (verified on restore, as the CLI's
        checkpoints) and the settings it was trained with. A URI (``s3://``) is written by RLlib alone, unverified."""
        saved = super().save_to_path(None if path is None else local_path(path), *args, **kwargs)
        if "://" not in str(saved):
            folder = Path(saved)
            meta = {"settings": self._settings(), "checksums": checkpoint_checksums(folder)}
            (folder / META).write_text(json.dumps(meta, indent=1))
        return saved

    def _settings(self) -> dict:
        """The settings a checkpoint must be restored with (the deep level's config, the members), as JSON has them."""
        return json.loads(json.dumps({**to_dict(self.trainer.cfg), "members": self.trainer.members}))

    # Tune's checkpoints (Trainable's hooks; Algorithm's versions time themselves with metrics setup made).
    def save_checkpoint(self, checkpoint_dir: str) -> None:
        self.save_to_path(checkpoint_dir)

    def load_checkpoint(self, checkpoint_dir: str) -> None:
        self.restore_from_path(checkpoint_dir)


@contextmanager
def potential_errors():
    """A potential that was not finite on a state (the shaping wrapper's one line) as ``training.potential``'s."""
    try:
        yield
    except PotentialError as err:
        raise ConfigError("training.potential", str(err)) from None


def local_path(path) -> str:
    """``path`` as RLlib's pyarrow file system takes it: a URI (``s3://...``) as given, a local path absolute (a
    relative one fails there with ``ArrowInvalid: URI has empty scheme``)."""
    return str(path) if "://" in str(path) else str(Path(path).expanduser().resolve())


def checkpoint_dir(path, where: str) -> str:
    """A checkpoint to restore: a local one must be a directory whose files match the checksums its ``meta.json``
    recorded (else one line naming the file, not pyarrow's or pickle's error)."""
    resolved = local_path(path)
    if "://" not in resolved:
        check(Path(resolved).is_dir(), where,
              f"{path}: {'not a directory' if Path(resolved).exists() else 'no such checkpoint directory'}")
        problem = checkpoint_problem(Path(resolved))
        check(problem is None, where, f"damaged checkpoint {problem}")
    return resolved


def register() -> None:
    """Register :class:`ActivePassiveDQN` with Tune as ``"ActivePassiveDQN"``. Tune keeps registered names in the
    running Ray session (a name registered before ``ray.init`` is sent to it then), so a later session would not
    know the name: every :class:`ActivePassiveDQNConfig` registers it again (RLlib re-registers its own algorithms
    on every lookup)."""
    register_trainable(NAME, ActivePassiveDQN)


register()


def train_levels(ctxs: list[LevelContext]) -> list[LevelResult]:
    """Train (or resume) the deep level of one or several seeds (one trainer, one stacked module); their results in
    the order of ``ctxs``. Each seed resumes from its own newest intact checkpoint; seeds that resumed behind the
    others train alone (in lockstep among themselves) until they catch up. The level trains as an
    :class:`ActivePassiveDQN` (one ``train()`` per evaluation or checkpoint)."""
    algo = ActivePassiveDQN.for_levels(ctxs)
    try:
        while not algo.trainer.finished():
            algo.train()
        return algo.trainer.finish()
    finally:
        algo.stop()
