"""The deep level through the command line: a batch of seeds killed with -9 mid-run and resumed from the last intact
checkpoints (a truncated newest one reported and passed over, stray temporary ones removed) to the runs of its seeds
trained alone, and `multinav test --load CHECKPOINT` reproducing the logged evaluation without Ray (a damaged
checkpoint: one line, exit 2)."""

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
    """A batch of two seeds (one trial) killed with -9 after its checkpoints at step 400; then seed 0's newest
    checkpoint truncated and a killed save's temporary directory left. The same command passes over the damaged
    checkpoint (one line naming it), resumes both seeds (seed 0 from an older checkpoint, trained alone until it
    catches up) and writes, for each seed, the logs of that seed trained alone without interruption."""
    params = write_experiment(tmp_path, runs=2, batch_seeds=2)
    alone = train(params, tmp_path / "alone", "--set", "batch_seeds=1")  # scheduling: the same runs, same dirs
    killed = train(params, tmp_path / "killed", start_new_session=True)
    models = [tmp_path / f"killed/corridor-dqn/seed{s}/models/continuous" for s in (0, 1)]
    deadline = time.time() + 300
    while time.time() < deadline and not all((m / "checkpoint_000000400").exists() for m in models):
        time.sleep(0.1)
    os.killpg(killed.pid, signal.SIGKILL)  # the driver, its trial and the Ray processes it started
    killed.wait()
    assert alone.wait(timeout=400) == 0, alone.stdout.read().decode()[-3000:]
    assert all((m / "checkpoint_000000400").exists() for m in models)
    assert not any((tmp_path / f"killed/corridor-dqn/seed{s}/finished.json").exists() for s in (0, 1))
    assert list((tmp_path / "killed/.tune/corridor-dqn").glob("corridor-dqn-seed0+1-*"))  # one trial for both
    # Seed 0's newest checkpoint truncated (a disk that filled up, a copy cut short), and a save that was killed.
    newest = sorted(models[0].glob("checkpoint_*"))[-1]
    truncated = newest / "trainer.pkl"
    truncated.write_bytes(truncated.read_bytes()[:100])
    stray = models[0] / ".tmp_checkpoint_000000999_12345"
    stray.mkdir()

    resumed = train(params, tmp_path / "killed")
    assert resumed.wait(timeout=400) == 0, resumed.stdout.read().decode()[-3000:]
    output = resumed.stdout.read().decode()
    notice, = [line for line in output.splitlines() if "damaged checkpoint" in line]
    assert str(truncated) in notice and "resuming from checkpoint_" in notice
    assert not stray.exists()
    for s in (0, 1):
        for name in ("evaluation.csv", "episodes.csv"):
            logs = f"corridor-dqn/seed{s}/logs/continuous/{name}"
            assert (tmp_path / "killed" / logs).read_text() == (tmp_path / "alone" / logs).read_text(), logs
    run = tmp_path / "killed/corridor-dqn/seed1"
    rows = read_csv(run / "logs/continuous/evaluation.csv")
    assert rows[-1]["step"] == 1000

    # test --load on seed 1's checkpoint of the batch: seed 1's members, seed 1's logged evaluation, no Ray.
    models = models[1]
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
