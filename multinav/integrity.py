"""What a run reads is what was written for it: its identity on resume, and every file it reads checked before use.

A run is identified by its resolved config (:func:`multinav.runs.run_identity`), the content of the maps it reads,
the content of the runs it is shaped ``from:`` (:func:`source_digest`) and, for a deep level, the config its
checkpoints recorded; a resume that differs in any of them is refused naming what changed. Outputs without a
``run.yaml`` cannot be vouched for and are refused too.

Files are checked before use: ``run.yaml`` and ``finished.json`` must parse, and every file of a finished level
(``models/<level>/``) must match the sha256 its ``level.json`` recorded (:func:`level_checksums`). Errors are
:class:`~multinav.config.ConfigError` naming the file and what to do.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from multinav.config import ConfigError, check, read_yaml, to_dict

LEVEL_RECORD = "level.json"


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


# ====================================================================================================== level files
def level_checksums(models: Path) -> dict[str, str]:
    """sha256 of each file a level wrote directly into ``models/<level>/`` (tables, V̂*), for its ``level.json``;
    checkpoint directories carry their own (``meta.json``)."""
    return {p.name: sha256_file(p) for p in sorted(Path(models).iterdir())
            if p.is_file() and p.name != LEVEL_RECORD and not p.name.startswith(".")} if Path(models).is_dir() else {}


def read_level_record(models: Path, remedy: str) -> dict | None:
    """A finished level's ``level.json`` (None if the level has not finished), after checking it and every file it
    lists against its checksum; ``remedy`` says what to do about a damaged one."""
    marker = Path(models) / LEVEL_RECORD
    if not marker.exists():
        return None
    info = read_json(marker, remedy)
    fields = {"steps": int, "step_offset": int, "value": bool, "checksums": dict}
    for key, kind in fields.items():
        what = " to verify the level's files against" if key == "checksums" else ""
        check(isinstance(info, dict) and isinstance(info.get(key), kind), str(marker),
              f"damaged or written by an older multinav (no {key!r}{what}); {remedy}")
    for name, digest in info["checksums"].items():
        check(isinstance(name, str) and Path(name).name == name and isinstance(digest, str), str(marker),
              f"damaged (lists {name!r}, not a file of this level); {remedy}")
        file = Path(models) / name
        check(file.is_file(), str(file), f"missing (listed in {LEVEL_RECORD}); {remedy}")
        check(sha256_file(file) == digest, str(file),
              f"does not match its checksum in {LEVEL_RECORD} (truncated or changed since it was written); {remedy}")
    check(not info["value"] or "value.npy" in info["checksums"], str(marker), f"damaged (value.npy unlisted); {remedy}")
    for name in level_checksums(models):  # a table put next to them would be read (`test --load` prefers passive.npy)
        check(name in info["checksums"], str(Path(models) / name), f"not written by this level (not listed in "
              f"{LEVEL_RECORD}): remove it, or {remedy}")
    return info


def read_json(path: Path, remedy: str) -> Any:
    """A JSON file we wrote; unreadable, not UTF-8 or not JSON is one line naming it."""
    try:
        return json.loads(Path(path).read_bytes().decode("utf-8"))
    except OSError as err:
        raise ConfigError(str(path), f"cannot read: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(str(path), f"damaged (not UTF-8 text at offset {err.start}); {remedy}") from None
    except ValueError as err:
        raise ConfigError(str(path), f"damaged (not JSON: {err}); {remedy}") from None


def run_remedy(run_dir: Path) -> str:
    return f"delete the run directory {run_dir} to train the run again"


def check_finished(run_dir: Path, seed: int) -> None:
    """``finished.json`` of a run says it finished, for this seed."""
    path = Path(run_dir) / "finished.json"
    remedy = "delete it, and the same command checks the run's levels and writes it again"
    info = read_json(path, remedy)
    check(isinstance(info, dict) and info.get("seed") == seed and isinstance(info.get("levels"), dict), str(path),
          f"damaged (not the record of seed {seed}'s finished run); {remedy}")


# ====================================================================================================== identity
def read_run_record(path: Path) -> dict:
    """A run's ``run.yaml``, parsed and checked to be a run config (a truncated one is named, not half-read)."""
    from multinav.runs import run_identity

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
    from multinav.hierarchy import load_experiment

    read_run_record(Path(record))
    return load_experiment(str(record))


