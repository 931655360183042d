"""Potential-based reward shaping from the level above (the paper's biased MDP, Definition of M^b_i).

The potential of level i is Φ = V̂*_{i+1} ∘ φ_i and the shaping term F(s, a, s') = γΦ(s') − Φ(s). By default Φ is
*not* zeroed at episode end, so the shaped return differs from the true one by γⁿΦ(s_n) − Φ(s_0): the persistent
exploration bias the paper argues for. ``return_invariant=True`` is the variant of Grzes (2017) compared in Fig. 3:
Φ(s') = 0 at every episode end (goal or time limit).

One function builds every shaped level, :func:`shape_level`: the registered ids (``gymnasium.make(id,
shaping={...})``, Ray's ``env_config["shaping"]``, through :func:`shape_from_run`), the deep trainer, and the tabular
kernel (which reads the potential table, γ and the return-invariant flag off the wrapper it returns), so what we
train on and what a third-party learner gets cannot drift apart.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from multinav.config import ConfigError, check, from_dict

#: What ``step`` returns as the reward: r + F (a learner trained on the shaped level) or r (Algorithm 1's stream,
#: whose active learner reads r + F from ``info``).
REWARDS = ("shaped", "true")


def shaping_term(phi_s: float, phi_next: float, gamma: float, done: bool, return_invariant: bool) -> float:
    """F = γΦ(s') − Φ(s), with Φ(s') = 0 at episode end only for return-invariant shaping."""
    if return_invariant and done:
        phi_next = 0.0
    return gamma * phi_next - phi_s


class ShapedReward(gym.Wrapper):
    """Adds potential-based shaping to any env whose observations the potential understands.

    ## Rewards

    With ``reward="shaped"`` ``step`` returns r + F, so any gymnasium learner trains on the shaped level; with
    ``reward="true"`` (the default) it returns r, as the passive learner of Algorithm 1 needs, and the active one
    reads r + F from ``info``, so one stream of transitions feeds both learners.

    ## Info

    ``reset``: ``potential`` = Φ(s_0). ``step``: ``potential`` = the Φ(s') used in F (0 at episode end if
    return-invariant), ``shaping`` = F, ``true_reward`` = r, ``shaped_reward`` = r + F; so the step reward of the
    shaped level is ``true_reward + gamma * potential − potential of the previous step`` exactly.

    ``potential`` is Φ on the wrapped env's observations, or a :class:`RunPotential` (a finished run's level,
    :func:`potential_from_run`), composed here with the mapping from this env to that level.
    """

    def __init__(self, env: gym.Env, potential: "Callable[[Any], float] | RunPotential", gamma: float,
                 return_invariant: bool = False, reward: str = "true"):
        super().__init__(env)
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {list(REWARDS)}, got {reward!r}")
        if isinstance(potential, RunPotential):
            potential = potential.on(env)
        self.potential, self.gamma, self.return_invariant, self.reward = potential, gamma, return_invariant, reward
        self._phi = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._phi = float(self.potential(obs))
        return obs, {**info, "potential": self._phi}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = terminated or truncated
        phi_next = 0.0 if self.return_invariant and done else float(self.potential(obs))
        f = shaping_term(self._phi, phi_next, self.gamma, done, self.return_invariant)
        shaped = reward + f
        info = {**info, "potential": phi_next, "shaping": f, "true_reward": reward, "shaped_reward": shaped}
        self._phi = phi_next
        return obs, shaped if self.reward == "shaped" else reward, terminated, truncated, info

    def resume(self, obs: Any) -> None:
        """Continue a running episode at ``obs`` (an inner env restored from a checkpoint): Φ(s) of that state."""
        self._phi = float(self.potential(obs))

    def potential_table(self) -> np.ndarray:
        """Φ by state id of the wrapped tabular product env: what the compiled tabular learners look up."""
        return tabulate_potential(self.potential, product_of(self.env))


def tabulate_potential(potential: Callable[[Any], float], product_env: Any) -> np.ndarray:
    """Φ by state id of a tabular product env."""
    return np.array([potential(product_env.observation(s)) for s in range(product_env.model.n_states)])


def shape_level(env: gym.Env, potential: "Callable[[Any], float] | RunPotential", shaping: Any, level_gamma: float,
                reward: str = "true") -> ShapedReward:
    """The shaped level: ``env`` with Φ, γ = ``shaping.gamma`` (null: ``level_gamma``) and ``shaping``'s
    return-invariant flag. ``shaping`` is a level's :class:`~multinav.config.ShapingConfig` or a registered id's
    :class:`EnvShapingConfig`."""
    gamma = level_gamma if shaping.gamma is None else shaping.gamma
    return ShapedReward(env, potential, gamma, return_invariant=shaping.return_invariant, reward=reward)


# ====================================================================================================== from a run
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
        from multinav.envs.registration import describe, env_kind
        from multinav.mappings import make_mapping, make_potential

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
    from multinav.hierarchy import load_finished_level
    from multinav.integrity import load_run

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


def product_of(env: gym.Env) -> Any:
    """The :class:`~multinav.envs.tasks.TaskProduct` inside ``env``'s wrappers (gymnasium 1.x wrappers do not
    forward attributes such as ``task`` or ``model``)."""
    from multinav.envs.tasks import TaskProduct

    return find_wrapper(env, TaskProduct)


def find_wrapper(env: gym.Env, cls: type) -> Any:
    """The outermost ``cls`` in ``env``'s chain of wrappers (``env`` itself included)."""
    inner = env
    while not isinstance(inner, cls):
        if not isinstance(inner, gym.Wrapper):
            raise TypeError(f"{env} has no {cls.__name__} inside")
        inner = inner.env
    return inner
