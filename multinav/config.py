"""Typed experiment configs, loaded from YAML and validated field by field.

An experiment lists its levels top down (most abstract first). Each level names its env, task and algorithm, and a
lower level names the level (or a finished run's directory) whose passive value becomes its shaping potential.
Every bad value raises :class:`ConfigError` naming the dotted path of the field, e.g.
``levels.grid.algorithm.learning_rate: must be > 0, got -1``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from multinav.envs.logic import FormulaError, parse
from multinav.envs.tasks import OFFICE_FORMULA, reach_formula
from multinav.errors import ConfigError, check, read_utf8  # noqa: F401  (the schema's errors, for its users)


#: Integers must fit in 64 bits: numpy arrays, numba kernels and seeds all hold them as int64.
INT64_LIMIT = 2 ** 63
#: Longest experiment or level name (it is a directory name; Tune trial names add to it).
MAX_NAME_LENGTH = 100


def _check_number(value: Any, where: str) -> None:
    """Integers within int64, floats finite (NaN or ±inf would train garbage without an error)."""
    if isinstance(value, bool):
        return
    if isinstance(value, int):
        check(-INT64_LIMIT <= value < INT64_LIMIT, where, f"must fit in 64 bits (|x| < 2**63), got {value}")
    elif isinstance(value, float):
        check(math.isfinite(value), where, f"must be a finite number, got {value}")


def _check_data(value: Any, where: str) -> None:
    """:func:`_check_number` on every number inside free-form data (``Any`` fields, ``params`` mappings)."""
    if isinstance(value, dict):
        for key, item in value.items():
            _check_data(item, f"{where}.{key}")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_data(item, f"{where}[{i}]")
    else:
        _check_number(value, where)


def check_name(name: Any, where: str) -> None:
    """A plain name: one path component of a run's directory (no '/', no '..', no leading dot, not too long)."""
    check(isinstance(name, str) and bool(name), where, f"must be a non-empty string, got {name!r}")
    check("/" not in name and "\\" not in name and ".." not in name and not name.startswith(".")
          and name.isprintable() and len(name) <= MAX_NAME_LENGTH, where,
          f"must be a plain name (no '/', no '..', no leading '.', printable, at most {MAX_NAME_LENGTH} "
          f"characters), got {name[:MAX_NAME_LENGTH + 20]!r}{'…' if len(name) > MAX_NAME_LENGTH + 20 else ''}")


def check_seeds(seeds: list[int], where: str) -> None:
    """A seed list: non-empty, every seed ≥ 0, no seed twice (a duplicate would train one run twice)."""
    check(bool(seeds), where, "must list at least one seed")
    negative = [s for s in seeds if s < 0]
    check(not negative, where, f"seeds must be >= 0, got {negative[0] if negative else None}")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1}) if len(set(seeds)) < len(seeds) else []
    check(not repeated, where, f"lists seed {repeated[0] if repeated else None} more than once")


def read_yaml(path: str | Path) -> Any:
    """A YAML file's data; a missing file, text that is not UTF-8 and bad YAML are one-line errors naming it."""
    file = Path(path)
    check(file.is_file(), str(path), "not a regular file" if file.exists() else "no such file")
    try:
        text = read_utf8(file)
    except ValueError as err:
        raise ConfigError(str(path), str(err)) from None
    except OSError as err:
        raise ConfigError(str(path), f"cannot read: {err.strerror}") from None
    return parse_yaml(text, str(path))


#: Deepest nesting of a YAML document, and most values it may expand to through aliases: beyond them PyYAML's
#: recursive composer overflows the stack, and a few aliases of aliases make billions of values (configs have tens).
MAX_YAML_DEPTH = 100
MAX_YAML_VALUES = 1_000_000


