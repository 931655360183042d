"""Building the product envs of the hierarchy from config sections, and their registered ids.

:func:`make_env` is how multinav builds every level: the dynamics of an :class:`~multinav.config.EnvConfig` composed
with the task of a :class:`~multinav.config.TaskConfig`; every bad value becomes a :class:`ConfigError` naming its field.

Registered ids (with gymnasium by importing :mod:`multinav`, and with Ray Tune by :func:`register_envs`):

* the dynamics alone: ``multinav/AbstractRooms-v0``, ``multinav/GridRooms-v0`` (``gymnasium.make`` keyword arguments
  are the env class's);
* the paper's levels, dynamics × task: ``multinav/Rooms4Abstract-v0``, ``multinav/Rooms4Grid-v0``,
  ``multinav/Rooms8Abstract-v0``, ``multinav/Rooms8Grid-v0``, ``multinav/OfficeAbstract-v0``,
  ``multinav/OfficeGrid-v0`` (``gymnasium.make`` takes ``env=`` and ``task=`` sections, each replacing the default
  section whole, and a ``shaping=`` section);
* if :mod:`multinav.envs.continuous_rooms` imports: ``multinav/ContinuousRooms-v0``, ``multinav/OfficeContinuous-v0``.

With Ray every id takes an ``env_config`` with the keys ``env``, ``task`` and ``shaping``, like the YAML sections of
a level; a section given replaces the id's default section whole (the bare ids only fix the env ``kind``).

The ``shaping`` section (:class:`multinav.shaping.EnvShapingConfig`: ``from`` a finished run's directory, ``level``,
``return_invariant``, ``gamma``, ``reward``) wraps the level in :class:`multinav.shaping.ShapedReward` with
Φ = V̂* ∘ φ of that run's level, built as the hierarchy builds it; by default ``step`` returns the shaped reward.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym

from multinav.config import ConfigError, EnvConfig, TaskConfig, check, from_dict
from multinav.envs.abstract_rooms import AbstractRoomsEnv
from multinav.envs.common import check_render_mode
from multinav.envs.grid_rooms import GridRoomsEnv
from multinav.envs.maps import MapError, RoomsMap
from multinav.envs.tasks import OfficeTask, ReachTask, Task, TaskProduct, make_fluents, make_task

#: env kind → entry point of its dynamics.
ENTRY_POINTS = {
    "abstract_rooms": "multinav.envs.abstract_rooms:AbstractRoomsEnv",
    "grid_rooms": "multinav.envs.grid_rooms:GridRoomsEnv",
    "continuous_rooms": "multinav.envs.continuous_rooms:ContinuousRoomsEnv",
}


# ====================================================================================================== building
def make_env(env: EnvConfig, task: TaskConfig, where: str = "", render_mode: str | None = None) -> TaskProduct:
    """The product of the level's dynamics with its task; errors name fields under ``<where>.env`` / ``.task``."""
    at = f"{where}." if where else ""
    try:
        rooms_map = RoomsMap.load(env.map)
    except MapError as err:
        raise ConfigError(f"{at}env.map", str(err)) from None
    check(env.start is not None, f"{at}env.start",
          "required: a room letter (abstract_rooms) or an [x, y] cell (grid_rooms, continuous_rooms)")
    the_task = _make_task(task, rooms_map, f"{at}task", exact=env.kind != "continuous_rooms")

    if env.kind == "abstract_rooms":
        check(isinstance(env.start, str), f"{at}env.start", f"must be a room letter, got {env.start!r}")
        for key, edges in (("add_edges", {"add": env.add_edges}), ("remove_edges", {"remove": env.remove_edges})):
            try:
                rooms_map = rooms_map.with_edges(**edges)
            except MapError as err:
                raise ConfigError(f"{at}env.{key}", str(err)) from None
        _check_map(rooms_map.validate_room, env.start, f"{at}env.start")
        start: Any = env.start
        # The office fluents read "interact" (bip), which the abstract rooms only have as an extra action.
        kwargs: dict[str, Any] = {"interact_action": the_task.fluent_set.interacts}
        cls: type = AbstractRoomsEnv
    else:
        check(isinstance(env.start, (list, tuple)) and len(env.start) == 2
              and all(isinstance(v, int) and not isinstance(v, bool) for v in env.start),
              f"{at}env.start", f"must be an [x, y] cell of two integers, got {env.start!r}")
        start, kwargs = tuple(env.start), {}
        _check_map(rooms_map.validate_start, start, f"{at}env.start")
        if env.kind == "grid_rooms":
            cls = GridRoomsEnv
        else:
            from multinav.envs.continuous_rooms import ContinuousRoomsEnv
            cls = ContinuousRoomsEnv
    # A gymnasium argument, not a config field: its error names it (and stays a plain ValueError).
    check_render_mode(render_mode, cls.metadata["render_modes"])
    try:
        inner = cls(rooms_map, start, env.fail_p, env.time_limit, render_mode=render_mode, **kwargs, **env.params)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{at}env.params", str(err)) from None
    return TaskProduct(inner, the_task)


