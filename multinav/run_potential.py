"""The potential of a finished run's level, for a level below: Φ = V̂* ∘ φ read from the run's saved value table.

:func:`potential_from_run` is how a later experiment (``shaping.from: <run directory>``), a registered id
(``gymnasium.make(id, shaping={...})``) or any third-party learner takes a potential from a run.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from multinav.config import ConfigError, check, from_dict
from multinav.envs.factory import describe, env_kind
from multinav.envs.registration import install_run_shaping
from multinav.hierarchy import load_finished_level
from multinav.run_record import load_run
from multinav.mappings import make_mapping, make_potential
from multinav.shaping import ShapedReward, product_of, shape_level


@dataclass
class EnvShapingConfig:
    """The ``shaping`` section of a registered id: Φ from a level of a finished run."""

    source: str = field(metadata={"key": "from"})  # directory of a finished run (``<out>/<experiment>/seed<S>``)
    level: str | None = None  # which of its levels gives V̂*; null = its bottom level
    return_invariant: bool = False  # zero the potential at every episode end (Grzes 2017) instead of keeping it
    gamma: float | None = None  # γ of F; null = the γ the run shaped the level below ``level`` with (else its own)
    reward: typing.Literal["shaped", "true"] = "shaped"  # what step returns; r, r + F and F are always in info

    def validate(self, where: str) -> None:
        check(self.gamma is None or 0.0 < self.gamma <= 1.0, f"{where}.gamma", f"must be in (0, 1], got {self.gamma}")


@dataclass
class RunPotential:
    """A finished run's level as a source of potentials: V̂* by state id of its product env, and the γ to shape with.

    :meth:`on` gives Φ = V̂* ∘ φ on the observations of a level below (the mapping chosen from the two levels'
    kinds, :func:`multinav.mappings.make_mapping`), exactly as the hierarchy builds it.
    """

    run_dir: Path
    level: str  # the level's name in the run
    kind: str  # its env kind
    env: Any  # its product env (state ids of ``value``)
    value: np.ndarray  # V̂* by state id (``models/<level>/value.npy``)
    gamma: float  # default γ of F (see EnvShapingConfig.gamma)

    def on(self, env: gym.Env, where: str = "shaping.from") -> Callable[[Any], float]:
        """Φ on ``env``'s observations; a level that does not fit ``env`` (kind, map, automaton) is a ConfigError."""
        lower = product_of(env)
        kind = env_kind(lower)
        problem = None
        if lower.rooms_map.rows != self.env.rooms_map.rows:
            problem = "different maps"
        elif _automaton(lower.task) != _automaton(self.env.task):
            problem = "different task automata"
        mapping = None
        if problem is None:
            try:
                mapping = make_mapping(kind, lower, self.kind, self.env, where)
            except ConfigError as err:
                problem = err.what
        if problem is not None:
            raise ConfigError(where, f"level {self.level!r} of {self.run_dir} ({describe(self.kind, self.env)}) does "
                                     f"not fit this env ({describe(kind, lower)}): {problem}")
        return make_potential(mapping, self.env, self.value)


def _automaton(task: Any) -> tuple:
    """What must agree between two levels' tasks for V̂* of one to mean something on the other: the automaton
    (states, guards over named atoms) and the fluents feeding it (which rooms, what kind)."""
    return type(task.fluent_set), task.rooms, task.dfa


def potential_from_run(run_dir: str | Path, level: str | None = None, where: str = "shaping.from") -> RunPotential:
    """The potential source of a finished run's level (default: its bottom level), for the level below's env:
    ``ShapedReward(env, potential_from_run(run, "abstract"), gamma, reward="shaped")`` or ``.on(env)``.

    Bad input (not a run directory, no such level, a level that has not finished or has no value table) is a
    :class:`ConfigError` at ``where``.
    """
    run = Path(run_dir).expanduser().resolve()
    check((run / "run.yaml").is_file(), where, f"{run_dir} has no run.yaml: not a run directory")
    exp = load_run(run / "run.yaml")
    names = [lvl.name for lvl in exp.levels]
    name = names[-1] if level is None else level
    check(name in names, where, f"{run_dir} has no level {name!r} (levels: {', '.join(names)})")
    index = names.index(name)
    trained = load_finished_level(run, exp.levels[index])
    check(trained is not None, where, f"level {name!r} of {run_dir} has not finished")
    check(trained.value is not None, where, f"level {name!r} of {run_dir} has no value table (a deep level)")
    n_states = trained.env.model.n_states
    check(trained.value.shape == (n_states,), where, f"the value table of level {name!r} of {run_dir} has shape "
          f"{trained.value.shape}, its env has {n_states} states (made by another version of multinav?)")
    shaped_by_it = [lvl for lvl in exp.levels[index + 1:] if lvl.shaping is not None and lvl.shaping.source == name]
    if shaped_by_it:  # the γ the hierarchy shaped with (shaping.gamma, else that level's own γ)
        below = shaped_by_it[0]
        gamma = below.algorithm.gamma if below.shaping.gamma is None else below.shaping.gamma
    else:
        gamma = exp.levels[index].algorithm.gamma
    return RunPotential(run, name, trained.kind, trained.env, trained.value, float(gamma))


def shape_from_run(env: gym.Env, section: dict | EnvShapingConfig, where: str = "shaping") -> ShapedReward:
    """A registered id's ``shaping`` section applied to its product env ``env``."""
    cfg = from_dict(EnvShapingConfig, section, where)
    source = potential_from_run(cfg.source, cfg.level, f"{where}.from")
    return shape_level(env, source.on(env, f"{where}.from"), cfg, source.gamma, reward=cfg.reward)


install_run_shaping(shape_from_run)  # the registered ids' ``shaping`` section (multinav.envs.registration)
