"""Shared fixtures: a Ray instance for the tests that run trials (started once per module, always shut down); the
directory of an experiment's runs."""

import os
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


def experiment_dir(out, name: str) -> Path:
    """The one directory of experiment ``name`` under ``out``: ``<name>`` or, with --set overrides, ``<name>+<hash>``."""
    found = [p for p in Path(out).iterdir() if p.name == name or p.name.startswith(f"{name}+")]
    assert len(found) == 1, found
    return found[0]
