"""One level of the hierarchy: its config, what its learner receives, and what it hands to the level below.

A learner family (tabular Q-learning, Delayed Q-learning, active/passive DQN) plugs in by registering an algorithm
config class and a runner ``run(ctx: LevelContext) -> LevelResult`` in :data:`ALGORITHMS`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from multinav.config import (MAX_EVALUATIONS, ConfigError, EnvConfig, EvaluationConfig, ShapingConfig, TaskConfig,
                             check, check_name, from_dict)

#: algorithm kind -> (its config class, its runner ``run(ctx) -> LevelResult``) as "module:name". Modules are
#: imported only when used, so loading a tabular config never imports Ray or torch.
ALGORITHMS: dict[str, tuple[str, str]] = {
    "q_learning": ("multinav.tabular.q_learning:QLearningConfig", "multinav.tabular.runners:run_q_learning"),
    "delayed_q": ("multinav.tabular.delayed_q:DelayedQConfig", "multinav.tabular.runners:run_delayed_q"),
    "value_iteration": ("multinav.tabular.value_iteration:ValueIterationConfig",
                        "multinav.tabular.runners:run_value_iteration"),
    "dqn": ("multinav.rllib.config:DQNConfig", "multinav.rllib.batch:run_level"),
}


#: Algorithm kinds of a deep level (a network trained on RLlib's new API stack); every other kind is tabular.
DEEP = frozenset({"dqn"})


def is_deep(level: "LevelConfig") -> bool:
    return level.algorithm.kind in DEEP


def first_logged_step(level: "LevelConfig") -> int:
    """The level step at which a deep level's logs first reach the disk: they are written with its checkpoints
    (every ``checkpoint_interval`` steps and at the end), its evaluations (at step 0 and every interval) with them;
    what ``plot --in-progress`` and ``analyze episodes`` wait for."""
    return min(level.algorithm.checkpoint_interval, level.algorithm.total_steps)


def _load(target: str) -> Any:
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


def algorithm_class(kind: str) -> type:
    return _load(ALGORITHMS[kind][0])


def algorithm_runner(kind: str) -> Callable[["LevelContext"], "LevelResult"]:
    return _load(ALGORITHMS[kind][1])


@dataclass
class LevelConfig:
    """A level of the hierarchy: dynamics, task, learner, and where its shaping potential comes from."""

    name: str  # the level's name (the bundled experiments use abstract, grid, continuous)
    env: EnvConfig  # dynamics
    task: TaskConfig  # task automaton composed with the dynamics
    algorithm: Any  # learner config; its ``kind`` selects the family (see multinav.levels.ALGORITHMS)
    shaping: ShapingConfig | None = None  # null: no shaping (the top level, or a baseline)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)  # greedy evaluation of the output

    def validate(self, where: str) -> None:
        check_name(self.name, f"{where}.name")
        # A level is addressed as `levels.<name>.<key>` by --set: a dot in its name would split the address.
        check("." not in self.name, f"{where}.name", f"must not contain '.', got {self.name!r}")
        check(isinstance(self.algorithm, dict) or hasattr(self.algorithm, "kind"), f"{where}.algorithm",
              "must be a mapping with a kind")
        if isinstance(self.algorithm, dict):
            kind = self.algorithm.get("kind")
            check(kind in ALGORITHMS, f"{where}.algorithm.kind", f"must be one of {sorted(ALGORITHMS)}, got {kind!r}")
            body = {k: v for k, v in self.algorithm.items() if k != "kind"}
            self.algorithm = from_dict(algorithm_class(kind), body, f"{where}.algorithm")
        tabular = self.env.kind != "continuous_rooms"
        deep = self.algorithm.kind == "dqn"
        if tabular and deep:
            raise ConfigError(f"{where}.algorithm.kind", "dqn needs a continuous_rooms level")
        if not tabular and not deep:
            raise ConfigError(f"{where}.algorithm.kind", f"{self.algorithm.kind} needs a tabular level")
        if deep and self.algorithm.tandem:
            check(self.shaping is None, f"{where}.algorithm.tandem", "is for a level without shaping (with shaping "
                  "the passive learner is Algorithm 1's: algorithm.passive)")
        evaluations = self.algorithm.total_steps // self.evaluation.interval + 1
        check(evaluations <= MAX_EVALUATIONS, f"{where}.evaluation.interval",
              f"total_steps {self.algorithm.total_steps} / interval {self.evaluation.interval} = {evaluations} "
              f"evaluations, at most {MAX_EVALUATIONS} (each is a row of evaluation.csv, held in memory): "
              "raise the interval")


@dataclass
class LevelContext:
    """Everything a level's learner receives from the hierarchy."""

    level: LevelConfig
    seed: np.random.SeedSequence  # the level's own; spawn one child per random stream
    logs_dir: Path  # <run>/logs/<level>/ : evaluation.csv and training logs
    models_dir: Path  # <run>/models/<level>/ : the learners' tables or checkpoints
    make_env: Callable[[], Any]  # builds this level's unshaped product env (dynamics × task)
    potential: Callable[[Any], float] | None  # Φ on this level's observations; None = no shaping
    step_offset: int  # training steps of the levels above: total_step = step + step_offset
    report: Callable[[dict], None]  # called after every evaluation with its row (progress, Tune)


@dataclass
class LevelResult:
    """What a trained level hands down: its step count and, for a tabular level, V̂* (the potential of the level
    below; a deep level is the bottom one and hands down none)."""

    steps: int
    value_table: np.ndarray | None = None  # tabular levels: V̂* by state id of the level's product model
