"""Faults through the command line: Ctrl-C into `tune` and during Ray's start-up, a driver killed with SIGKILL, failed
runs, a damaged evaluation.csv, a full disk. Nothing is lost, nothing misleads: a complete ranking is never overwritten
from partial results, exit codes say what happened, and no Ray process of ours outlives the command (or the next
one, after a SIGKILL)."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from multinav import evaluation, ray_session
from multinav.__main__ import main
from multinav.evaluation import TABULAR_COLUMNS, EvaluationLog
from multinav.experiment import load_experiment
from multinav.run_store import provenance, write_run_record
from multinav.tuning import load_tune

ROOT = Path(__file__).resolve().parent.parent
ROOMS4 = str(ROOT / "experiments/fig2a/rooms4-q.yaml")
DELAYED_Q = str(ROOT / "experiments/fig2a/rooms4-delayedq.yaml")


def cli(cwd, *argv, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "multinav", *argv], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while not condition():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def ray_processes(root: Path) -> list:
    return [proc for session in root.iterdir() for proc in ray_session._session_processes(session)] \
        if root.exists() else []


def write_tune(path: Path, **fields) -> None:
    body = {"experiment": ROOMS4, "grid": {"levels.grid.algorithm.learning_rate": [0.1, 0.5]}, "seeds": [0],
            "metric": "gap_area", **fields}
    path.write_text(yaml.safe_dump(body, sort_keys=False))


def test_sigint_into_tune_keeps_the_complete_ranking_exits_130_and_ends_ray(tmp_path, ray_root):
    write_tune(tmp_path / "grid.yaml")
    first = cli(tmp_path, "tune", "--params", "grid.yaml", "--out", "out")
    assert first.wait(timeout=300) == 0, first.stderr.read()[-3000:]
    rankings = {p.name: p.read_bytes() for p in (tmp_path / "out").glob("grid-ranking*")}
    assert sorted(rankings) == ["grid-ranking.csv", "grid-ranking.md"]

    # Three more seeds per point; Ctrl-C (SIGINT to the whole process group, as a terminal sends it) as soon as the
    # first of the new runs has finished, when a ranking of what is there would be a wrong one.
    write_tune(tmp_path / "grid.yaml", seeds=[0, 1, 2, 3])
    proc = cli(tmp_path, "tune", "--params", "grid.yaml", "--out", "out", start_new_session=True)
    new_runs = [tmp_path / f"out/{d.name}/seed{s}/finished.json" for d in (tmp_path / "out").iterdir()
                if d.is_dir() and d.name.startswith("grid-") for s in (1, 2, 3)]
    wait_for(lambda: any(p.exists() for p in new_runs), 300, "a new run to finish")
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=120) == 130
    stderr = proc.stderr.read()
    assert "interrupted" in stderr and "Traceback" not in stderr, stderr[-3000:]
    assert not all(p.exists() for p in new_runs)  # it was interrupted with runs left to do
    assert {p.name: p.read_bytes() for p in (tmp_path / "out").glob("grid-ranking*")} == rankings
    assert ray_processes(ray_root) == [] and list(ray_root.iterdir()) == []


def test_sigint_during_ray_start_up_and_sigkill_of_the_driver_leave_no_ray_process(tmp_path, ray_root):
    write_tune(tmp_path / "grid.yaml")  # `tune` starts a local Ray instance (`train` of tabular runs needs none)
    argv = ("tune", "--params", "grid.yaml", "--out", "out", "--set", "levels.grid.algorithm.total_steps=3000")
    proc = cli(tmp_path, *argv, start_new_session=True)
    wait_for(lambda: any((s / "owner.json").exists() for s in ray_root.iterdir()), 120, "Ray to start")
    session = next(ray_root.iterdir())
    os.killpg(proc.pid, signal.SIGINT)  # during ray.init
    assert proc.wait(timeout=120) == 130, proc.stderr.read()[-3000:]
    assert ray_session._session_processes(session) == [] and not session.exists()

    # SIGKILL of the driver alone: it cannot clean up; the next command ends what is left of its instance first.
    proc = cli(tmp_path, *argv)
    session = ray_root / str(proc.pid)
    wait_for(lambda: len(ray_session._session_processes(session)) >= 2, 120, "Ray's processes")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert session.exists()
    again = cli(tmp_path, *argv)
    assert again.wait(timeout=300) == 0, again.stderr.read()[-3000:]
    assert ray_session._session_processes(session) == [] and not session.exists()
    assert ray_processes(ray_root) == [] and list(ray_root.iterdir()) == []


class _SigintInFinalizer:
    """Sends this process a SIGINT from its ``__del__``: a KeyboardInterrupt raised there is discarded by Python
    ("Exception ignored in ..."), as in logging's at-fork hook while ``ray.init`` forks Ray's processes."""

    def __del__(self):
        os.kill(os.getpid(), signal.SIGINT)


def test_a_sigint_whose_keyboardinterrupt_python_discarded_still_ends_the_command_with_130(monkeypatch, capsys):
    import multinav.__main__

    went_on = []

    def command(args) -> int:
        _SigintInFinalizer()
        went_on.append(True)  # the KeyboardInterrupt was raised inside __del__, and discarded
        return 0

    monkeypatch.setattr(multinav.__main__, "cmd_bench", command)
    assert main(["bench", "tabular"]) == 130
    assert went_on == [True]
    assert capsys.readouterr().err == "interrupted: finished runs are kept; the same command resumes the others\n"


def test_a_sigint_inside_a_deferred_region_waits_for_its_end_and_a_second_one_does_not():
    from multinav import interrupts

    reached = []
    with interrupts.command():
        with pytest.raises(KeyboardInterrupt):
            with interrupts.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                reached.append("after the first")
        assert reached == ["after the first"]
        with pytest.raises(KeyboardInterrupt):  # still recorded: a region entered now raises before its body
            with interrupts.deferred():
                reached.append("body")
    assert reached == ["after the first"]
    with interrupts.command():  # a new command starts with no SIGINT recorded
        with pytest.raises(KeyboardInterrupt):
            with interrupts.deferred():
                reached.append("body")
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)
                reached.append("after the second")
    assert reached == ["after the first", "body"]


def test_failed_runs_give_a_partial_ranking_exit_1_and_keep_the_complete_one(tmp_path, monkeypatch, capsys,
                                                                               ray_local):
    monkeypatch.chdir(tmp_path)
    body = {"experiment": DELAYED_Q, "grid": {"levels.grid.algorithm.r_max": [1.0]}, "seeds": [0],
            "set": ["levels.grid.algorithm.total_steps=3000"], "metric": "final_gap"}
    Path("grid.yaml").write_text(yaml.safe_dump(body))
    assert main(["tune", "--params", "grid.yaml", "--out", "out"]) == 0
    complete = Path("out/grid-ranking.md").read_bytes()
    # r_max 0.5 is below the level's reward 1: the run fails inside its trial (the level's reward is known there).
    body["grid"]["levels.grid.algorithm.r_max"] = [1.0, 0.5]
    Path("grid.yaml").write_text(yaml.safe_dump(body))
    capsys.readouterr()
    assert main(["tune", "--params", "grid.yaml", "--out", "out"]) == 1
    stdout = capsys.readouterr().out
    assert "grid-r_max=0.5/seed0: FAILED" in stdout and "grid-r_max=1.0/seed0: finished earlier" in stdout
    assert Path("out/grid-ranking.md").read_bytes() == complete
    partial = Path("out/grid-ranking-partial.md").read_text()
    assert partial.startswith("PARTIAL: 1 grid point(s) not complete, not ranked: grid-r_max=0.5 (seeds 0)")
    assert "| 1 | grid-r_max=1.0 |" in partial and "| grid-r_max=0.5 |" not in partial
    rows = Path("out/grid-ranking-partial.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("grid-r_max=1.0,")


def test_tune_exits_1_and_ranks_nothing_when_no_point_is_complete(tmp_path, monkeypatch, capsys, ray_local):
    monkeypatch.chdir(tmp_path)
    body = {"experiment": DELAYED_Q, "grid": {"levels.grid.algorithm.r_max": [0.5]}, "seeds": [0],
            "set": ["levels.grid.algorithm.total_steps=3000"]}
    Path("grid.yaml").write_text(yaml.safe_dump(body))
    assert main(["tune", "--params", "grid.yaml", "--out", "out"]) == 1
    assert "no grid point is complete" in capsys.readouterr().out
    assert list(Path("out").glob("grid-ranking*")) == []


def _finished_run(exp, seed: int, level: str = "grid") -> Path:
    """A run as `train` leaves it (run.yaml, finished.json, the bottom level's evaluation.csv), without training it."""
    run_dir = write_run_record(exp, seed, provenance())
    log = EvaluationLog(run_dir / "logs" / level / "evaluation.csv", TABULAR_COLUMNS)
    for step, exact in ((0, 50.0), (1000, 20.0), (2000, 12.0)):
        log.append({"step": step, "total_step": step, "length_mean": exact, "length_std": 0.0, "success_rate": 1.0,
                    "return_mean": 0.5, "exact_length": exact, "optimal_length": 11.48, "exact_value": 0.5,
                    "optimal_value": 0.8})
    log.write()
    (run_dir / "finished.json").write_text(json.dumps({"seed": seed, "levels": {}}))
    return run_dir / "logs" / level / "evaluation.csv"


@pytest.mark.parametrize("damage, what", [
    ("", "empty log (no header)"),
    (",".join(TABULAR_COLUMNS) + "\n", "log without rows"),
    (",".join(TABULAR_COLUMNS) + "\n0,0,50.0,0.0\n", "line 2 has 4 fields, the header 10"),
    (",".join(TABULAR_COLUMNS) + "\n0,0,fifty,0,1,0.5,50,11.48,0.5,0.8\n", "line 2 has no number in length_mean"),
])
def test_a_damaged_evaluation_csv_of_a_finished_run_is_an_error_naming_it(tmp_path, monkeypatch, capsys, damage,
                                                                          what):
    monkeypatch.chdir(tmp_path)
    exp = load_experiment(ROOMS4, ["out=out", "runs=1"])
    path = _finished_run(exp, 0)
    path.write_text(damage)
    assert main(["train", "--params", ROOMS4, "--runs", "1", "--out", "out"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path.resolve()}: ") and what in err and err.count("\n") == 1, err


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EIO])
def test_a_full_disk_while_writing_is_one_line_and_leaves_no_file(tmp_path, monkeypatch, capsys, code):
    """Every run of the grid finished earlier, so `tune` goes straight to writing its ranking: the disk is full (or
    over quota, remounted read-only, the file's permission taken away, a failing device; root passes permission
    checks, so these are raised where the bytes are flushed)."""
    monkeypatch.chdir(tmp_path)
    write_tune(tmp_path / "grid.yaml", seeds=[0, 1])
    _, _, points = load_tune("grid.yaml", "out")
    for _, exp in points:
        for seed in exp.run_seeds:
            _finished_run(exp, seed)

    def full(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(evaluation.os, "fsync", full)
    assert main(["tune", "--params", "grid.yaml", "--out", "out"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {tmp_path / 'out' / 'grid-ranking.csv'}: {os.strerror(code)}\n"
    assert [p.name for p in (tmp_path / "out").iterdir() if p.is_file()] == []


def test_a_run_another_command_is_training_is_one_line_and_left_alone(tmp_path, monkeypatch, capsys):
    """Before: a second command on the same outputs trained the same run beside the first, both writing its logs
    and checkpoints. The run's lock (held here as another command would) is waited for, then refused."""
    from multinav import run_store

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(run_store, "LOCK_WAIT", 0.5)
    run_dir = Path("out/rooms4-q/seed0")
    with run_store.run_lock(run_dir):
        before = sorted(p.name for p in run_dir.iterdir())
        assert main(["train", "--params", ROOMS4, "--runs", "1", "--out", "out"]) == 2
        assert sorted(p.name for p in run_dir.iterdir()) == before == [".lock"]
    err = capsys.readouterr().err
    assert err == (f"error: {tmp_path / run_dir / '.lock'}: this run is being trained by another command (pid "
                   f"{os.getpid()}): let it finish or stop it, then run this command again\n"), err
    assert main(["train", "--params", ROOMS4, "--runs", "1", "--out", "out"]) == 0  # the lock is gone with its holder
    assert (run_dir / "finished.json").is_file()


def test_starting_many_runs_writes_no_record_before_the_trials(tmp_path, monkeypatch):
    """100000 seeds: the run records are the runs' to write as each starts; the start-up only checks."""
    from multinav import local_runs, runs

    started = {}
    monkeypatch.setattr(local_runs, "run_local", lambda pending, *args: started.update(n=len(pending), t=time.time()))
    monkeypatch.setattr(runs, "_run_trials", lambda pending, *args: pytest.fail("tabular runs of a local command"))
    exp = load_experiment(ROOMS4, [f"out={tmp_path}", "runs=100000"])
    begin = time.time()
    runs.run_experiments([exp], log=lambda line: None)
    assert started["n"] == 100000 and started["t"] - begin < 30
    assert not any(tmp_path.iterdir())


def test_a_ray_start_up_timeout_is_retried_once_then_one_line_exit_1(tmp_path, monkeypatch, capsys, ray_root):
    import ray

    calls = []

    def init(*args, times_out: int, **kwargs):
        calls.append(kwargs["_temp_dir"])
        assert len(calls) <= times_out
        # What ray._private.node raises after its fixed 30 s wait for the raylet.
        raise Exception("The current node timed out during startup. This could happen because some of the "
                        "raylet failed to startup or the GCS has become overloaded.")

    monkeypatch.chdir(tmp_path)
    write_tune(tmp_path / "grid.yaml")  # `tune` starts a local Ray instance (`train` of tabular runs needs none)
    argv = ["tune", "--params", "grid.yaml", "--out", "out", "--set", "levels.grid.algorithm.total_steps=2000"]
    # Another test's module-scoped instance (ray_local) may be up, and a started Ray would be used as it is: this
    # test is about a process whose start never succeeds, so no instance is seen and none is shut down.
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda *a, **k: init(*a, times_out=2, **k))
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "notice: Ray's local instance did not start within Ray's 30 s" in err
    assert err.strip().splitlines()[-1].startswith("error: Ray's local instance did not start, twice")
    assert "Traceback" not in err and len(calls) == 2 and list(ray_root.iterdir()) == []

    # One timeout, then a start (a stand-in for ray.init: a real one would time out again on a loaded machine).
    calls.clear()
    monkeypatch.setattr(ray, "init", lambda *a, **k: None if calls else init(*a, times_out=1, **k))
    entered = []
    with ray_session.ray_session(None):
        entered.append(True)
    assert entered and "starting it once more" in capsys.readouterr().err and len(calls) == 1
    assert list(ray_root.iterdir()) == []
