"""What a run reads is what was written for it: its identity on resume, and every file it reads checked before use.

A run is identified by its resolved config (:func:`multinav.run_record.run_identity`), the content of the maps it reads,
the content of the runs it is shaped ``from:`` (:func:`multinav.run_store.source_digest`) and, for a deep level, the config its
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

from multinav.config import ConfigError, check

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


def difference(old: Any, new: Any, where: str = "", then: str = "in the run",
               now: str = "now") -> str | None:
    """The first dotted key at which ``old`` and ``new`` differ, with both values (levels matched by name): ``<key>:
    <old> <then>, <new> <now>``."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in [*old, *(k for k in new if k not in old)]:
            sub = f"{where}.{key}" if where else str(key)
            if key not in old or key not in new:
                return f"{sub}: {_text(old.get(key, '(absent)'))} {then}, {_text(new.get(key, '(absent)'))} {now}"
            found = difference(old[key], new[key], sub, then, now)
            if found:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list) and where.endswith("levels") \
            and all(isinstance(x, dict) and "name" in x for x in old + new):
        old_names, new_names = [x["name"] for x in old], [x["name"] for x in new]
        if old_names != new_names:
            return f"{where}: {old_names} {then}, {new_names} {now}"
        for a, b in zip(old, new):
            found = difference(a, b, f"{where}.{a['name']}", then, now)
            if found:
                return found
        return None
    return None if old == new else f"{where}: {_text(old)} {then}, {_text(new)} {now}"


def _text(value: Any) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 80 else text[:77] + "..."
