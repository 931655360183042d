"""Tabular runs of a command without --address run in its own process or its worker processes, never in Ray: the
same files as each run alone; Ctrl-C exits 130, ends the workers and the same command resumes; the workers of a
killed command stop by themselves; a worker that dies fails its own run only. Deep runs, --address and tune still go
to Tune trials."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml

from multinav.experiment import load_experiment
from multinav.run_store import provenance, run_one, write_run_record
from multinav.runs import run_experiments

ROOT = Path(__file__).resolve().parent.parent
ROOMS4 = str(ROOT / "experiments/fig2a/rooms4-shaped.yaml")
ROOMS8 = str(ROOT / "experiments/fig2b/rooms8-shaped.yaml")


def train(cwd: Path, params: str, runs: int, **popen) -> subprocess.Popen:
    env = {**os.environ, "MULTINAV_RAY_TEMP": str(cwd / "ray")}  # where a local Ray instance would live
    return subprocess.Popen([sys.executable, "-m", "multinav", "train", "--params", params, "--runs", str(runs),
                             "--out", "out"], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **popen)


def run_files(run: Path) -> dict[str, bytes]:
    """What a run computed: its logs and tables (not run.yaml, finished.json, level.json: times and provenance)."""
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.parent.parent.name in ("logs", "models") and p.name != "level.json"}


def alone(out: Path, params: str, seed: int) -> dict[str, bytes]:
    exp = load_experiment(params, [f"out={out}", "runs=1", f"seed={seed}"])
    write_run_record(exp, seed, provenance())
    run_one(exp, seed)
    return run_files(exp.run_dir(seed))


def wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while not condition():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def workers_of(proc: subprocess.Popen) -> list[psutil.Process]:
    """The command's worker processes (forked: a command without other threads)."""
    return psutil.Process(proc.pid).children()


def ended(processes: list[psutil.Process], timeout: float) -> bool:
    """Every process has exited (a zombie waiting for init to reap it has)."""
    def gone(process: psutil.Process) -> bool:
        try:
            return process.status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    deadline = time.time() + timeout
    while time.time() < deadline:
        if all(gone(p) for p in processes):
            return True
        time.sleep(0.05)
    return False


def test_workers_write_what_each_run_writes_alone_and_no_ray_starts(tmp_path):
    proc = train(tmp_path, ROOMS4, 3)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    assert re.search(r"^rooms4-shaped/seed0 \[[0-2]/3 runs done\] level abstract step 0 ", stdout, re.M), stdout
    assert sorted(line.rpartition(": ")[2] for line in stdout.splitlines() if " runs]" in line) == \
        ["done [1/3 runs]", "done [2/3 runs]", "done [3/3 runs]"]
    assert "Ray" not in stderr and not (tmp_path / "ray").exists()
    for seed in range(3):
        files = run_files(tmp_path / "out/rooms4-shaped" / f"seed{seed}")
        assert len(files) == 11 and files == alone(tmp_path / "alone", ROOMS4, seed)


def test_ctrl_c_exits_130_ends_the_workers_and_the_same_command_resumes(tmp_path):
    proc = train(tmp_path, ROOMS8, 6, start_new_session=True)
    runs = tmp_path / "out/rooms8-shaped"
    wait_for(lambda: any(runs.glob("seed*/finished.json")), 300, "a run to finish")
    workers = workers_of(proc)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal sends it: to the whole process group
    assert proc.wait(timeout=60) == 130
    stderr = proc.stderr.read()
    assert stderr == "interrupted: finished runs are kept; the same command resumes the others\n", stderr[-3000:]
    assert len(workers) == 2 and ended(workers, 10)
    cut = [run for run in runs.iterdir() if not (run / "finished.json").exists()]
    assert cut  # it was interrupted with runs left to do
    again = train(tmp_path, ROOMS8, 6)
    assert again.wait(timeout=300) == 0, again.stderr.read()[-3000:]
    for run in cut:  # the runs cut short resume to what they give alone
        assert run_files(run) == alone(tmp_path / "alone", ROOMS8, int(run.name[len("seed"):]))