def _check_map(validate: Any, value: Any, where: str) -> None:
    try:
        validate(value)
    except MapError as err:
        raise ConfigError(where, str(err)) from None


def _make_task(task: TaskConfig, rooms_map: RoomsMap, where: str, exact: bool) -> Task:
    """The task of a config on a map (:func:`multinav.envs.tasks.make_task`); ``exact``: the level is tabular, so
    its product needs an exact model."""
    if task.kind == "reach":  # built in code, not validated (validation turns aliases into formulas)
        check(not task.params, f"{where}.params", "a reach task takes no params")
        _check_map(rooms_map.validate_room, task.goal, f"{where}.goal")
    logic, formula, fluents = task.formula_form()
    try:
        fluent_set = make_fluents(fluents, rooms_map.rooms, task.params)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}.params", str(err)) from None
    for letter in fluent_set.rooms:
        _check_map(rooms_map.validate_room, letter, f"{where}.params")
    the_task = make_task(logic, formula, fluent_set, f"{where}.formula")
    if exact:
        problem = the_task.exact_model_problem(rooms_map.rooms)
        check(problem is None, where, f"{problem}; a tabular level needs its exact model")
    return the_task


def make_from_sections(env: dict, task: dict, render_mode: str | None = None,
                       shaping: dict | None = None) -> gym.Env:
    """:func:`make_env` from plain YAML-like sections (the entry point of the composed ids), shaped by a finished
    run's level if ``shaping`` is given (:func:`multinav.shaping.shape_from_run`)."""
    product = make_env(from_dict(EnvConfig, env, "env"), from_dict(TaskConfig, task, "task"), render_mode=render_mode)
    if shaping is None:
        return product
    from multinav.shaping import shape_from_run

    return shape_from_run(product, shaping, "shaping")


def env_kind(product: TaskProduct) -> str:
    """The env kind (``abstract_rooms``, ...) of a product env's dynamics."""
    cls = type(product.env.unwrapped)
    return next(kind for kind, target in ENTRY_POINTS.items() if target == f"{cls.__module__}:{cls.__name__}")


def describe(kind: str, product: TaskProduct) -> str:
    """A level in one phrase for error messages: kind, map and task."""
    task = product.task
    if isinstance(task, ReachTask):
        what = f"reach {task.goal}"
    elif isinstance(task, OfficeTask):
        what = "office"
    else:
        what = f"a formula of {task.dfa.n_states} automaton states"
    return f"{kind}, map {product.rooms_map.name}, task {what}"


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

#: Continuous ids: registered only if multinav.envs.continuous_rooms imports. Add continuous levels here.
CONTINUOUS_ENVS: list[RegisteredEnv] = [
    RegisteredEnv("multinav/ContinuousRooms-v0", "continuous_rooms"),
    RegisteredEnv("multinav/OfficeContinuous-v0", "continuous_rooms",
                  {"map": "office", "start": [16, 6], "fail_p": 0.03, "time_limit": 200}, {"kind": "office"}),
]


def registered_envs() -> list[RegisteredEnv]:
    """Every id multinav registers in this installation."""
    try:
        importlib.import_module("multinav.envs.continuous_rooms")
    except ImportError:
        return list(TABULAR_ENVS)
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
        from ray.tune.registry import register_env

        for entry in entries:
            register_env(entry.id, ray_env_creator(entry))
    return [entry.id for entry in entries]
