"""An experiment: its schema (a hierarchy of levels, the seeds it runs), and loading it from YAML with ``--set``
overrides, paths resolved against the file that names them."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from multinav.config import (INT64_LIMIT, MAX_RUNS, ConfigError, check, check_name, check_seeds, from_dict,
                             load_yaml, parse_yaml, read_yaml, to_dict, yaml_problem)
from multinav.levels import LevelConfig, is_deep


@dataclass
class ExperimentConfig:
    """An experiment: a hierarchy of levels, run once per seed."""

    name: str  # outputs go to <out>/<name>/seed<S>/
    levels: list[LevelConfig]  # the hierarchy, most abstract level first
    runs: int = 1  # number of runs; run i uses seed + i
    seed: int = 0  # seed of the first run
    seeds: list[int] | None = None  # explicit seeds (overrides runs and seed)
    out: str = "outputs"  # output root directory
    max_concurrent: int | None = None  # runs at once (workers or Tune trials); null = one per CPU (machine, cluster)
    # Deep experiments: seeds trained together per trial (one process, one stacked module); null: 3 if the deep
    # levels update on env steps, 1 if on episodes (:attr:`seeds_per_trial`). On env steps every seed updates every
    # few steps, all at once, so a batch shares each SGD step's fixed cost and trials of 3 + 2 seeds pack two arms
    # best onto 2 cores; on episodes a seed updates after its own episode ends, so a batch mostly trains one seed's
    # members, at a higher cost than that seed alone. Measured: REPRODUCTION.md §Seeds per trial.
    batch_seeds: int | None = None
    overrides: list[str] = field(default_factory=list)  # the --set assignments that made this config from its file
    provenance: dict | None = None  # written into run.yaml (commit, diff, versions, map hashes); informative only

    def validate(self, where: str) -> None:
        check_name(self.name, f"{where}name")
        check(bool(self.levels), f"{where}levels", "must list at least one level")
        check(0 < self.runs <= MAX_RUNS, f"{where}runs", f"must be in [1, {MAX_RUNS}], got {self.runs}")
        check(0 <= self.seed and self.seed + self.runs <= INT64_LIMIT, f"{where}seed",
              f"must be >= 0 (and seed + runs within 64 bits), got {self.seed}")
        if self.seeds is not None:
            check_seeds(self.seeds, f"{where}seeds")
            check(len(self.seeds) <= MAX_RUNS, f"{where}seeds", f"must list at most {MAX_RUNS} seeds")
            # `seeds` wins over `seed` and `runs`: one that disagrees with it (an edited run.yaml) is an error, not
            # silently ignored.
            check(self.seed == self.seeds[0] and self.runs == len(self.seeds), f"{where}seed",
                  f"seed {self.seed} and runs {self.runs} disagree with seeds {self.seeds}: with seeds, seed must "
                  "be its first and runs its length (or give seed and runs without seeds)")
        check(self.max_concurrent is None or self.max_concurrent > 0, f"{where}max_concurrent",
              f"must be > 0 or null, got {self.max_concurrent}")
        check(self.batch_seeds is None or 0 < self.batch_seeds <= MAX_RUNS, f"{where}batch_seeds",
              f"must be in [1, {MAX_RUNS}], got {self.batch_seeds}")
        names = [level.name for level in self.levels]
        for i, level in enumerate(self.levels):
            check(names.count(level.name) == 1, f"{where}levels.{level.name}", "duplicate level name")
            if level.shaping is not None and level.shaping.value == "exact":
                check(level.shaping.source in names[:i] and not is_deep(self.levels[names.index(
                    level.shaping.source)]), f"levels.{level.name}.shaping.value",
                      "exact needs a tabular upper level of this experiment (its model and γ)")
            if level.shaping is not None and level.shaping.fill_unvisited is not None:
                fill, where_fill = level.shaping.fill_unvisited, f"levels.{level.name}.shaping.fill_unvisited"
                check(fill in names[:i] and not is_deep(self.levels[names.index(fill)]), where_fill,
                      f"{fill!r} is not a tabular level above this one")
                check(fill != level.shaping.source, where_fill, "names the level the potential comes from")
                check(level.shaping.value == "passive", where_fill, "the exact V* has no unvisited state")
            if level.shaping is not None and level.shaping.source not in names[:i]:
                check(level.shaping.source not in names, f"levels.{level.name}.shaping.from",
                      f"level {level.shaping.source!r} is not above this level")
                check(Path(level.shaping.source).is_dir(), f"levels.{level.name}.shaping.from",
                      f"{level.shaping.source!r} is neither an upper level nor a run directory")

    @property
    def seeds_per_trial(self) -> int:
        """``batch_seeds``, or its default for this experiment's deep levels (see the field's comment)."""
        if self.batch_seeds is not None:
            return self.batch_seeds
        on_episodes = any(is_deep(level) and level.algorithm.update_on == "episodes"
                          for level in self.levels)
        return 1 if on_episodes else 3

    @property
    def run_seeds(self) -> list[int]:
        return list(self.seeds) if self.seeds is not None else [self.seed + i for i in range(self.runs)]

    @property
    def run_name(self) -> str:
        """The experiment's directory: its name, plus a hash of its ``--set`` overrides if it has any, so a run
        with overrides never lands in (or is refused by) the directory of the experiment as written."""
        if not self.overrides:
            return self.name
        digest = hashlib.sha256("\n".join(self.overrides).encode()).hexdigest()[:8]
        return f"{self.name}+{digest}"

    def run_dir(self, seed: int) -> Path:
        return Path(self.out) / self.run_name / f"seed{seed}"

    def for_seed(self, seed: int) -> "ExperimentConfig":
        return from_dict(ExperimentConfig, {**to_dict(self), "seed": seed, "seeds": [seed], "runs": 1,
                                            "provenance": None}, "")


# ====================================================================================================== loading
def _parse_levels(raw: dict) -> dict:
    """Levels are a list in YAML; they are addressed by name in errors and ``--set``."""
    levels = raw.get("levels")
    check(isinstance(levels, list), "levels", "must be a list of levels")
    for i, level in enumerate(levels):
        check(isinstance(level, dict) and isinstance(level.get("name"), str), f"levels[{i}].name",
              "every level needs a name")
    return raw


#: Keys whose override does not change what a run computes (where it goes, how many, which seeds, its name), so
#: they do not give the run a directory of its own.
PLACEMENT_KEYS = {"out", "runs", "seed", "seeds", "max_concurrent", "batch_seeds", "name"}


#: Keys a user's ``--set`` may not change, and what to do instead: where runs go and which seeds they are (each has
#: its flag, and a flag's value would silently replace the key's), and the run record's own keys (an ``overrides``
#: set would rewrite the record of the assignments that made the run, and with it the run's directory).
NOT_SETTABLE = {"runs": "use --runs", "seed": "use --seed", "seeds": "use --seed and --runs (or seeds: in the "
                "experiment file)", "out": "use --out",
                "overrides": "the run record's list of --set assignments is written by --set itself",
                "provenance": "the run record's provenance is written by the run itself"}


def check_settable(assignment: str, where: str = "--set ") -> None:
    """A user's ``dotted.key=value`` does not assign a key of :data:`NOT_SETTABLE` (one line naming what to use);
    ``where`` prefixes the key in the error."""
    key = assignment.partition("=")[0].split(".")[0]
    check(key not in NOT_SETTABLE, f"{where}{key}", f"cannot be set this way: {NOT_SETTABLE.get(key)}")


def apply_override(raw: dict, assignment: str, record: bool = True) -> None:
    """``dotted.key=value`` into the raw config; ``levels.<name>.`` addresses a level by name. With ``record``, an
    override of a key outside :data:`PLACEMENT_KEYS` is recorded in ``raw["overrides"]`` (normalised ``key=value``)."""
    key, sep, text = assignment.partition("=")
    check(bool(sep) and bool(key), f"--set {assignment}", "expected dotted.key=value")
    try:
        value = load_yaml(text) if text else ""
    except yaml.YAMLError as err:
        raise ConfigError(f"--set {key}", f"value is {yaml_problem(err)}") from None
    parts, node = key.split("."), raw
    for depth, part in enumerate(parts[:-1]):
        where = f"--set {'.'.join(parts[:depth + 1])}"
        if depth == 1 and parts[0] == "levels":
            matches = [level for level in node if level.get("name") == part]
            check(bool(matches), where, f"no level named {part!r}")
            node = matches[0]
            continue
        check(isinstance(node, dict), where, "is not a section")
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        check(isinstance(child, (dict, list)), where, "is not a section")
        node = child
    check(isinstance(node, dict), f"--set {key}", "is not a section")
    node[parts[-1]] = value
    if record and key not in PLACEMENT_KEYS:
        recorded = [o for o in raw.get("overrides") or [] if o.partition("=")[0] != key]
        raw["overrides"] = recorded + [f"{key}={json.dumps(value)}"]  # JSON is YAML: re-appliable


def load_experiment(path: str | None, overrides: list[str] = (), out: str | None = None) -> ExperimentConfig:
    """Read, override and validate an experiment (the bundled default when ``path`` is None); ``out`` (a path, taken
    as written: never parsed as YAML) replaces the config's output root, which for a run's ``run.yaml`` is the
    default ``outputs``, not the root it recorded."""
    if path is None:
        from importlib import resources

        where = "default.yaml"
        raw = parse_yaml((resources.files("multinav") / where).read_text(), where)
    else:
        raw, where = read_yaml(path), str(path)
    check(isinstance(raw, dict), where, "must be a mapping")
    check(not ("grid" in raw and "experiment" in raw and "levels" not in raw), where,
          "is a tune config (an experiment and a grid), not an experiment: run it with `tune --params`")
    if "base" in raw:
        raw = _derived(raw, Path(where).parent, where)
    _parse_levels(raw)
    for assignment in overrides:
        apply_override(raw, assignment)
    if out is not None:
        raw["out"] = out
    elif "provenance" in raw:
        # A run record's `out` is where that run was written, not a place this command was told to write to: its
        # re-run goes to the default, never to a recorded directory the user did not name (moved or deleted since).
        raw["out"] = ExperimentConfig.out
    levels = [_named_level(level, i) for i, level in enumerate(raw["levels"])]
    exp = from_dict(ExperimentConfig, {**raw, "levels": levels}, "")
    return resolve_paths(exp)


def _derived(raw: dict, folder: Path, where: str) -> dict:
    """An experiment written as another one plus changes (ablations): ``base`` (a YAML path relative to this file),
    ``set`` (``dotted.key=value`` assignments applied to it, part of the experiment: not recorded as overrides),
    and any top-level keys (at least ``name``) replacing the base's."""
    raw = dict(raw)
    base, assignments = raw.pop("base"), raw.pop("set", [])
    check(isinstance(base, str), f"{where}: base", f"must be the path of an experiment YAML, got {base!r}")
    check(isinstance(assignments, list) and all(isinstance(a, str) for a in assignments), f"{where}: set",
          "must be a list of dotted.key=value strings")
    check("name" in raw, f"{where}: name", "a derived experiment needs its own name")
    base_where = str(folder / base)
    derived = read_yaml(base_where)
    check(isinstance(derived, dict) and "base" not in derived, base_where, "must be a plain experiment mapping")
    _parse_levels(derived)
    for assignment in assignments:
        apply_override(derived, assignment, record=False)
    return {**derived, **raw}


def resolve_paths(exp: ExperimentConfig) -> ExperimentConfig:
    """Absolute ``out`` and ``shaping.from`` run directories: libraries below (pyarrow under RLlib's checkpoints,
    Tune's trial actors in their own working directories) must never see a path relative to some cwd."""
    exp.out = resolve_path(exp.out, "out")
    names = {level.name for level in exp.levels}
    for level in exp.levels:
        if "\n" not in level.env.map and Path(level.env.map).is_file():
            level.env.map = resolve_path(level.env.map, f"levels.{level.name}.env.map")
        if level.shaping is not None and level.shaping.source not in names:
            level.shaping.source = resolve_path(level.shaping.source, f"levels.{level.name}.shaping.from")
    return exp


def resolve_path(path: str, where: str) -> str:
    """``path`` absolute, symbolic links followed; a loop of links is a :class:`ConfigError`."""
    try:
        return str(Path(path).expanduser().resolve())
    except RuntimeError as err:  # pathlib's "Symlink loop from ..."
        raise ConfigError(where, f"{path}: a loop of symbolic links ({err})") from None


def _named_level(raw: dict, index: int) -> LevelConfig:
    return from_dict(LevelConfig, raw, f"levels.{raw['name']}")
