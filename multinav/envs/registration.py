"""The registered ids of multinav's envs (built by :func:`multinav.envs.factory.make_env`).

Registered ids (with gymnasium by importing :mod:`multinav`, and with Ray Tune by :func:`register_envs`):

* the dynamics alone: ``multinav/AbstractRooms-v0``, ``multinav/GridRooms-v0`` (``gymnasium.make`` keyword arguments
  are the env class's);
* the paper's levels, dynamics × task: ``multinav/Rooms4Abstract-v0``, ``multinav/Rooms4Grid-v0``,
  ``multinav/Rooms8Abstract-v0``, ``multinav/Rooms8Grid-v0``, ``multinav/OfficeAbstract-v0``,
  ``multinav/OfficeGrid-v0`` (``gymnasium.make`` takes ``env=`` and ``task=`` sections, each replacing the default
  section whole, and a ``shaping=`` section);
* the continuous dynamics and the office task on them: ``multinav/ContinuousRooms-v0``, ``multinav/OfficeContinuous-v0``.

With Ray every id takes an ``env_config`` with the keys ``env``, ``task`` and ``shaping``, like the YAML sections of
a level; a section given replaces the id's default section whole (the bare ids only fix the env ``kind``).

The ``shaping`` section (:class:`multinav.run_potential.EnvShapingConfig`: ``from`` a finished run's directory, ``level``,
``return_invariant``, ``gamma``, ``reward``) wraps the level in :class:`multinav.shaping.ShapedReward` with
Φ = V̂* ∘ φ of that run's level, built as the hierarchy builds it; by default ``step`` returns the shaped reward.
What reads a finished run is a layer above the envs: :mod:`multinav.run_potential` installs it here
(:func:`install_run_shaping`) when it is imported, which ``import multinav`` (and so the import of any of its
modules, this one included) does first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym

from multinav.config import EnvConfig, TaskConfig, check, from_dict
from multinav.envs.factory import ENTRY_POINTS, make_env

#: The function that shapes a product env by a ``shaping`` section (env, section, where) -> env, installed by the
#: layer that knows finished runs.
_run_shaping: list[Callable] = []


def install_run_shaping(shape: Callable) -> None:
    """Install what applies a composed id's ``shaping`` section (:func:`multinav.run_potential.shape_from_run`)."""
    _run_shaping[:] = [shape]

def make_from_sections(env: dict, task: dict, render_mode: str | None = None,
                       shaping: dict | None = None) -> gym.Env:
    """:func:`make_env` from plain YAML-like sections (the entry point of the composed ids), shaped by a finished
    run's level if ``shaping`` is given (:func:`multinav.run_potential.shape_from_run`)."""
    product = make_env(from_dict(EnvConfig, env, "env"), from_dict(TaskConfig, task, "task"), render_mode=render_mode)
    if shaping is None:
        return product
    check(bool(_run_shaping), "shaping", "needs multinav.run_potential (import multinav)")
    return _run_shaping[0](product, shaping, "shaping")


# ====================================================================================================== ids
@dataclass(frozen=True)
class RegisteredEnv:
    """A registered id: the bare dynamics of ``kind`` (no task), or a level with default sections."""

    id: str
    kind: str
    env: dict = field(default_factory=dict)  # default env section (without kind) of a level
    task: dict | None = None  # default task section; None: the bare dynamics

    @property
    def sections(self) -> dict[str, dict]:
        return {"env": {"kind": self.kind, **self.env}, "task": dict(self.task or {})}


#: Tabular ids: the bare dynamics, and the paper's levels with their settings (Figs. 2a, 2b and 6 in
#: docs/reference.md §Fig. 2a, §Fig. 2b, §Fig. 6).
TABULAR_ENVS: list[RegisteredEnv] = [
    RegisteredEnv("multinav/AbstractRooms-v0", "abstract_rooms"),
    RegisteredEnv("multinav/GridRooms-v0", "grid_rooms"),
    RegisteredEnv("multinav/Rooms4Abstract-v0", "abstract_rooms",
                  {"map": "rooms4", "start": "r", "fail_p": 0.1, "time_limit": 30}, {"kind": "reach", "goal": "y"}),
    RegisteredEnv("multinav/Rooms4Grid-v0", "grid_rooms",
                  {"map": "rooms4", "start": [1, 9], "fail_p": 0.04, "time_limit": 50}, {"kind": "reach", "goal": "y"}),
    RegisteredEnv("multinav/Rooms8Abstract-v0", "abstract_rooms",
                  {"map": "rooms8", "start": "g", "fail_p": 0.1, "time_limit": 30}, {"kind": "reach", "goal": "G"}),
    RegisteredEnv("multinav/Rooms8Grid-v0", "grid_rooms",
                  {"map": "rooms8", "start": [2, 3], "fail_p": 0.04, "time_limit": 70}, {"kind": "reach", "goal": "G"}),
    RegisteredEnv("multinav/OfficeAbstract-v0", "abstract_rooms",
                  {"map": "office", "start": "G", "fail_p": 0.1, "time_limit": 30}, {"kind": "office"}),
    RegisteredEnv("multinav/OfficeGrid-v0", "grid_rooms",
                  {"map": "office", "start": [9, 1], "fail_p": 0.04, "time_limit": 70}, {"kind": "office"}),
]

#: Continuous ids. Add continuous levels here.
CONTINUOUS_ENVS: list[RegisteredEnv] = [
    RegisteredEnv("multinav/ContinuousRooms-v0", "continuous_rooms"),
    RegisteredEnv("multinav/OfficeContinuous-v0", "continuous_rooms",
                  {"map": "office", "start": [16, 6], "fail_p": 0.03, "time_limit": 200}, {"kind": "office"}),
]


def registered_envs() -> list[RegisteredEnv]:
    """Every id multinav registers."""
    return TABULAR_ENVS + CONTINUOUS_ENVS


#: The keys of a Ray ``env_config``.
ENV_CONFIG_KEYS = ("env", "task", "shaping")


def ray_env_creator(entry: RegisteredEnv) -> Callable[[dict], gym.Env]:
    """The Ray env creator of an id: ``env_config`` sections ``env``/``task`` replace the id's defaults whole;
    ``shaping`` shapes it (a run directory given to Ray should be absolute: env runners have their own cwd)."""
    def create(env_config: dict) -> gym.Env:
        unknown = sorted(set(env_config) - set(ENV_CONFIG_KEYS))
        check(not unknown, f"env_config.{unknown[0]}" if unknown else "env_config",
              f"unknown key (known: {', '.join(ENV_CONFIG_KEYS)})")
        sections = entry.sections
        env = dict(env_config.get("env", sections["env"]))
        env.setdefault("kind", entry.kind)
        return make_from_sections(env, dict(env_config.get("task", sections["task"])),
                                  shaping=env_config.get("shaping"))
    return create


def register_envs(with_ray: bool = True) -> list[str]:
    """Register every id with gymnasium (once) and, with ``with_ray``, with Ray Tune; returns the ids."""
    entries = registered_envs()
    for entry in entries:
        if entry.id in gym.registry:
            continue
        if entry.task is None:
            gym.register(entry.id, entry_point=ENTRY_POINTS[entry.kind])
        else:
            gym.register(entry.id, entry_point="multinav.envs.registration:make_from_sections", kwargs=entry.sections)
    if with_ray:
        from ray.tune.registry import register_env  # Ray: only when asked for (gymnasium users need none)

        for entry in entries:
            register_env(entry.id, ray_env_creator(entry))
    return [entry.id for entry in entries]
