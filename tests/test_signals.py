"""SIGTERM and SIGHUP end a command as Ctrl-C does: one line, what finished kept, exit 128 + the signal (143, 129),
no Ray dump, the workers and trials ended; and the command that resumes a run leaves no temporary file of an atomic
write in it, whatever interrupted it. From a temporary working directory, the default (relative) `outputs`."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from multinav import interrupts, ray_session
from test_local_runs import alone, ended, run_files, wait_for, workers_of

ROOT = Path(__file__).resolve().parent.parent
ROOMS8 = str(ROOT / "experiments/fig2b/rooms8-shaped.yaml")
LINE = "interrupted{}: finished runs are kept; the same command resumes the others\n"
DEEP = {"name": "corridor-dqn", "runs": 1, "levels": [{
    "name": "continuous",
    "env": {"kind": "continuous_rooms", "map": "#####\n#bbb#\n#aaa#\n#aaa#\n#####", "start": [2, 3], "fail_p": 0.0,
            "time_limit": 30},
    "task": {"kind": "reach", "goal": "b"},
    "algorithm": {"kind": "dqn", "total_steps": 3000, "gamma": 0.9, "learning_starts": 100, "buffer_size": 5000,
                  "update_on": "episodes", "updates_per_episode": 16, "checkpoint_interval": 1000},
    "evaluation": {"interval": 500, "episodes": 2, "final_episodes": 2}}]}


def train(cwd: Path, *argv: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "multinav", "train", *argv], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def temporary_files(root: Path) -> list[Path]:
    return sorted(root.rglob(".*.tmp"))


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)], ids=["SIGTERM", "SIGHUP"])
def test_tabular_workers_end_with_the_signal_and_the_same_command_resumes(tmp_path, signum, code):
    argv = ("--params", ROOMS8, "--runs", "6")
    proc = train(tmp_path, *argv, start_new_session=True)
    runs = tmp_path / "outputs/rooms8-shaped"
    wait_for(lambda: any(runs.glob("seed*/finished.json")), 300, "a run to finish")
    workers = workers_of(proc)
    os.killpg(proc.pid, signum)  # to the whole process group, as a service manager or a closed terminal sends it
    assert proc.wait(timeout=60) == code
    assert proc.stderr.read() == LINE.format(f" ({signum.name})")
    assert len(workers) == 2 and ended(workers, 10)
    cut = [run for run in runs.iterdir() if not (run / "finished.json").exists()]
    assert cut
    again = train(tmp_path, *argv)
    assert again.wait(timeout=300) == 0, again.stderr.read()[-3000:]
    assert temporary_files(runs) == []
    for run in cut:
        assert run_files(run) == alone(tmp_path / "alone", ROOMS8, int(run.name[len("seed"):]))


@pytest.mark.parametrize("signum, group", [(signal.SIGTERM, False), (signal.SIGHUP, True)],
                         ids=["SIGTERM to the driver", "SIGHUP to the group"])
def test_a_deep_train_ends_with_the_signal_in_one_line_and_no_ray_process_is_left(tmp_path, ray_root, signum,
                                                                                    group):
    (tmp_path / "deep.yaml").write_text(yaml.safe_dump(DEEP, sort_keys=False))
    proc = train(tmp_path, "--params", "deep.yaml", start_new_session=True)
    run = tmp_path / "outputs/corridor-dqn/seed0"
    wait_for(lambda: any((run / "models/continuous").glob("checkpoint_*")), 300, "the first checkpoint")
    session = ray_root / str(proc.pid)
    assert ray_session._session_processes(session)  # the trial and Ray's own processes
    (os.killpg if group else os.kill)(proc.pid, signum)
    code, err = proc.wait(timeout=120), proc.stderr.read()
    assert code == 128 + signum, err[-3000:]
    assert err == LINE.format(f" ({signum.name})")  # not Ray's "*** SIGTERM received ***" dump
    assert not (run / "finished.json").exists()
    assert ray_session._session_processes(session) == [] and not session.exists()
    again = train(tmp_path, "--params", "deep.yaml")
    assert again.wait(timeout=300) == 0, again.stderr.read()[-3000:]
    assert (run / "finished.json").exists() and temporary_files(run) == []


def test_a_run_resumed_after_a_kill_keeps_no_temporary_file_and_the_logs_it_would_have(tmp_path, monkeypatch):
    """What a SIGKILL in the middle of atomic writes leaves (its temporary files, a level unfinished): the command
    that resumes the run removes them, and the run's logs are byte for byte those of an uninterrupted one."""
    monkeypatch.chdir(tmp_path)
    argv = ("--params", ROOMS8, "--set", "levels.grid.algorithm.total_steps=20000")
    assert train(tmp_path, *argv).wait(timeout=300) == 0
    [run] = Path("outputs").glob("rooms8-shaped+*/seed0")
    logs = run_files(run)
    (run / "finished.json").unlink()
    (run / "models/grid/level.json").unlink()  # killed before the grid level finished
    left = [run / "models/grid/.value.npy.k2x9_4ab.tmp", run / "logs/grid/.evaluation.csv.0qz7m3c1.tmp"]
    for path in left:
        path.write_bytes(b"half a write")
    again = train(tmp_path, *argv)
    assert again.wait(timeout=300) == 0, again.stderr.read()[-3000:]
    assert (run / "finished.json").exists() and temporary_files(run) == []
    assert run_files(run) == logs


def test_ray_inits_sigterm_handler_is_ours_again_and_its_exit_counts_as_the_signal():
    """ray.init installs a SIGTERM handler (sys.exit(15)); a SIGTERM during it is the command's interrupt, and ours
    is the handler after it."""
    def rays(signum, frame):
        sys.exit(signum)

    with interrupts.command():
        ours = signal.getsignal(signal.SIGTERM)
        with pytest.raises(KeyboardInterrupt):
            with interrupts.reclaimed():
                signal.signal(signal.SIGTERM, rays)
                os.kill(os.getpid(), signal.SIGTERM)
        assert interrupts.received() == signal.SIGTERM
        assert signal.getsignal(signal.SIGTERM) is ours
