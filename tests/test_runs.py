"""Runs: provenance records, re-running a run.yaml, resume after an interruption (also kill -9), and failures."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from multinav.config import ConfigError
from multinav.evaluation import read_csv, save_arrays
from multinav.integrity import level_checksums
from multinav.experiment import load_experiment
from multinav.hierarchy import check_levels
from multinav.run_store import provenance, run_one, write_run_record
from multinav.runs import run_experiment

ROOT = Path(__file__).resolve().parent.parent
TINY = ["levels.abstract.algorithm.total_steps=2000", "levels.grid.algorithm.total_steps=4000"]


def rooms4(out, *overrides):
    return load_experiment(str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"), [f"out={out}", *TINY, *overrides])


def test_run_record_holds_config_seed_and_provenance(tmp_path):
    exp = rooms4(tmp_path, "runs=2")
    write_run_record(exp, 1, provenance())
    record = yaml.safe_load((exp.run_dir(1) / "run.yaml").read_text())
    assert record["seeds"] == [1] and record["runs"] == 1
    assert record["levels"][1]["shaping"]["from"] == "abstract"
    assert record["provenance"]["packages"]["ray"].startswith("2.61")
    assert len(record["provenance"]["git_commit"]) == 40
    again = load_experiment(str(exp.run_dir(1) / "run.yaml"))
    assert again.run_seeds == [1] and again.levels[1].algorithm == exp.levels[1].algorithm


def test_run_yaml_reruns_exactly_that_run(tmp_path):
    exp = rooms4(tmp_path / "a", "seed=5")
    write_run_record(exp, 5, provenance())
    run_one(exp, 5)
    rerun = load_experiment(str(exp.run_dir(5) / "run.yaml"), [f"out={tmp_path / 'b'}"])
    run_one(rerun, rerun.run_seeds[0])
    for level in ("abstract", "grid"):
        a = (exp.run_dir(5) / f"logs/{level}/evaluation.csv").read_text()
        assert a == (rerun.run_dir(5) / f"logs/{level}/evaluation.csv").read_text()


def test_unfinished_run_resumes_from_its_finished_levels(tmp_path):
    exp = rooms4(tmp_path)
    run_one(exp, 0)
    run = exp.run_dir(0)
    reference = (run / "logs/grid/evaluation.csv").read_text()
    abstract_marker = (run / "models/abstract/level.json").stat().st_mtime_ns
    # As if killed during the grid level: its marker and the run's were never written.
    (run / "finished.json").unlink()
    (run / "models/grid/level.json").unlink()
    (run / "logs/grid/evaluation.csv").unlink()
    run_one(exp, 0)
    assert (run / "models/abstract/level.json").stat().st_mtime_ns == abstract_marker  # loaded, not retrained
    assert (run / "logs/grid/evaluation.csv").read_text() == reference


def _wait_for(path: Path, timeout: float) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists():
            return True
        time.sleep(0.05)
    return False


def test_kill_9_then_rerun_completes_identically(tmp_path):
    """kill -9 of the whole train command (driver and the Ray processes it started) mid-run; the same command
    again finishes the run, and nothing half-written is trusted: the results equal an uninterrupted run's."""
    argv = [sys.executable, "-m", "multinav", "train", "--params", str(ROOT / "experiments/fig2b/rooms8-shaped.yaml"),
            "--runs", "1", "--out", str(tmp_path / "killed")]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    run = tmp_path / "killed" / "rooms8-shaped" / "seed0"
    try:
        assert _wait_for(run / "models/abstract/level.json", 120)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the session we started: the driver and its Ray processes
        proc.wait()
    assert not (run / "finished.json").exists()
    started = yaml.safe_load((run / "run.yaml").read_text())["provenance"]
    assert "resumes" not in started
    assert subprocess.run(argv, capture_output=True).returncode == 0
    resumed = yaml.safe_load((run / "run.yaml").read_text())["provenance"]  # the resuming attempt's code, added
    assert resumed["git_commit"] == started["git_commit"] and len(resumed["resumes"]) == 1
    assert resumed["resumes"][0]["git_commit"] == provenance()["git_commit"]
    clean = tmp_path / "clean"
    run_one(load_experiment(str(ROOT / "experiments/fig2b/rooms8-shaped.yaml"), [f"out={clean}", "runs=1"]), 0)
    for level in ("abstract", "grid"):
        assert (run / f"logs/{level}/evaluation.csv").read_text() == \
            (clean / f"rooms8-shaped/seed0/logs/{level}/evaluation.csv").read_text()


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path):
    exp = rooms4(tmp_path, "runs=2")
    # A finished upper level whose files are intact (they match their checksums) but whose V̂* fits no state of its
    # env: what a bug would leave, found only when the level below reads it.
    broken = exp.run_dir(1) / "models/abstract"
    write_run_record(exp, 1, provenance())
    save_arrays(broken, {"value": np.zeros(3)})
    (broken / "level.json").write_text(json.dumps({"steps": 1, "step_offset": 0, "value": True,
                                                   "checksums": level_checksums(broken)}))
    lines = []
    results = run_experiment(exp, log=lines.append)
    assert [r["seed"] for r in results] == [0]
    assert any(line.startswith("rooms4-shaped/seed1: FAILED: IndexError") for line in lines), lines
    assert (exp.run_dir(0) / "finished.json").exists() and not (exp.run_dir(1) / "finished.json").exists()


