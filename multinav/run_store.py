"""One run's directory: its record (``run.yaml``: the resolved config for its seed and where it came from), the checks
before it is resumed or skipped (the same config, the same maps, the same shaping sources, intact files), and
training it (:func:`train_run`, what a Tune trial and a local worker both call).

Layout: ``<out>/<experiment>/seed<S>/`` with ``run.yaml``, ``logs/<level>/`` (``evaluation.csv``, ...),
``models/<level>/`` (checked against the sha256 its ``level.json`` records) and, once every level is done,
``finished.json``. While a process trains the run it holds an exclusive lock on ``.lock`` there (:func:`run_lock`),
so a second command on the same outputs cannot train the same run beside it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import platform
import subprocess
import time
from importlib import metadata
from pathlib import Path

import yaml

from multinav.config import ConfigError, check, to_dict
from multinav.evaluation import TEMPORARY_NAME, atomic_write_text
from multinav.experiment import ExperimentConfig
from multinav.hierarchy import run_hierarchy
from multinav.run_record import check_made_by, map_hashes, read_run_record, run_identity
from multinav.integrity import LEVEL_RECORD, check_finished, read_json, read_level_record, run_remedy, sha256_file
from multinav.levels import is_deep
from multinav.rllib.checkpoints import list_checkpoints, recorded_config_change


def provenance(deep: bool = False) -> dict:
    """Commit, uncommitted diff and package versions of the code that runs; with ``deep``, the Q-nets' kernel build
    in this process (a command's: its fallback to torch's ops is warned of on the command's stderr, where a trial's
    warning is not seen; the run record takes the training process's own, :func:`write_run_record`)."""
    repo = Path(__file__).resolve().parent.parent
    info: dict = {"python": platform.python_version()}

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    info["git_commit"] = commit.strip() if commit else None
    info["git_diff"] = git("diff", "HEAD") if commit else None
    info["packages"] = {}
    for package in ("multinav", "ray", "torch", "gymnasium", "numpy", "numba"):
        try:
            info["packages"][package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            info["packages"][package] = None
    if deep:
        from multinav.rllib.per_state import kernel_build  # torch: only for experiments with a deep level

        info["kernels"] = kernel_build()
    return info


def write_run_record(exp: ExperimentConfig, seed: int, origin: dict) -> Path:
    """``run.yaml`` of a run that starts, with ``origin`` (:func:`provenance`) and, with a deep level, what its
    Q-nets run on in this process, the one that trains it (``kernels``: a fallback to torch's ops is recorded as
    one, with its reason)."""
    run_dir = exp.run_dir(seed)
    record = to_dict(exp.for_seed(seed))
    sources = source_hashes(exp)
    kernels = {}
    if any(is_deep(level) for level in exp.levels):
        from multinav.rllib.per_state import kernel_build  # torch: only for experiments with a deep level

        kernels = {"kernels": kernel_build()}
    record["provenance"] = {**origin, **kernels, "maps": map_hashes(exp), **({"sources": sources} if sources else {})}
    _write_record(run_dir / "run.yaml", record)
    return run_dir


def _write_record(path: Path, record: dict) -> None:
    atomic_write_text(path, yaml.safe_dump(record, sort_keys=False, width=120))


def note_resume(exp: ExperimentConfig, seed: int, origin: dict) -> None:
    """Append to the run record's ``provenance.resumes`` the time and the code (commit, diff, versions) of an attempt
    that continues the run: a run resumed under newer code says so, its first commit stays where it was."""
    path = exp.run_dir(seed) / "run.yaml"
    record = yaml.safe_load(path.read_text())
    attempt = {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
               **{k: origin.get(k) for k in ("git_commit", "git_diff", "python", "packages")}}
    record.setdefault("provenance", {}).setdefault("resumes", []).append(attempt)
    _write_record(path, record)


def run_one(exp: ExperimentConfig, seed: int, report=lambda row: None) -> dict:
    """One run in this process: every level, then ``finished.json``."""
    start = time.time()
    summary = run_hierarchy(exp, seed, report)
    result = {"seed": seed, "seconds": round(time.time() - start, 3), "levels": summary}
    atomic_write_text(exp.run_dir(seed) / "finished.json", json.dumps(result, indent=1))
    return result


#: Seconds a run waits for another process's lock on it to go (a killed command's workers end within a few).
LOCK_WAIT = 15.0


@contextlib.contextmanager
def run_lock(run_dir: Path, wait: float | None = None):
    """Hold the exclusive lock of ``run_dir`` (``flock`` on its ``.lock``, released by the kernel when the process
    ends, however it ends). Held by another process for ``wait`` seconds: an OSError naming the lock file and the
    holder's pid, which ends the command with one line (two commands writing one run's checkpoints and logs would
    interleave them). ``wait``: default :data:`LOCK_WAIT`."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        deadline = time.monotonic() + (LOCK_WAIT if wait is None else wait)
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                    raise OSError(errno.EBUSY, f"this run is being trained by another command (pid {holder}): "
                                  "let it finish or stop it, then run this command again", str(path)) from None
                time.sleep(0.2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def train_run(exp: ExperimentConfig, seed: int, origin: dict, report=lambda row: None) -> dict:
    """One run as a command runs it, under its lock (:func:`run_lock`): its run record (written as it starts, so the
    records of many seeds cost nothing up front; a resumed run keeps its own and notes the attempt, ``origin``'s
    code), then :func:`run_one`."""
    with run_lock(exp.run_dir(seed)):
        if is_finished(exp, seed):  # finished by the command whose lock this one waited for
            return read_json(exp.run_dir(seed) / "finished.json", run_remedy(exp.run_dir(seed)))
        remove_temporary_files(exp.run_dir(seed))
        if (exp.run_dir(seed) / "run.yaml").exists():
            check_implementation(exp, seed, read_run_record(exp.run_dir(seed) / "run.yaml"))  # as this process has it
            note_resume(exp, seed, origin)
        else:
            write_run_record(exp, seed, origin)
        return run_one(exp, seed, report=report)


def remove_temporary_files(run_dir: Path) -> None:
    """The temporary files of atomic writes that a killed process left in the run (SIGKILL gives it no time to
    remove them); under the run's lock no write of another process is in flight."""
    for path in run_dir.rglob(".*.tmp"):
        if path.is_file() and TEMPORARY_NAME.fullmatch(path.name):
            path.unlink()


def run_label(exp: ExperimentConfig, seed: int) -> str:
    return f"{exp.name}/seed{seed}"


def check_same_run(exp: ExperimentConfig, seed: int) -> None:
    """An existing run directory may only be resumed (or skipped as finished) by the config that made it, on the
    same maps and shaping sources (:func:`multinav.run_record.check_made_by`), with its files intact
    (:func:`check_run_files`)."""
    old = check_made_by(exp, seed, "use another --out or experiment name")
    if old is not None:
        check_run_files(exp, seed, old)
        check_implementation(exp, seed, old)


def check_implementation(exp: ExperimentConfig, seed: int, record: dict) -> None:
    """An unfinished deep run resumes only on the implementation of the Q-nets its record names (``kernels``:
    ``c++`` or ``torch``): their floats differ at rounding, so a run continued on the other matches neither's
    uninterrupted run. Refused in one line naming both and why this process has its own; a record from before
    runs named it is not checked."""
    recorded = (record.get("provenance") or {}).get("kernels") or {}
    if not any(is_deep(level) for level in exp.levels) or is_finished(exp, seed) or "implementation" not in recorded:
        return
    from multinav.rllib.per_state import kernel_build  # torch: only for experiments with a deep level

    here = kernel_build(warn=False)  # refused, the error is the command's only line
    if here["implementation"] == recorded["implementation"]:
        return

    def named(build: dict) -> str:
        why = build.get("reason") if build["implementation"] == "torch" else build.get("compiler")
        return f"{build['implementation']} ({why or 'not recorded'})"

    raise ConfigError(str(exp.run_dir(seed) / "run.yaml"), f"made with implementation {named(recorded)}, but here "
                      f"it would resume on {named(here)}: a run continued on another implementation matches neither's "
                      "uninterrupted run; resume it where its implementation runs, or use another --out")


def is_finished(exp: ExperimentConfig, seed: int) -> bool:
    return (exp.run_dir(seed) / "finished.json").exists()


def source_digest(run_dir: str | Path) -> str:
    """Content hash of a finished run used as a shaping source: its config's identity and every file under its
    ``models/`` (the level records without their timing), so a source replaced by another run is another source."""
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
        if not is_deep(level) or not models.is_dir():
            continue
        for ckpt in list_checkpoints(models):
            try:
                meta = json.loads((ckpt / "meta.json").read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                continue  # a damaged checkpoint: passed over on resume, with a notice (newest_intact)
            if not isinstance(meta, dict):
                continue
            change = recorded_config_change(level, meta)
            check(change is None, str(ckpt / "meta.json"), f"written under another config ({change}): use the "
                  "config that made the run, or another --out")