def difference(old: Any, new: Any, where: str = "", then: str = "in the run") -> str | None:
    """The first dotted key at which ``old`` and ``new`` differ, with both values (levels matched by name): ``<key>:
    <old> <then>, <new> now``."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in [*old, *(k for k in new if k not in old)]:
            sub = f"{where}.{key}" if where else str(key)
            if key not in old or key not in new:
                return f"{sub}: {_text(old.get(key, '(absent)'))} {then}, {_text(new.get(key, '(absent)'))} now"
            found = difference(old[key], new[key], sub, then)
            if found:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list) and where.endswith("levels") \
            and all(isinstance(x, dict) and "name" in x for x in old + new):
        old_names, new_names = [x["name"] for x in old], [x["name"] for x in new]
        if old_names != new_names:
            return f"{where}: {old_names} {then}, {new_names} now"
        for a, b in zip(old, new):
            found = difference(a, b, f"{where}.{a['name']}", then)
            if found:
                return found
        return None
    return None if old == new else f"{where}: {_text(old)} {then}, {_text(new)} now"


def _text(value: Any) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 80 else text[:77] + "..."


def source_digest(run_dir: str | Path) -> str:
    """Content hash of a finished run used as a shaping source: its config's identity and every file under its
    ``models/`` (the level records without their timing), so a source replaced by another run is another source."""
    from multinav.runs import run_identity

    run_dir = Path(run_dir)
    digest = hashlib.sha256()
    digest.update(json.dumps(run_identity(read_run_record(run_dir / "run.yaml")), sort_keys=True).encode())
    models = run_dir / "models"
    for path in sorted(models.rglob("*")) if models.is_dir() else []:
        if not path.is_file() or any(part.startswith(".") for part in path.relative_to(models).parts):
            continue
        digest.update(str(path.relative_to(models)).encode() + b"\0")
        if path.name == LEVEL_RECORD:
            info = read_json(path, run_remedy(run_dir))
            digest.update(json.dumps({k: v for k, v in info.items() if k != "seconds"}, sort_keys=True).encode())
        else:
            digest.update(sha256_file(path).encode())
    return digest.hexdigest()


def source_hashes(exp) -> dict[str, str]:
    """:func:`source_digest` of each level shaped by another run's directory, by level name."""
    names = {level.name for level in exp.levels}
    return {level.name: source_digest(level.shaping.source) for level in exp.levels
            if level.shaping is not None and level.shaping.source not in names}


def check_run_files(exp, seed: int, record: dict) -> None:
    """Before a run is resumed or skipped: its shaping sources unchanged, its deep checkpoints made by this config,
    its finished levels and ``finished.json`` intact (each error names the file and what changed or what to do)."""
    run_dir = exp.run_dir(seed)
    recorded = (record.get("provenance") or {}).get("sources") or {}
    sources = {level.name: level.shaping.source for level in exp.levels if level.shaping is not None}
    for level, digest in source_hashes(exp).items():
        check(recorded.get(level) == digest, str(run_dir / "run.yaml"),
              f"the run that shapes level {level!r} ({sources[level]}) "
              + ("changed since this run started (its content hash differs): restore it or use another --out"
                 if level in recorded else "is not recorded by this run: use another --out"))
    check_checkpoint_configs(exp, seed)
    for level in exp.levels:
        read_level_record(run_dir / "models" / level.name, run_remedy(run_dir))
    if (run_dir / "finished.json").exists():
        check_finished(run_dir, seed)


def check_checkpoint_configs(exp, seed: int) -> None:
    """Each deep level's checkpoints were written under this config's algorithm and evaluation sections (their
    ``meta.json`` records both): a config changed under a run is refused naming the key, whatever run.yaml says."""
    for level in exp.levels:
        models = exp.run_dir(seed) / "models" / level.name
        if level.algorithm.kind != "dqn" or not models.is_dir():
            continue
        from multinav.rllib.level import list_checkpoints  # torch: only for deep levels

        now = json.loads(json.dumps({"algorithm": to_dict(level.algorithm), "evaluation": to_dict(level.evaluation)},
                                    default=str))
        for ckpt in list_checkpoints(models):
            try:
                meta = json.loads((ckpt / "meta.json").read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                continue  # a damaged checkpoint: passed over on resume, with a notice (newest_intact)
            if not isinstance(meta, dict):
                continue
            old = {section: {k: v for k, v in (meta.get(section) or {}).items() if k in now[section]}
                   for section in now}
            new = {section: {k: v for k, v in now[section].items() if k in old[section]} for section in now}
            change = difference(old, new, f"levels.{level.name}", "in this checkpoint")
            check(change is None, str(ckpt / "meta.json"), f"written under another config ({change}): use the "
                  "config that made the run, or another --out")
