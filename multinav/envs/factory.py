"""Building the product envs of the hierarchy from config sections.

:func:`make_env` is how multinav builds every level: the dynamics of an :class:`~multinav.config.EnvConfig` composed
with the task of a :class:`~multinav.config.TaskConfig`; every bad value becomes a :class:`ConfigError` naming its field.
"""

from __future__ import annotations

from typing import Any

from multinav.config import ConfigError, EnvConfig, TaskConfig, check
from multinav.envs.abstract_rooms import AbstractRoomsEnv
from multinav.envs.common import check_render_mode
from multinav.envs.continuous_rooms import ContinuousRoomsEnv
from multinav.envs.fluents import make_fluents
from multinav.envs.grid_rooms import GridRoomsEnv
from multinav.envs.maps import MapError, RoomsMap
from multinav.envs.product import TaskProduct
from multinav.envs.tasks import OfficeTask, ReachTask, Task, make_task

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