def test_the_workers_of_a_killed_command_stop_and_the_same_command_finishes(tmp_path):
    proc = train(tmp_path, ROOMS8, 6)
    runs = tmp_path / "out/rooms8-shaped"
    wait_for(lambda: any(runs.glob("seed*/finished.json")), 300, "a run to finish")
    workers = workers_of(proc)
    proc.kill()  # the command alone: it cannot end its workers
    proc.wait()
    assert len(workers) == 2 and ended(workers, 30)
    again = train(tmp_path, ROOMS8, 6)
    stdout, stderr = again.communicate(timeout=300)
    assert again.returncode == 0, stderr[-3000:]
    assert all((runs / f"seed{seed}/finished.json").exists() for seed in range(6))


def test_a_worker_that_dies_fails_its_run_and_the_others_finish(tmp_path):
    proc = train(tmp_path, ROOMS8, 6)
    wait_for(lambda: any((tmp_path / "out/rooms8-shaped").glob("seed*/finished.json")), 300, "a run to finish")
    workers_of(proc)[0].kill()
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, stderr[-3000:]
    failed = [line for line in stdout.splitlines() if "FAILED" in line]
    assert len(failed) == 1 and ": FAILED: its worker process died (exit code -9) [" in failed[0], failed
    assert sum(line.endswith(" runs]") and ": done [" in line for line in stdout.splitlines()) == 5
    assert "1 run(s) failed; re-run the same command to retry them" in stderr


CORRIDOR_DQN = {
    "name": "corridor-dqn", "runs": 1,
    "levels": [{"name": "continuous",
                "env": {"kind": "continuous_rooms", "map": "#####\n#bbb#\n#aaa#\n#####", "start": [2, 2],
                        "fail_p": 0.0, "time_limit": 30},
                "task": {"kind": "reach", "goal": "b"},
                "algorithm": {"kind": "dqn", "total_steps": 1000, "gamma": 0.9, "learning_starts": 100},
                "evaluation": {"interval": 100, "episodes": 3}}],
}


@pytest.mark.parametrize("address, grid", [(None, False), ("127.0.0.1:6379", False), (None, True)],
                         ids=["local", "--address", "tune"])
def test_only_a_local_commands_tabular_runs_run_outside_tune(tmp_path, monkeypatch, address, grid):
    from multinav import runs

    trials = []
    monkeypatch.setattr(runs, "_run_trials", lambda pending, *args: trials.extend(pending))
    tabular = load_experiment(ROOMS4, [f"out={tmp_path}", "runs=1", "levels.grid.algorithm.total_steps=2000"])
    (tmp_path / "deep.yaml").write_text(yaml.safe_dump({**CORRIDOR_DQN, "out": str(tmp_path)}))
    deep = load_experiment(str(tmp_path / "deep.yaml"))
    configs = {(exp.name, 0): {"seed": 0} for exp in (tabular, deep)} if grid else None
    run_experiments([tabular, deep], address=address, log=lambda line: None, trial_configs=configs)
    ran_here = (tabular.run_dir(0) / "finished.json").exists()
    assert ran_here == (address is None and not grid)
    assert [(exp.name, seed) for exp, seed in trials] == ([] if ran_here else [(tabular.name, 0)]) + \
        [(deep.name, 0)]


def test_a_process_with_other_threads_spawns_its_workers(tmp_path):
    """A fork of a threaded process can deadlock in the child: with a thread running (Ray's, say), the workers are
    spawned, and compute the same runs."""
    import threading

    from multinav import local_runs
    from multinav.progress import Progress

    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert local_runs.start_method() == "spawn"
        exp = load_experiment(ROOMS4, [f"out={tmp_path / 'out'}", "runs=2"])
        lines = []
        local_runs.run_local([(exp, 0), (exp, 1)], None, provenance(), Progress(2, lines.append))
    finally:
        stop.set()
        thread.join()
    assert sorted(line.rpartition(": ")[2] for line in lines if " runs]" in line) == \
        ["done [1/2 runs]", "done [2/2 runs]"]
    for seed in (0, 1):
        assert run_files(exp.run_dir(seed)) == alone(tmp_path / "alone", ROOMS4, seed)