def test_shaping_from_a_finished_run_directory(tmp_path):
    """An upper level reused by path: a grid-only experiment shaped by another experiment's finished abstract run
    learns the optimum, and its curve is shifted by the reused level's steps."""
    upper = load_experiment(str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"),
                            [f"out={tmp_path}", "name=rooms4-abstract", TINY[0]])
    upper.levels = upper.levels[:1]
    write_run_record(upper, 0, provenance())
    run_one(upper, 0)
    raw = yaml.safe_load((ROOT / "experiments/fig2a/rooms4-shaped.yaml").read_text())
    raw["levels"] = raw["levels"][1:]
    raw["levels"][0]["shaping"]["from"] = str(upper.run_dir(0))
    raw["levels"][0]["algorithm"]["total_steps"] = 20000
    path = tmp_path / "grid-only.yaml"
    path.write_text(yaml.safe_dump({**raw, "name": "grid-only", "out": str(tmp_path)}))
    lower = load_experiment(str(path))
    run_one(lower, 0)
    rows = read_csv(lower.run_dir(0) / "logs/grid/evaluation.csv")
    assert rows[0]["total_step"] == 2000
    assert rows[-1]["exact_length"] <= 1.05 * rows[-1]["optimal_length"]


def test_shaping_from_an_unfinished_run_is_an_error(tmp_path):
    upper = rooms4(tmp_path)
    write_run_record(upper, 0, provenance())
    raw = yaml.safe_load((ROOT / "experiments/fig2a/rooms4-shaped.yaml").read_text())
    raw["levels"] = raw["levels"][1:]
    raw["levels"][0]["shaping"]["from"] = str(upper.run_dir(0))
    path = tmp_path / "grid-only.yaml"
    path.write_text(yaml.safe_dump({**raw, "name": "grid-only", "out": str(tmp_path)}))
    with pytest.raises(ConfigError, match="has not finished"):
        check_levels(load_experiment(str(path)))


def test_overrides_get_their_own_run_directory_named_by_them(tmp_path):
    plain = load_experiment(str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"), [f"out={tmp_path}", "runs=3"])
    assert plain.run_dir(0) == tmp_path / "rooms4-shaped" / "seed0" and plain.overrides == []
    a, b = rooms4(tmp_path), rooms4(tmp_path, "levels.grid.algorithm.gamma=0.9")
    assert a.run_dir(0).parent.name.startswith("rooms4-shaped+") and a.run_dir(0) != b.run_dir(0)
    assert a.overrides == TINY  # placement keys (out) are not overrides
    write_run_record(a, 0, provenance())
    # Re-running a run.yaml under the out it was made in finds its own directory.
    again = load_experiment(str(a.run_dir(0) / "run.yaml"), out=str(tmp_path))
    assert again.run_dir(0) == a.run_dir(0) and again.overrides == TINY


def test_relative_out_is_resolved(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp = load_experiment(str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"), ["out=rel/outputs"])
    assert exp.out == str(tmp_path / "rel" / "outputs") and exp.run_dir(0).is_absolute()


def test_an_edited_map_refuses_to_resume(tmp_path):
    map_file = tmp_path / "my.txt"
    map_file.write_text((ROOT / "multinav/envs/maps/rooms4.txt").read_text())
    exp = rooms4(tmp_path, f"levels.abstract.env.map={map_file}", f"levels.grid.env.map={map_file}")
    write_run_record(exp, 0, provenance())
    from multinav.run_store import check_same_run

    check_same_run(exp, 0)  # same content: the same run
    map_file.write_text(map_file.read_text() + "\n\n")  # blank lines around a map are not part of it
    check_same_run(exp, 0)
    rows = map_file.read_text().strip("\n").split("\n")
    rows[2] = rows[2][:1] + "#" + rows[2][2:]  # wall off a cell: another map
    map_file.write_text("\n".join(rows))
    with pytest.raises(ConfigError, match="map of level 'abstract' changed"):
        check_same_run(exp, 0)
