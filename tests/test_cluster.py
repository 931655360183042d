"""--address: trials run on an existing Ray cluster (here a local head node this test starts and stops)."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from conftest import experiment_dir

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def head_node():
    """`ray start --head --block` in a session of its own: its process group is ours to end."""
    port, temp = free_port(), tempfile.mkdtemp(prefix="mnray", dir="/tmp")  # short: Ray's socket paths
    ray_cli = Path(sys.executable).parent / "ray"
    proc = subprocess.Popen([str(ray_cli), "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--include-dashboard=false", f"--temp-dir={temp}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    address = f"127.0.0.1:{port}"
    deadline = time.time() + 60
    while time.time() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.2)
    else:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the Ray head node did not start")
    yield address, Path(temp)
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    shutil.rmtree(temp, ignore_errors=True)


def test_train_runs_its_trials_on_an_existing_cluster(tmp_path, head_node):
    address, temp = head_node
    argv = [sys.executable, "-m", "multinav", "train", "--params", str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"),
            "--runs", "2", "--set", "levels.grid.algorithm.total_steps=3000", "--out", str(tmp_path),
            "--address", address]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    # The command was a driver of this cluster (Ray's INFO lines about connecting are not the command's output):
    # the head node logged a core-driver log for its process.
    drivers = list(temp.glob("session_*/logs/python-core-driver-*.log"))
    assert drivers, sorted(p.name for p in temp.glob("session_*/logs/*"))[:20]
    for seed in (0, 1):
        assert (experiment_dir(tmp_path, "rooms4-shaped") / f"seed{seed}/finished.json").is_file()