class _StrictLoader(yaml.SafeLoader):
    """safe_load that refuses a mapping with a key written twice (PyYAML keeps the last one, silently), a document
    nested deeper than :data:`MAX_YAML_DEPTH` and one expanding to more than :data:`MAX_YAML_VALUES` values."""

    depth = 0

    def compose_node(self, parent, index):
        if self.depth == MAX_YAML_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_YAML_DEPTH} levels deep",
                                              self.peek_event().start_mark)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1

    def construct_document(self, node):
        values, height = _expanded(node)
        if values > MAX_YAML_VALUES or height > MAX_YAML_DEPTH:
            raise yaml.constructor.ConstructorError(
                None, None, f"aliases expand it to more than {MAX_YAML_VALUES} values or {MAX_YAML_DEPTH} levels",
                node.start_mark)
        return super().construct_document(node)

    def construct_mapping(self, node, deep=False):
        firsts: dict = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` may override keys: that is its purpose
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = firsts.setdefault(key, key_node)
            except TypeError:  # an unhashable key: PyYAML's own error names it
                continue
            if first is not key_node:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first on line {first.start_mark.line + 1})",
                    key_node.start_mark)
        return super().construct_mapping(node, deep)

    def construct_bounded_int(self, node):
        """An integer, or an error at its mark if Python refuses to read it (more than 4300 digits)."""
        try:
            return self.construct_yaml_int(node)
        except ValueError:
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {len(node.value)} characters, too long to read", node.start_mark) from None


_StrictLoader.add_constructor("tag:yaml.org,2002:int", _StrictLoader.construct_bounded_int)


def _expanded(root: yaml.Node) -> tuple[int, int]:
    """Values under a composed YAML node and its height, aliases expanded (a shared node counts at every use),
    computed without recursion; an alias inside its own anchor is an error."""
    done: dict[int, tuple[int, int]] = {}
    open_nodes: set[int] = set()
    stack = [root]
    while stack:
        node = stack[-1]
        if isinstance(node, yaml.MappingNode):
            children = [item for pair in node.value for item in pair]
        else:
            children = node.value if isinstance(node, yaml.SequenceNode) else []
        pending = [child for child in children if id(child) not in done]
        if pending and id(node) not in open_nodes:
            open_nodes.add(id(node))
            for child in pending:
                if id(child) in open_nodes:
                    raise yaml.constructor.ConstructorError(None, None, "an alias inside its own anchor",
                                                            child.start_mark)
            stack.extend(pending)
            continue
        stack.pop()
        if id(node) not in done:
            done[id(node)] = (min(1 + sum(done[id(c)][0] for c in children), MAX_YAML_VALUES + 1),
                              1 + max((done[id(c)][1] for c in children), default=0))
    return done[id(root)]


def load_yaml(text: str) -> Any:
    """YAML data of ``text``, strictly: a duplicate key is an error (:class:`yaml.YAMLError`)."""
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader


def parse_yaml(text: str, where: str) -> Any:
    """:func:`load_yaml`, errors as one line naming ``where``, the line and the column."""
    try:
        return load_yaml(text)
    except yaml.YAMLError as err:
        raise ConfigError(where, yaml_problem(err)) from None


def yaml_problem(err: yaml.YAMLError) -> str:
    """One line: what is wrong and where (line, column: 1-based)."""
    mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"not valid YAML: {problem}{at}"


def check_writable_dir(path: str | Path, where: str) -> None:
    """``path`` is, or can be created as, a directory we can write to, on a disk with free space: checked before
    anything runs, so an unwritable ``--out`` is one line instead of a traceback halfway through."""
    target = Path(path).expanduser().absolute()
    check(not target.exists() or target.is_dir(), where, f"{target} exists and is not a directory")
    existing = target
    while not existing.exists():
        existing = existing.parent
    check(existing.is_dir(), where, f"cannot create {target}: {existing} is not a directory")
    check(os.access(existing, os.W_OK | os.X_OK), where, f"cannot write to {existing} "
          f"({'read-only file system' if _read_only(existing) else 'permission denied'})")
    usage = shutil.disk_usage(existing)
    check(usage.total > 0, where, f"cannot create {target}: {existing} is on a virtual file system, "
          "which holds no files")
    check(usage.free > 0, where, f"no space left on the device of {existing}")


def _read_only(path: Path) -> bool:
    return bool(os.statvfs(path).f_flag & os.ST_RDONLY)


def physical_memory() -> int:
    """Bytes of RAM of this machine: the bound of anything a config makes us allocate at once."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against a type hint (int, float, bool, str, list[...], tuple, X | None, dataclass, Any)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        _check_data(value, where)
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
                if err.where != where:  # the value has this option's shape; one of its fields is wrong
                    raise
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
        _check_data(value, where)
        return hint(value)
    if origin is dict:
        check(isinstance(value, dict), where, f"must be a mapping, got {value!r}")
        _check_data(value, where)
        return dict(value)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    if hint is bool:
        check(isinstance(value, bool), where, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        check(isinstance(value, int) and not isinstance(value, bool), where, f"must be an integer, got {value!r}")
        _check_number(value, where)
        return value
    if hint is float:
        check(isinstance(value, (int, float)) and not isinstance(value, bool), where, f"must be a number, got {value!r}")
        _check_number(value, where)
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


LOGIC_NAMES = {"ltlf": "LTLf", "ldlf": "LDLf"}


@dataclass
class TaskConfig:
    """The task composed with the dynamics: an LTLf or LDLf formula over a fluent set, or an alias of the paper's.

    Validation makes the config canonical: the aliases ``reach`` (with ``goal``) and ``office`` become their
    reference formulas (docs/reference.md §Formulas) as ``ldlf`` tasks, so a run written either way is the same run.
    """

    kind: typing.Literal["ltlf", "ldlf", "reach", "office"] = "reach"  # a formula's logic, or a paper task's alias
    goal: str | None = None  # reach only: the room letter to reach
    formula: str | None = None  # ltlf/ldlf: the formula (multinav.envs.logic gives the syntax)
    fluents: typing.Literal["rooms", "office"] | None = None  # ltlf/ldlf: what the atoms mean (rooms: colour names)
    params: dict = field(default_factory=dict)  # office fluents: room1, room2, p_closed, p_person

    def validate(self, where: str) -> None:
        if self.kind == "reach":
            check(isinstance(self.goal, str) and len(self.goal) == 1, f"{where}.goal", "reach needs one room letter")
            check(not self.params, f"{where}.params", "a reach task takes no params")
        else:
            check(self.goal is None, f"{where}.goal", "only a reach task has a goal")
        if self.kind in ("reach", "office"):
            for name in ("formula", "fluents"):
                check(getattr(self, name) is None, f"{where}.{name}", f"an alias ({self.kind}) has no {name}")
            self.kind, self.formula, self.fluents = self.formula_form()
            self.goal = None
            return
        check(isinstance(self.formula, str), f"{where}.formula", f"an {self.kind} task needs a formula")
        check(self.fluents is not None, f"{where}.fluents", "a formula needs its fluent set: rooms or office")
        check(self.fluents == "office" or not self.params, f"{where}.params", "rooms fluents take no params")
        try:
            parse(self.formula, self.kind)
        except FormulaError as err:
            other = "ltlf" if self.kind == "ldlf" else "ldlf"
            try:
                parse(self.formula, other)
                hint = f"; it parses as {LOGIC_NAMES[other]}: set {where}.kind={other}"
            except FormulaError:
                hint = ""
            raise ConfigError(f"{where}.formula", f"{err} (read as {LOGIC_NAMES[self.kind]}, the task's kind{hint})") from None

    def formula_form(self) -> tuple[str, str, str]:
        """(logic, formula, fluent set) of this task, aliases included (a config built in code is not validated)."""
        if self.kind == "reach":
            return "ldlf", reach_formula(self.goal), "rooms"
        if self.kind == "office":
            return "ldlf", OFFICE_FORMULA, "office"
        return self.kind, self.formula, self.fluents


@dataclass
class ShapingConfig:
    """Where the potential of a level comes from, and how it shapes the reward."""

    source: str = field(metadata={"key": "from"})  # name of an upper level of this experiment, or the directory of a finished run's level
    return_invariant: bool = False  # zero the potential at every episode end (Grzes 2017) instead of keeping it
    gamma: float | None = None  # discount of the shaping term F = γΦ(s') − Φ(s); null = the level's own γ
    value: typing.Literal["passive", "exact"] = "passive"  # upper V̂*: the passive learner's max-Q, or exact V*
    different_map: bool = False  # the upper level's map differs from this level's on purpose (else an error)
    fill_unvisited: str | None = None  # an upper level whose V̂* gives Φ where the source level never visited

    def validate(self, where: str) -> None:
        # γ ≤ 0 or > 1 (or NaN) is no discount: F = γΦ(s') − Φ(s) would reward standing still or running away.
        check(self.gamma is None or 0.0 < self.gamma <= 1.0, f"{where}.gamma", f"must be in (0, 1], got {self.gamma}")


@dataclass
class EvaluationConfig:
    """Greedy evaluation of the level's output (passive) policy on a separate unshaped env."""

    interval: int = 1000  # training steps between evaluations (and one at step 0)
    episodes: int = 10  # greedy episodes per evaluation
    final_episodes: int = 0  # deep levels: greedy episodes per member of a final evaluation (final.csv); 0 = none

    def validate(self, where: str) -> None:
        check(self.interval > 0, f"{where}.interval", f"must be > 0, got {self.interval}")
        check(0 <= self.final_episodes <= MAX_EVALUATION_EPISODES, f"{where}.final_episodes",
              f"must be in [0, {MAX_EVALUATION_EPISODES}], got {self.final_episodes}")
        check(0 < self.episodes <= MAX_EVALUATION_EPISODES, f"{where}.episodes",
              f"must be in [1, {MAX_EVALUATION_EPISODES}] (every evaluation runs them all, holding one result per "
              f"episode), got {self.episodes}")


#: Bounds of an evaluation schedule: beyond them a level spends its time evaluating, and its log outgrows memory.
MAX_EVALUATION_EPISODES = 100_000
MAX_EVALUATIONS = 100_000
#: Most runs of one experiment (each is a directory, a run record and a stream of progress reports).
MAX_RUNS = 1_000_000
