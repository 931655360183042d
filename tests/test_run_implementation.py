"""A deep run's run.yaml names the implementation of the Q-nets that trained it (``provenance.kernels``: ``c++`` or
``torch`` and why), a fallback to torch's ops on a fresh run too; a resume that would run on the other is one line
naming both and why, exit 2, nothing written: MULTINAV_PER_STATE=torch, no compiler, a compiler that fails, a bad
MULTINAV_KERNEL_TARGET, a MULTINAV_CACHE that is a file (the last two may be refused earlier, by the environment's
check: one line all the same). Through ``python -m multinav train`` from a temporary working directory, relative
paths."""

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import pytest
import yaml

from multinav import ray_session
from multinav.rllib import per_state
from test_signals import DEEP, train

pytestmark = pytest.mark.skipif(per_state.library() is None, reason="no C++ compiler")

#: A few hundred steps, a checkpoint on the way: a run whose level record is removed resumes from it.
TINY = {**DEEP, "levels": [{**DEEP["levels"][0],
                            "algorithm": {**DEEP["levels"][0]["algorithm"], "total_steps": 400,
                                          "checkpoint_interval": 200},
                            "evaluation": {"interval": 200, "episodes": 2, "final_episodes": 2}}]}
RUN = Path("outputs/corridor-dqn/seed0")


def files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def environment(change: dict[str, str | None]) -> dict[str, str]:
    """os.environ with ``change`` (None: unset)."""
    env = {**os.environ, **{k: v for k, v in change.items() if v is not None}}
    for name in [k for k, v in change.items() if v is None]:
        env.pop(name, None)
    return env


def made(cwd: Path, env: dict[str, str]) -> str:
    """A fresh run of TINY in ``cwd`` under ``env``, then made unfinished as a kill after its last checkpoint
    leaves it (finished.json and the level's record removed); its stderr."""
    (cwd / "deep.yaml").write_text(yaml.safe_dump(TINY, sort_keys=False))
    proc = train(cwd, "--params", "deep.yaml", env=env)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    (cwd / RUN / "finished.json").unlink()
    (cwd / RUN / "models/continuous/level.json").unlink()
    assert list((cwd / RUN / "models/continuous").glob("checkpoint_*"))
    return err


def refused(cwd: Path, env: dict[str, str]) -> str:
    """A resume under ``env``: exit 2, one line, nothing written in ``cwd``; the line."""
    before = files(cwd)
    proc = train(cwd, "--params", "deep.yaml", env=env)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err[-3000:]
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert files(cwd) == before
    return err


@pytest.fixture(scope="module")
def cpp_run(tmp_path_factory):
    """A run made on the C++ kernels and cut (:func:`made`): its working directory and environment."""
    cwd = tmp_path_factory.mktemp("cpp")
    root = Path(tempfile.mkdtemp(prefix="mnimp", dir="/tmp"))  # short: Ray's socket paths
    env = environment({"MULTINAV_RAY_TEMP": str(root), "MULTINAV_PER_STATE": None})
    made(cwd, env)
    yield cwd, env
    for session in root.iterdir():
        ray_session.end_session(session)
    shutil.rmtree(root, ignore_errors=True)


def no_compiler(cwd: Path) -> dict:
    (cwd / "empty").mkdir(exist_ok=True)
    return {"PATH": str(cwd / "empty"), "CXX": None}


def failing_compiler(cwd: Path) -> dict:
    return {"CXX": "false", "MULTINAV_CACHE": "cache-of-false"}


def bad_target(cwd: Path) -> dict:
    return {"MULTINAV_KERNEL_TARGET": "no-such-cpu", "MULTINAV_CACHE": "cache-of-no-such-cpu"}


def cache_is_a_file(cwd: Path) -> dict:
    (cwd / "cache-file").write_text("")
    return {"MULTINAV_CACHE": "cache-file"}


@pytest.mark.parametrize("change, why", [
    (lambda cwd: {"MULTINAV_PER_STATE": "torch"}, "MULTINAV_PER_STATE=torch"),
    (no_compiler, "no C++ compiler found"),
    (failing_compiler, "failed"),
    (bad_target, None),
    (cache_is_a_file, None),
], ids=["MULTINAV_PER_STATE=torch", "no compiler", "a failing CXX", "bad MULTINAV_KERNEL_TARGET",
        "MULTINAV_CACHE a file"])
def test_a_resume_on_torch_of_a_run_made_on_the_kernels_is_one_line(cpp_run, change, why):
    cwd, _ = cpp_run
    record = yaml.safe_load((cwd / RUN / "run.yaml").read_text())
    assert record["provenance"]["kernels"]["implementation"] == "c++"
    line = refused(cwd, environment({**cpp_run[1], **change(cpp_run[0])}))
    if why is not None or "implementation" in line:  # else refused by the environment's check, naming the variable
        assert f"{RUN / 'run.yaml'}: " in line and "implementation c++" in line, line
        assert "resume on torch" in line and (why is None or why in line), line


def test_a_fallback_on_a_fresh_run_is_recorded_and_the_run_resumes_only_on_torch(tmp_path, ray_root):
    torch_env = environment({"MULTINAV_PER_STATE": "torch"})
    err = made(tmp_path, torch_env)
    assert "Q-nets run on torch's ops, not the C++ kernels (MULTINAV_PER_STATE=torch)" in err
    kernels = yaml.safe_load((tmp_path / RUN / "run.yaml").read_text())["provenance"]["kernels"]
    assert kernels == {"implementation": "torch", "reason": "MULTINAV_PER_STATE=torch"}
    line = refused(tmp_path, environment({"MULTINAV_PER_STATE": None}))
    assert "implementation torch (MULTINAV_PER_STATE=torch)" in line and "resume on c++ (" in line, line
    resumed = train(tmp_path, "--params", "deep.yaml", env=torch_env)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err[-3000:]
    assert (tmp_path / RUN / "finished.json").exists()
    resumes = yaml.safe_load((tmp_path / RUN / "run.yaml").read_text())["provenance"]["resumes"]
    assert len(resumes) == 1


def test_the_same_implementation_resumes(cpp_run):
    cwd, env = cpp_run
    proc = train(cwd, "--params", "deep.yaml", env=env)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    assert (cwd / RUN / "finished.json").exists()
