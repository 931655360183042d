"""Shared fixtures: a Ray instance for the tests that run trials (started once per module, always shut down), a
directory of a test's own Ray sessions (ended after it); the directory of an experiment's runs."""

import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")


@pytest.fixture(scope="module")
def ray_local():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture
def ray_root(monkeypatch):
    """A directory of our Ray sessions for this test only (short: Ray's socket paths); whatever a test leaves in it
    is ended afterwards."""
    from multinav import ray_session

    root = Path(tempfile.mkdtemp(prefix="mnray", dir="/tmp"))
    monkeypatch.setenv("MULTINAV_RAY_TEMP", str(root))
    yield root
    for session in root.iterdir():
        ray_session.end_session(session)
    shutil.rmtree(root, ignore_errors=True)


def experiment_dir(out, name: str) -> Path:
    """The one directory of experiment ``name`` under ``out``: ``<name>`` or, with --set overrides, ``<name>+<hash>``."""
    found = [p for p in Path(out).iterdir() if p.name == name or p.name.startswith(f"{name}+")]
    assert len(found) == 1, found
    return found[0]


def finished_run(out, experiment: str, *overrides: str) -> Path:
    """The run directory of seed 0 of ``experiments/<experiment>``, trained in this process (no Ray)."""
    from multinav.experiment import load_experiment
    from multinav.run_store import provenance, run_one, write_run_record

    exp = load_experiment(str(Path(__file__).resolve().parent.parent / "experiments" / experiment),
                          [f"out={out}", "runs=1", *overrides])
    write_run_record(exp, 0, provenance())
    run_one(exp, 0)
    return exp.run_dir(0)


@pytest.fixture(scope="session")
def rooms8_run(tmp_path_factory):
    """A finished 8-rooms run as the README's Train section makes it: the abstract level of Fig. 2b (its V̂* shapes
    the grid) and a short grid level."""
    return finished_run(tmp_path_factory.mktemp("outputs"), "fig2b/rooms8-shaped.yaml",
                        "levels.grid.algorithm.total_steps=2000")
