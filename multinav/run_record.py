"""What a run is: its identity (the resolved config without where it is written or how it is scheduled; maps by
content) and its record ``run.yaml``, read and checked as one."""

from __future__ import annotations

import hashlib
from pathlib import Path

from multinav.config import ConfigError, check, from_dict, read_yaml, to_dict
from multinav.envs.maps import MapError, RoomsMap
from multinav.experiment import ExperimentConfig, load_experiment
from multinav.integrity import difference, run_remedy
from multinav.levels import LevelConfig


def map_hashes(exp: ExperimentConfig) -> dict[str, str]:
    """sha256 of each level's map *text* (a map is data: the same name or path with edited content is another
    map)."""
    return {level.name: _map_digest(level.env.map) for level in exp.levels}


def _map_digest(spec: str) -> str:

    try:
        return hashlib.sha256("\n".join(RoomsMap.load(spec).rows).encode()).hexdigest()
    except MapError:  # a map that no longer loads: its spec is all that identifies it
        return f"missing:{spec}"


def run_identity(config: dict) -> dict:
    """What makes two runs the same run: the resolved config without where it is written (``out``), how it is
    scheduled (``max_concurrent``, ``batch_seeds``) and its provenance; maps enter by content (see :func:`map_hashes`). Both sides
    go through the config classes, so fields added with defaults after a run started do not change its identity."""
    exp = from_dict(ExperimentConfig, {**config, "levels": [
        from_dict(LevelConfig, level, f"levels.{level['name']}") for level in config["levels"]]}, "")
    identity = to_dict(exp)
    for key in ("out", "max_concurrent", "batch_seeds", "provenance"):
        identity.pop(key, None)
    for level in identity["levels"]:
        level["env"]["map"] = _map_digest(level["env"]["map"])
    return identity


def read_run_record(path: Path) -> dict:
    """A run's ``run.yaml``, parsed and checked to be a run config (a truncated one is named, not half-read)."""
    remedy = f"restore it, or {run_remedy(Path(path).parent)}"
    try:
        record = read_yaml(path)
        check(isinstance(record, dict) and isinstance(record.get("levels"), list), str(path), "not a run record")
        for level in record["levels"]:
            check(isinstance(level, dict) and isinstance(level.get("name"), str), str(path), "a level has no name")
        run_identity(record)
    except ConfigError as err:
        what = err.what if err.where == str(path) else str(err)
        raise ConfigError(str(path), f"damaged ({what}); {remedy}") from None
    return record


def load_run(record: str | Path):
    """The experiment of one run from its ``run.yaml``, checked by :func:`read_run_record` first (so that a damaged
    record is named as such, not read as a config with a field missing)."""
    read_run_record(Path(record))
    return load_experiment(str(record))


def check_made_by(exp: ExperimentConfig, seed: int, remedy: str) -> dict | None:
    """The record of ``exp``'s run of ``seed`` (None if it has not started), checked to have been made by this
    config on these maps (by content, however a map was named): a difference, or outputs without their record, is
    one line naming the key or file, ending with ``remedy``."""
    run_dir = exp.run_dir(seed)
    record = run_dir / "run.yaml"
    if not record.exists():
        made = [name for name in ("models", "logs", "finished.json") if (run_dir / name).exists()]
        if made:  # a record deleted after a kill: which config made these outputs is unknown
            raise ConfigError(str(record), f"missing, but {run_dir} holds a run's {made[0]}: restore its run.yaml "
                              f"or {run_remedy(run_dir)}")
        return None
    old = read_run_record(record)
    old_maps = (old.get("provenance") or {}).get("maps") or {}
    for level, digest in map_hashes(exp).items():
        if level in old_maps and old_maps[level] != digest:
            raise ConfigError(str(record), f"the map of level {level!r} changed since this run started "
                              f"(its content hash differs): restore the map or {remedy}")
    new = to_dict(exp.for_seed(seed))
    specs = {level["name"]: level["env"]["map"] for level in new["levels"]}
    for level in old["levels"]:  # same content (checked above), however the map was named when it started
        if level["name"] in old_maps and level["name"] in specs:
            level["env"]["map"] = specs[level["name"]]
    change = difference(run_identity(old), run_identity(new))
    if change is not None:
        raise ConfigError(str(record), f"this run directory was made by a different config ({change}): {remedy}")
    return old
