"""Checkpoints of a deep level on disk: their layout, their integrity, and which one a resume or ``--load`` takes.

A checkpoint is a directory ``<models>/checkpoint_<step>`` (written under a temporary name and renamed into place)
holding the learner of one seed (both members, target nets, Adam state, in RLlib's own layout:
``learner/rl_module/default_policy`` loads with ``RLModule.from_checkpoint``), the replay buffer, the random
streams, the running training episode (the pickled product env) and the logs so far, and last ``meta.json`` with
the sha256 of every other file. A resume takes the newest checkpoint whose files match their checksums; a damaged
newer one is reported in one line naming the file (and removed, so the two kept are intact ones); stray temporary
directories of a killed save are removed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Callable

from multinav.config import ConfigError, to_dict
from multinav.integrity import difference, sha256_file

CHECKPOINT_PREFIX = "checkpoint_"
TMP_PREFIX = ".tmp_" + CHECKPOINT_PREFIX
MODULE_SUBDIR = Path("learner") / "rl_module" / "default_policy"


def checkpoint_checksums(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` but meta.json, by relative path."""
    return {str(p.relative_to(folder)): sha256_file(p) for p in sorted(folder.rglob("*"))
            if p.is_file() and p != folder / "meta.json"}


def _structure(obj: Any, path: str, out: dict[str, tuple[str, frozenset]]) -> dict[str, tuple[str, frozenset]]:
    """Class and attribute names of ``obj`` and of every multinav object or gymnasium wrapper reachable through its
    attributes, by attribute path: what a pickled env must agree on with this version's code to run."""
    cls = type(obj)
    if not (cls.__module__.startswith(("multinav", "gymnasium")) and hasattr(obj, "__dict__")):
        return out
    out[path] = (f"{cls.__module__}.{cls.__qualname__}", frozenset(vars(obj)))
    for name, value in vars(obj).items():
        if path.count(".") < 8 and not name.startswith("__"):
            _structure(value, f"{path}.{name}", out)
    return out


def env_version_problem(loaded: Any, fresh: Any) -> str | None:
    """How the env unpickled from a checkpoint differs from one this version makes (a class or attributes of it
    that this code reads and the pickle lacks), or None. A checkpoint written by another version of multinav
    unpickles into this version's classes with the old attributes, and would fail at its first step."""
    old, new = _structure(loaded, "env", {}), _structure(fresh, "env", {})
    for path, (cls, names) in new.items():
        if path not in old:
            continue
        old_cls, old_names = old[path]
        if old_cls != cls:
            return f"{path} is a {old_cls} in the checkpoint, a {cls} in this version"
        if names - old_names:
            return f"{path} ({cls}) lacks {', '.join(sorted(names - old_names))} in the checkpoint"
    return None


def checkpoint_problem(path: Path) -> str | None:
    """What is wrong with checkpoint ``path`` (a file missing, or changed since it was written: truncated, overwritten),
    naming the file; None if every file matches the checksum its meta.json recorded. A meta.json without checksums
    vouches for nothing (damaged, or written before they were recorded): a problem."""
    meta = Path(path) / "meta.json"
    try:
        recorded = json.loads(meta.read_text()).get("checksums")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError) as err:
        return f"{meta}: unreadable ({type(err).__name__})"
    if not isinstance(recorded, dict) or not recorded:
        return f"{meta}: records no checksums to verify the checkpoint's files against"
    for name, digest in recorded.items():
        file = Path(path) / name
        if not file.is_file():
            return f"{file}: missing"
        if sha256_file(file) != digest:
            return f"{file}: does not match its checksum (truncated or changed since it was written)"
    return None


def list_checkpoints(models_dir: Path) -> list[Path]:
    """Complete checkpoints of a level (meta.json written), oldest first; not verified (see :func:`newest_intact`)."""
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        return []
    return sorted(p for p in models_dir.iterdir() if p.is_dir() and p.name.startswith(CHECKPOINT_PREFIX)
                  and (p / "meta.json").exists())


def newest_intact(models_dir: Path, notice: Callable[[str], None]) -> Path | None:
    """For a resume: the newest checkpoint whose files match their checksums. Stray temporary directories of a save
    that was killed are removed; each damaged newer checkpoint is reported (``notice``, one line naming the file)
    and removed, so the two checkpoints kept from now on are intact ones."""
    models_dir = Path(models_dir)
    for stray in models_dir.glob(TMP_PREFIX + "*") if models_dir.is_dir() else []:
        shutil.rmtree(stray, ignore_errors=True)
    damaged = []
    found = None
    for path in reversed(list_checkpoints(models_dir)):
        problem = checkpoint_problem(path)
        if problem is None:
            found = path
            break
        damaged.append((path, problem))
    for path, problem in damaged:
        target = f"resuming from {found.name}" if found is not None else "no intact checkpoint: training from step 0"
        notice(f"damaged checkpoint {problem}; {target}")
        shutil.rmtree(path, ignore_errors=True)
    return found


def latest_checkpoint(path: str | Path) -> Path:
    """``path`` itself if it is a checkpoint, else the latest checkpoint under it (a models dir); absolute (RLlib's
    pyarrow filesystem refuses relative paths). A damaged one is an error (``--load``) naming the file."""
    path = Path(path).resolve()
    if (path / "meta.json").exists():
        ckpt = path
    else:
        found = list_checkpoints(path)
        if not found:
            raise FileNotFoundError(f"no deep-level checkpoint ({CHECKPOINT_PREFIX}*/meta.json) at {path}")
        ckpt = found[-1]
    problem = checkpoint_problem(ckpt)
    if problem is not None:
        intact = [p.name for p in list_checkpoints(ckpt.parent) if p != ckpt and checkpoint_problem(p) is None]
        hint = f"; intact: {', '.join(intact)}" if intact else ""
        raise ConfigError("--load", f"damaged checkpoint {problem}{hint}")
    return ckpt


def recorded_config_change(level, meta: dict, then: str = "in this checkpoint", now: str = "now") -> str | None:
    """The first key of ``level``'s algorithm and evaluation sections whose value differs from what the checkpoint's
    ``meta.json`` recorded (only keys both know: a field added since keeps its default), or None."""
    current = json.loads(json.dumps({"algorithm": to_dict(level.algorithm), "evaluation": to_dict(level.evaluation)},
                                    default=str))
    old = {section: {k: v for k, v in (meta.get(section) or {}).items() if k in current[section]}
           for section in current}
    new = {section: {k: v for k, v in current[section].items() if k in old[section]} for section in current}
    return difference(old, new, f"levels.{level.name}", then, now)
