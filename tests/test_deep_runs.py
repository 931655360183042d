"""The deep level through the command line: kill -9 mid-run and resume from the last intact checkpoint (a truncated
newest one reported and passed over, stray temporary ones removed) to the same result as an uninterrupted run, and
`multinav test --load CHECKPOINT` reproducing the logged evaluation without Ray (a damaged checkpoint: one line,
exit 2)."""

import os
import signal
import subprocess
import sys
import time

import yaml

from multinav.evaluation import read_csv

CORRIDOR = "#####\n#bbb#\n#aaa#\n#aaa#\n#aaa#\n#####"


def write_experiment(tmp_path, **top):
    """The corridor experiment (``top``: top-level keys to add or replace, e.g. seeds)."""
    experiment = {
        "name": "corridor-dqn", "runs": 1, "out": str(tmp_path / "out"),
        "levels": [{
            "name": "continuous",
            "env": {"kind": "continuous_rooms", "map": CORRIDOR, "start": [2, 4], "fail_p": 0.0, "time_limit": 30},
            "task": {"kind": "reach", "goal": "b"},
            "algorithm": {"kind": "dqn", "total_steps": 1000, "gamma": 0.9, "learning_rate": 0.001,
                          "learning_starts": 100, "buffer_size": 5000, "updates_per_step": 1,
                          "target_update_interval": 200, "checkpoint_interval": 200},
            "evaluation": {"interval": 100, "episodes": 3},
        }],
    }
    experiment.update(top)
    path = tmp_path / "corridor.yaml"
    path.write_text(yaml.safe_dump(experiment, sort_keys=False))
    return path


def train(params, out, *extra, **popen):
    argv = [sys.executable, "-m", "multinav", "train", "--params", str(params), "--out", str(out), *extra]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)


def test_kill_9_resume_and_test_command(tmp_path):
    params = write_experiment(tmp_path)
    whole = train(params, tmp_path / "whole")
    killed = train(params, tmp_path / "killed", start_new_session=True)
    models = tmp_path / "killed/corridor-dqn/seed0/models/continuous"
    deadline = time.time() + 240
    while time.time() < deadline and not (models / "checkpoint_000000400").exists():
        time.sleep(0.1)
    os.killpg(killed.pid, signal.SIGKILL)  # the driver, its trial and the Ray processes it started
    killed.wait()
    assert whole.wait(timeout=300) == 0, whole.stdout.read().decode()[-3000:]
    assert (models / "checkpoint_000000400").exists()
    assert not (tmp_path / "killed/corridor-dqn/seed0/finished.json").exists()
    # The newest checkpoint truncated (a disk that filled up, a copy cut short) and a save that was killed.
    newest = sorted(models.glob("checkpoint_*"))[-1]
    truncated = newest / "trainer.pkl"
    truncated.write_bytes(truncated.read_bytes()[:100])
    stray = models / ".tmp_checkpoint_000000999_12345"
    stray.mkdir()

    resumed = train(params, tmp_path / "killed")
    assert resumed.wait(timeout=300) == 0, resumed.stdout.read().decode()[-3000:]
    output = resumed.stdout.read().decode()
    notice, = [line for line in output.splitlines() if "damaged checkpoint" in line]
    assert str(truncated) in notice and "resuming from checkpoint_" in notice
    assert not stray.exists()
    logs = "corridor-dqn/seed0/logs/continuous/evaluation.csv"
    rows = read_csv(tmp_path / "killed" / logs)
    assert rows == read_csv(tmp_path / "whole" / logs)
    assert rows[-1]["step"] == 1000

    run = tmp_path / "killed/corridor-dqn/seed0"
    command = [sys.executable, "-m", "multinav", "test", "--params", str(run / "run.yaml"), "--episodes", "3"]
    result = subprocess.run([*command, "--load", str(models / "checkpoint_000001000")], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"length mean {rows[-1]['length_mean']:.2f}" in result.stdout
    assert "Started a local Ray instance" not in result.stderr
    replay = models / "checkpoint_000001000" / "replay.npz"
    replay.write_bytes(replay.read_bytes()[:-10])
    result = subprocess.run([*command, "--load", str(models / "checkpoint_000001000")], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.startswith(f"error: --load: damaged checkpoint {replay}: ") and \
        result.stderr.count("\n") == 1, result.stderr
