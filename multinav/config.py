"""Typed experiment configs, loaded from YAML and validated field by field.

An experiment lists its levels top down (most abstract first). Each level names its env, task and algorithm, and a
lower level names the level (or a finished run's directory) whose passive value becomes its shaping potential.
Every bad value raises :class:`ConfigError` naming the dotted path of the field, e.g.
``levels.grid.algorithm.learning_rate: must be > 0, got -1``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A bad config value; ``str(err)`` is ``<where>: <what>``."""

    def __init__(self, where: str, what: str):
        super().__init__(f"{where}: {what}")
        self.where, self.what = where, what


def check(condition: bool, where: str, what: str) -> None:
    if not condition:
        raise ConfigError(where, what)


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against a type hint (int, float, bool, str, list[...], tuple, X | None, dataclass, Any)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None:
            check(type(None) in options, where, "must not be null")
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, where)
            except ConfigError as err:
                errors.append(err.what)
        raise ConfigError(where, " or ".join(errors))
    if origin is typing.Literal:
        check(value in typing.get_args(hint), where, f"must be one of {list(typing.get_args(hint))}, got {value!r}")
        return value
    if origin in (list, tuple):
        check(isinstance(value, (list, tuple)), where, f"must be a list, got {value!r}")
        args = typing.get_args(hint)
        if origin is tuple and args and args[-1] is not Ellipsis:
            check(len(value) == len(args), where, f"must be a list of {len(args)} items, got {value!r}")
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        return origin(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    if hint in (dict, list):
        check(isinstance(value, hint), where, f"must be a {'mapping' if hint is dict else 'list'}, got {value!r}")
        return hint(value)
    if origin is dict:
        check(isinstance(value, dict), where, f"must be a mapping, got {value!r}")
        return dict(value)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    if hint is bool:
        check(isinstance(value, bool), where, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        check(isinstance(value, int) and not isinstance(value, bool), where, f"must be an integer, got {value!r}")
        return value
    if hint is float:
        check(isinstance(value, (int, float)) and not isinstance(value, bool), where, f"must be a number, got {value!r}")
        return float(value)
    if hint is str:
        check(isinstance(value, str), where, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {hint!r} at {where}")


def from_dict(cls: type, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from a mapping: unknown keys and wrong types are errors; then ``cls.validate``."""
    if isinstance(data, cls):
        return data
    check(isinstance(data, dict), where, f"must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    # A field's YAML key is its name unless metadata says otherwise (``from`` is a Python keyword).
    fields = {f.metadata.get("key", f.name): f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    check(not unknown, (f"{where}.{unknown[0]}" if where else unknown[0]) if unknown else where,
          f"unknown key (known: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        sub = f"{where}.{name}" if where else name
        if name in data:
            kwargs[f.name] = _coerce(data[name], hints[f.name], sub)
        else:
            check(f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING, sub, "missing")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate(where)
    return obj


def to_dict(obj: Any) -> Any:
    """Plain YAML-ready data of a config (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        data = {f.metadata.get("key", f.name): to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
        # Algorithm configs carry their family as a class attribute: it goes back into the YAML as `kind`.
        return {"kind": obj.kind, **data} if "kind" not in data and hasattr(obj, "kind") else data
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


# ====================================================================================================== sections
@dataclass
class EnvConfig:
    """The dynamics of a level."""

    kind: typing.Literal["abstract_rooms", "grid_rooms", "continuous_rooms"]  # which MDP family
    map: str = "rooms8"  # bundled map name, path to an ASCII file, or the map inline
    start: Any = None  # start: a room letter (abstract) or [x, y] cell (grid, continuous); null = the map's default
    fail_p: float = 0.0  # probability that an action fails (abstract: stay; grid/continuous: uniform replacement)
    time_limit: int = 100  # episode length at which the episode is truncated
    add_edges: list[list[str]] = field(default_factory=list)  # abstract only: extra room edges (wrong abstractions)
    remove_edges: list[list[str]] = field(default_factory=list)  # abstract only: room edges to drop
    params: dict = field(default_factory=dict)  # further keyword arguments of the env (e.g. continuous dynamics)

    def validate(self, where: str) -> None:
        check(0.0 <= self.fail_p < 1.0, f"{where}.fail_p", f"must be in [0, 1), got {self.fail_p}")
        check(self.time_limit > 0, f"{where}.time_limit", f"must be > 0, got {self.time_limit}")
        if self.kind != "abstract_rooms":
            check(not self.add_edges and not self.remove_edges, f"{where}.add_edges",
                  "edges can only be changed on an abstract_rooms level")


@dataclass
class TaskConfig:
    """The task automaton composed with the dynamics."""

    kind: typing.Literal["reach", "office"] = "reach"  # reach a room colour, or the two-room office task
    goal: str | None = None  # reach only: the room letter to reach
    params: dict = field(default_factory=dict)  # further keyword arguments of the task

    def validate(self, where: str) -> None:
        if self.kind == "reach":
            check(isinstance(self.goal, str) and len(self.goal) == 1, f"{where}.goal", "reach needs one room letter")
        else:
            check(self.goal is None, f"{where}.goal", "only a reach task has a goal")


@dataclass
class ShapingConfig:
    """Where the potential of a level comes from, and how it shapes the reward."""

    source: str = field(metadata={"key": "from"})  # name of an upper level of this experiment, or the directory of a finished run's level
    return_invariant: bool = False  # zero the potential at every episode end (Grzes 2017) instead of keeping it
    gamma: float | None = None  # discount of the shaping term F = γΦ(s') − Φ(s); null = the level's own γ
    value: typing.Literal["passive", "exact"] = "passive"  # upper V̂*: the passive learner's max-Q, or exact V*


@dataclass
class EvaluationConfig:
    """Greedy evaluation of the level's output (passive) policy on a separate unshaped env."""

    interval: int = 1000  # training steps between evaluations (and one at step 0)
    episodes: int = 10  # greedy episodes per evaluation

    def validate(self, where: str) -> None:
        check(self.interval > 0, f"{where}.interval", f"must be > 0, got {self.interval}")
        check(self.episodes > 0, f"{where}.episodes", f"must be > 0, got {self.episodes}")
