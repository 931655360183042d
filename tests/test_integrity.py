"""A run is what it reads: resumed only by the config, maps and shaping sources that made it (a deleted run.yaml, a
changed learning rate, a replaced source run: refused naming what changed); every file it reads is checked first
(a damaged one: one line naming it and what to do, exit 2, nothing written); paths are strings and YAML is strict.

Through the command line's main function, from a temporary working directory with relative paths. Runs that the
commands find already trained are trained in this process beforehand (no Ray); where a command must train, its
trials run in this process too (:func:`in_process_trials`), since what is tested is what the command reads.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from multinav import runs
from multinav.__main__ import main
from multinav.experiment import load_experiment
from multinav.ray_session import CONNECT_TIMEOUT
from multinav.run_store import provenance, run_one, write_run_record
from test_validation import tmpfs  # noqa: F401 - a fixture: a small tmpfs (root only)

ROOT = Path(__file__).resolve().parent.parent
ROOMS4 = str(ROOT / "experiments/fig2a/rooms4-q.yaml")
CORRIDOR = "#####\n#bbb#\n#aaa#\n#aaa#\n#aaa#\n#####"


def snapshot(folder: Path) -> dict:
    return {str(p): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def trained(params: str, *overrides: str, out: str = "out", remove: tuple[str, ...] = ()) -> Path:
    """Seed 0 of ``params`` trained here as `train` would, then ``remove``d files (a run killed before its end)."""
    exp = load_experiment(params, ["runs=1", *overrides], out=out)
    write_run_record(exp, 0, provenance())
    run_one(exp, 0)
    for name in remove:
        (exp.run_dir(0) / name).unlink()
    return exp.run_dir(0)


@pytest.fixture
def in_process_trials(monkeypatch):
    """`train`'s pending runs trained in this process, as its trials would (record, then every level)."""
    def trials(pending, *args, **kwargs):
        for exp, seed in pending:
            write_run_record(exp, seed, provenance())
            run_one(exp, seed)

    monkeypatch.setattr(runs, "_run_trials", trials)


def error_of(capsys, argv) -> str:
    capsys.readouterr()  # what the runs trained beforehand printed
    code = main(list(argv))
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def corridor(path: str = "corridor.yaml", **algorithm) -> str:
    """A deep level small enough to train here in seconds (two checkpoints)."""
    experiment = {"name": "corridor-dqn", "runs": 1, "levels": [{
        "name": "continuous",
        "env": {"kind": "continuous_rooms", "map": CORRIDOR, "start": [2, 4], "fail_p": 0.0, "time_limit": 30},
        "task": {"kind": "reach", "goal": "b"},
        "algorithm": {"kind": "dqn", "total_steps": 400, "gamma": 0.9, "learning_rate": 0.0005,
                      "learning_starts": 100, "buffer_size": 2000, "updates_per_step": 1,
                      "target_update_interval": 100, "checkpoint_interval": 200, **algorithm},
        "evaluation": {"interval": 200, "episodes": 2}}]}
    Path(path).write_text(yaml.safe_dump(experiment, sort_keys=False))
    return path


# ====================================================================================================== identity
def test_test_refuses_a_level_trained_by_another_config(tmp_path, monkeypatch, capsys):
    """Before: `test --params rooms4-delayedq.yaml --load <a Q-learning run>` evaluated that run's table as if it
    were Delayed Q-learning's, exit 0. The loaded level's own run.yaml is compared with --params' level."""
    monkeypatch.chdir(tmp_path)
    run = trained(ROOMS4, "levels.grid.algorithm.total_steps=2000").relative_to(tmp_path)
    delayed = str(ROOT / "experiments/fig2a/rooms4-delayedq.yaml")
    before = snapshot(tmp_path)
    for load in (run, run / "models/grid", run / "models/grid/q.npy"):
        err = error_of(capsys, ["test", "--params", delayed, "--load", str(load)])
        assert err.startswith("error: --load: level 'grid'") and "levels.grid.algorithm.kind" in err, err
        assert '"q_learning" in the run, "delayed_q" in' in err and f"{run}/run.yaml" in err, err
    err = error_of(capsys, ["test", "--params", ROOMS4, "--load", str(run)])  # the budget is the level's too
    assert "levels.grid.algorithm.total_steps: 2000 in the run, 60000 in" in err, err
    err = error_of(capsys, ["test", "--params", str(run / "run.yaml"), "--load", str(run), "--level", "abstract"])
    assert "no level named 'abstract'" in err, err
    assert snapshot(tmp_path) == before


def test_test_refuses_a_checkpoint_outside_its_run_trained_by_another_config(tmp_path, monkeypatch, capsys):
    """Before: a deep checkpoint copied out of its run was tested under any --params, the network and budget of the
    checkpoint silently winning. Its meta.json's record of the config is compared now."""
    monkeypatch.chdir(tmp_path)
    corridor(total_steps=400)
    run = trained("corridor.yaml").relative_to(tmp_path)
    shutil.copytree(run / "models/continuous/checkpoint_000000400", "alone")
    corridor("other.yaml", total_steps=400, learning_rate=0.01)
    err = error_of(capsys, ["test", "--params", "other.yaml", "--load", "alone", "--level", "continuous"])
    assert err == ("error: --load: alone was trained by another config (levels.continuous.algorithm.learning_rate: "
                   "0.0005 in the checkpoint, 0.01 in other.yaml): give the config of the run that made it as "
                   "--params\n"), err
    assert main(["test", "--params", "corridor.yaml", "--load", "alone", "--level", "continuous"]) == 0


def test_plot_refuses_runs_made_by_another_config_of_the_figure(tmp_path, monkeypatch, capsys):
    """Before: an experiment YAML edited after its runs was plotted under its name with the old runs, exit 0. A
    figure's runs are checked against its experiments as they are now (as reproduce checks them)."""
    monkeypatch.chdir(tmp_path)
    folder = Path("experiments/fig2a")
    folder.mkdir(parents=True)
    config = yaml.safe_load(Path(ROOMS4).read_text())
    config.update(runs=1)
    config["levels"][0]["algorithm"]["total_steps"] = 2000
    (folder / "rooms4-q.yaml").write_text(yaml.safe_dump(config))
    assert main(["reproduce", "fig2a", "--figures", "figs"]) == 0
    config["levels"][0]["algorithm"]["learning_rate"] = 0.3
    (folder / "rooms4-q.yaml").write_text(yaml.safe_dump(config))
    before = snapshot(tmp_path)
    err = error_of(capsys, ["plot", "fig2a", "--out", "figs"])
    assert err.startswith(f"error: {tmp_path}/outputs/rooms4-q/seed0/run.yaml: this run directory was made by a "
                          "different config (levels.grid.algorithm.learning_rate: 0.1 in the run, 0.3 now)"), err
    assert snapshot(tmp_path) == before


def test_test_of_a_run_directory_is_its_bottom_level(tmp_path, monkeypatch, capsys):
    """`--load <run>` is the run's output level; the same episodes as `--load <run>/models/grid`."""
    monkeypatch.chdir(tmp_path)
    run = trained(ROOMS4, "levels.grid.algorithm.total_steps=2000").relative_to(tmp_path)
    printed = []
    for load in (run, run / "models/grid"):
        capsys.readouterr()
        assert main(["test", "--params", str(run / "run.yaml"), "--load", str(load)]) == 0
        printed.append(capsys.readouterr().out)
    assert printed[0] == printed[1] and printed[0].startswith("grid: 10 greedy episodes"), printed


def test_a_deep_run_without_its_run_yaml_is_not_taken_over_by_another_config(tmp_path, monkeypatch, capsys):
    """The probe's case: a deep run killed, its run.yaml deleted, then `train` with the learning rate 0.0005 -> 0.01.
    Before: exit 0, a new run.yaml saying 0.01 over an optimiser and learner.csv of 0.0005."""
    monkeypatch.chdir(tmp_path)
    run = trained(corridor(), remove=("finished.json",))
    record = (run / "run.yaml").read_bytes()
    corridor(learning_rate=0.01)  # the experiment file edited
    argv = ["train", "--params", "corridor.yaml", "--out", "out"]

    # With its run.yaml, the change is named.
    before = snapshot(tmp_path / "out")
    err = error_of(capsys, argv)
    assert err.startswith(f"error: {run.resolve() / 'run.yaml'}: this run directory was made by a different config "
                          "(levels.continuous.algorithm.learning_rate: 0.0005 in the run, 0.01 now)"), err

    # Without it, the outputs are nobody's: refused, not a fresh start.
    (run / "run.yaml").unlink()
    err = error_of(capsys, argv)
    assert err.startswith(f"error: {run.resolve() / 'run.yaml'}: missing, but {run.resolve()} holds a run's models")
    assert "delete the run directory" in err

    # A run.yaml of the new config put there: the checkpoints' own record of their config disagrees.
    write_run_record(load_experiment("corridor.yaml", out="out"), 0, provenance())
    err = error_of(capsys, argv)
    assert "/models/continuous/checkpoint_" in err and "meta.json: written under another config " \
        "(levels.continuous.algorithm.learning_rate: 0.0005 in this checkpoint, 0.01 now)" in err, err

    (run / "run.yaml").write_bytes(record)
    assert snapshot(tmp_path / "out") == before  # nothing of the run was touched on the way


def test_a_run_shaped_from_a_replaced_run_directory_is_refused(tmp_path, monkeypatch, capsys):
    """`shaping.from: <run dir>` is identified by that run's content, not by the path's text: the source replaced by
    another run (here: trained longer) under the same path is refused, finished or not."""
    monkeypatch.chdir(tmp_path)
    shaped = str(ROOT / "experiments/fig2a/rooms4-shaped.yaml")
    upper = load_experiment(shaped, ["runs=1", "name=upper", "levels.abstract.algorithm.total_steps=2000"], out="src")
    upper.levels = upper.levels[:1]
    write_run_record(upper, 0, provenance())
    run_one(upper, 0)
    raw = yaml.safe_load(Path(shaped).read_text())
    raw["name"], raw["levels"] = "lower", raw["levels"][1:]
    source = upper.run_dir(0).relative_to(tmp_path)
    raw["levels"][0]["shaping"]["from"] = str(source)
    raw["levels"][0]["algorithm"]["total_steps"] = 3000
    Path("lower.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    argv = ["train", "--params", "lower.yaml", "--out", "out"]
    run = trained("lower.yaml")
    recorded = yaml.safe_load((run / "run.yaml").read_text())["provenance"]["sources"]
    assert list(recorded) == ["grid"]

    assert main(argv) == 0  # the same source: finished earlier, skipped
    assert "lower/seed0: finished earlier, skipped" in capsys.readouterr().out

    # The source run retrained longer, in the same directory.
    for path in sorted(source.rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    upper.levels[0].algorithm.total_steps = 3000
    write_run_record(upper, 0, provenance())
    run_one(upper, 0)
    (run / "finished.json").unlink()  # unfinished or finished: refused the same way
    err = error_of(capsys, argv)
    assert err.startswith(f"error: {run.resolve() / 'run.yaml'}: the run that shapes level 'grid' "
                          f"({tmp_path / source}) changed since this run started"), err


# ====================================================================================================== paths, YAML
@pytest.mark.parametrize("out", ["run #2", "0123", "null", "on", "123", "[x]", "a: b"])
def test_out_is_a_path_as_written(tmp_path, monkeypatch, capsys, in_process_trials, out):
    """Before: `--out "run #2"` wrote to `run`; `0123` was refused as "must be a string, got 83"."""
    monkeypatch.chdir(tmp_path)
    argv = ["train", "--params", ROOMS4, "--runs", "1", "--out", out,
            "--set", "levels.grid.algorithm.total_steps=2000"]
    assert main(argv) == 0, capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == [out]
    assert len(list((tmp_path / out).glob("rooms4-q*/seed0/finished.json"))) == 1


def test_tune_and_reproduce_out_are_paths_as_written(tmp_path, monkeypatch, capsys, in_process_trials):
    monkeypatch.chdir(tmp_path)
    Path("grid.yaml").write_text(yaml.safe_dump({"experiment": ROOMS4, "seeds": [0], "metric": "gap_area",
                                                 "grid": {"levels.grid.algorithm.learning_rate": [0.1]},
                                                 "set": ["levels.grid.algorithm.total_steps=2000"]}))
    assert main(["tune", "--params", "grid.yaml", "--out", "0123 #t"]) == 0, capsys.readouterr().err
    assert (tmp_path / "0123 #t/grid-ranking.md").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0123 #t", "grid.yaml"]


@pytest.mark.parametrize("argv", [["train", "--out", ""], ["train", "--params", ""], ["plot", "fig2a", "--out", ""],
                                  ["reproduce", "fig2a", "--figures", ""], ["test", "--params", ROOMS4, "--load", ""]])
def test_an_empty_path_is_refused(tmp_path, monkeypatch, capsys, argv):
    """It would have meant the working directory, silently."""
    monkeypatch.chdir(tmp_path)
    err = error_of(capsys, argv)
    assert err.startswith("error: --") and "must not be empty (a path)" in err, err
    assert list(tmp_path.iterdir()) == []


def test_a_key_written_twice_is_an_error_naming_it_and_its_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    text = Path(ROOMS4).read_text()
    lines = text.splitlines()
    number = next(i for i, line in enumerate(lines, 1) if line.startswith("runs:"))
    Path("twice.yaml").write_text(text + "runs: 1\n")
    err = error_of(capsys, ["train", "--params", "twice.yaml", "--out", "out"])
    assert err.startswith(f"error: twice.yaml: not valid YAML: duplicate key 'runs' (first on line {number}) at line "
                          f"{len(lines) + 1}, column 1"), err
    # Nested, and inside a flow mapping of a --set value.
    line = "    evaluation: {interval: 1000, episodes: 10}\n"
    assert line in text
    Path("nested.yaml").write_text(text.replace(line, line + "    evaluation: {interval: 500}\n"))
    assert "duplicate key 'evaluation' (first on line" in error_of(capsys, ["train", "--params", "nested.yaml",
                                                                           "--out", "out"])
    err = error_of(capsys, ["train", "--params", ROOMS4, "--out", "out",
                            "--set", "levels.grid.evaluation={interval: 10, interval: 20}"])
    assert err.startswith("error: --set levels.grid.evaluation: value is not valid YAML: duplicate key 'interval' "
                          "(first on line 1) at line 1, column 16"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nested.yaml", "twice.yaml"]


def bomb() -> str:
    """Nine aliases of nine aliases, nine times over: 9**10 values from a few hundred bytes."""
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    return "\n".join(lines) + "\nname: x\nlevels: []\n"


@pytest.mark.parametrize("text, what", [
    ("name: x\nlevels: " + "[" * 3000 + "]" * 3000 + "\n", "nested more than 100 levels deep at line 2"),
    (bomb(), "aliases expand it to more than 1000000 values"),
    ("a: &a [1, *a]\nname: x\n", "an alias inside its own anchor at line 1"),
])
def test_yaml_too_deep_or_too_large_is_one_line(tmp_path, monkeypatch, capsys, text, what):
    """Found beyond the list: a deeply nested document was a RecursionError, an alias bomb hung the command."""
    monkeypatch.chdir(tmp_path)
    Path("bad.yaml").write_text(text)
    err = error_of(capsys, ["train", "--params", "bad.yaml", "--out", "out"])
    assert err.startswith("error: bad.yaml: not valid YAML: ") and what in err, err
    err = error_of(capsys, ["train", "--out", "out", "--set", "levels.grid.env.params=" + "[" * 3000 + "]" * 3000])
    assert err.startswith("error: --set levels.grid.env.params: value is not valid YAML: nested more than 100")


@pytest.mark.parametrize("text, where", [
    ("name: x\nlevels: [\n  {name: a}\n", "line 4, column 1"),
    ("name: x\n  levels: []\n", "line 2, column 9"),
    ("name: x\nseeds: [1, 2\nruns: 2\n", "line 3, column 5"),
    ("name: 'x\n", "line 2, column 1"),
    ("name: x\nruns: " + "9" * 5000 + "\n", "line 2, column 7"),  # Python reads at most 4300 digits: a ValueError
])
def test_invalid_yaml_names_line_and_column(tmp_path, monkeypatch, capsys, text, where):
    monkeypatch.chdir(tmp_path)
    Path("bad.yaml").write_text(text)
    err = error_of(capsys, ["train", "--params", "bad.yaml", "--out", "out"])
    assert err.startswith("error: bad.yaml: not valid YAML: ") and err.rstrip().endswith(f"at {where}"), err


# ====================================================================================================== damaged files
FINISHED_DAMAGE = [
    ("finished.json", b'{"seed": 0, "lev', "not JSON"),
    ("finished.json", b"\xff\xfe{}", "not UTF-8"),
    ("finished.json", b'{"seed": 3, "levels": {}}', "not the record of seed 0's finished run"),
    ("finished.json", b"[]", "not the record of seed 0's finished run"),
    ("run.yaml", b"name: rooms4-q\nlevels:\n- name: gr", "damaged"),
    ("run.yaml", b"name: rooms4-q\nlevels: 3\n", "damaged (not a run record)"),
    ("run.yaml", b"name: rooms4-q\nlev", "damaged (not valid YAML"),
    ("run.yaml", b"name: [\xff", "damaged (not UTF-8"),
    ("run.yaml", b"name: x\nlevels: [\n", "damaged (not valid YAML: "),
    ("models/grid/level.json", b'{"steps": 20', "damaged (not JSON"),
    ("models/grid/level.json", b'{"steps": 2000, "step_offset": 0, "value": true}', "no 'checksums'"),
    ("models/grid/value.npy", None, "does not match its checksum in level.json"),
    ("models/grid/level.json", b'{"steps": 1, "step_offset": 0, "value": false, "checksums": {"../../run.yaml": "0"}}',
     "lists '../../run.yaml', not a file of this level"),
    ("models/grid/q.npy", b"", "does not match its checksum in level.json"),
    ("models/grid/passive.npy", b"", "not written by this level"),
]


@pytest.mark.parametrize("name, damage, what", FINISHED_DAMAGE, ids=[f"{n}: {w}" for n, _, w in FINISHED_DAMAGE])
def test_a_damaged_file_of_a_run_is_one_line_naming_it_and_what_to_do(tmp_path, monkeypatch, capsys, name, damage,
                                                                     what):
    """Before: JSONDecodeError, YAMLError, UnicodeDecodeError tracebacks, or an error naming no file."""
    monkeypatch.chdir(tmp_path)
    run = trained(ROOMS4, "levels.grid.algorithm.total_steps=2000")
    path = run / name
    path.write_bytes(path.read_bytes()[:100] if damage is None else damage)  # None: truncated
    before = snapshot(tmp_path)
    err = error_of(capsys, ["train", "--params", ROOMS4, "--runs", "1", "--out", "out",
                            "--set", "levels.grid.algorithm.total_steps=2000"])
    assert err.startswith(f"error: {path.resolve()}: ") and what in err, err
    assert ("delete" in err or "restore" in err), err
    assert snapshot(tmp_path) == before


def test_a_damaged_upper_level_of_a_shaping_source_is_named(tmp_path, monkeypatch, capsys):
    """A truncated value.npy of the run a level is shaped `from:`: one line naming it (before: an error naming no
    file)."""
    monkeypatch.chdir(tmp_path)
    shaped = str(ROOT / "experiments/fig2a/rooms4-shaped.yaml")
    source = trained(shaped, "name=upper", "levels.abstract.algorithm.total_steps=2000",
                     "levels.grid.algorithm.total_steps=2000", out="src")
    value = source / "models/grid/value.npy"
    value.write_bytes(value.read_bytes()[:-8])
    raw = yaml.safe_load(Path(shaped).read_text())
    raw["name"], raw["levels"] = "lower", raw["levels"][1:]
    raw["levels"][0]["shaping"]["from"] = str(source.relative_to(tmp_path))
    Path("lower.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    err = error_of(capsys, ["train", "--params", "lower.yaml", "--out", "out"])
    assert err.startswith(f"error: {value.resolve()}: does not match its checksum"), err
    assert not Path("out").exists()


def test_a_checkpoint_without_checksums_is_damaged_and_passed_over(tmp_path, monkeypatch, capsys):
    """Before: a meta.json without checksums counted as intact, so its damaged trainer.pkl failed every resume
    although an older intact checkpoint was there."""
    monkeypatch.chdir(tmp_path)
    run = trained(corridor(), remove=("finished.json", "models/continuous/level.json"))
    whole = (run / "logs/continuous/evaluation.csv").read_text()
    newest = run / "models/continuous/checkpoint_000000400"
    meta = json.loads((newest / "meta.json").read_text())
    del meta["checksums"]
    (newest / "meta.json").write_text(json.dumps(meta))
    (newest / "trainer.pkl").write_bytes(b"\x80")
    err = error_of(capsys, ["test", "--params", str(run / "run.yaml"), "--load", str(newest)])
    assert err.startswith(f"error: --load: damaged checkpoint {newest.resolve() / 'meta.json'}: records no checksums")
    assert "intact: checkpoint_000000200" in err

    notices = []
    exp = load_experiment(str(run / "run.yaml"), out="out")  # where it was made
    run_one(exp, 0, report=lambda row: notices.append(row["message"]) if row.get("event") == "notice" else None)
    assert notices == [f"damaged checkpoint {newest / 'meta.json'}: records no checksums to verify the checkpoint's "
                       "files against; resuming from checkpoint_000000200"]
    assert (run / "logs/continuous/evaluation.csv").read_text() == whole  # the same run as the uninterrupted one


# ====================================================================================================== OS failures
def test_a_disk_filling_up_during_a_deep_run_is_one_line_and_the_resume_is_the_same_run(tmp_path, monkeypatch,
                                                                                       tmpfs):
    """Before: Ray and Tune tracebacks, exit 1, a stray .tmp_checkpoint. Now: one line naming the checkpoint, exit 2,
    nothing partial; with space again, the same command ends the run as an uninterrupted one does."""
    monkeypatch.chdir(tmp_path)
    corridor(total_steps=1000)
    whole = trained("corridor.yaml", out="whole")
    disk = tmpfs("size=1200k")  # two checkpoints (about 450 kB each) fit, not a third
    out = str(disk.relative_to(tmp_path) / "out")
    command = [sys.executable, "-m", "multinav", "train", "--params", "corridor.yaml", "--out", out]
    full = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert full.returncode == 2, full.stderr[-3000:]
    checkpoint = tmp_path / out / "corridor-dqn/seed0/models/continuous/checkpoint_000000600"
    assert full.stderr.splitlines()[-1] == f"error: {checkpoint}: No space left on device", full.stderr[-3000:]
    assert "Traceback" not in full.stderr and "ERROR" not in full.stderr, full.stderr[-3000:]
    assert not [p for p in (tmp_path / out).rglob("*") if p.name.startswith(".") and ".tmp" in p.name]
    assert not (tmp_path / out / "corridor-dqn/seed0/finished.json").exists()

    subprocess.run(["mount", "-o", "remount,size=8m", str(disk)], check=True)
    resumed = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    for log in ("evaluation.csv", "episodes.csv"):
        assert (tmp_path / out / f"corridor-dqn/seed0/logs/continuous/{log}").read_bytes() == \
            (whole / f"logs/continuous/{log}").read_bytes(), log


def test_a_disk_filling_up_during_tabular_runs_is_one_line_and_the_resume_is_the_same_runs(tmp_path, monkeypatch,
                                                                                            tmpfs):
    """Before: exit 1, "9 run(s) failed" and a FAILED line per run (the runs of the command's own workers reported
    an OSError as a failure of the code). Now: one line naming the file, exit 2; with space again, the same command
    ends every run as an uninterrupted command does."""
    monkeypatch.chdir(tmp_path)
    budget = ["--set", "levels.grid.algorithm.total_steps=4000"]
    whole = subprocess.run([sys.executable, "-m", "multinav", "train", "--params", ROOMS4, "--out", "whole",
                            *budget], capture_output=True, text=True, timeout=600)
    assert whole.returncode == 0, whole.stderr[-3000:]
    disk = tmpfs("size=150k")  # a run's files are about 40 kB: some fit, not all 10
    out = str(disk.relative_to(tmp_path) / "out")
    command = [sys.executable, "-m", "multinav", "train", "--params", ROOMS4, "--out", out, *budget]
    full = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert full.returncode == 2, full.stderr[-3000:]
    assert full.stderr.count("\n") == 1 and full.stderr.startswith(f"error: {tmp_path / out}/"), full.stderr
    assert full.stderr.endswith(": No space left on device\n"), full.stderr
    finished = len(list((tmp_path / out).rglob("finished.json")))
    assert 0 < finished < 10

    subprocess.run(["mount", "-o", "remount,size=8m", str(disk)], check=True)
    resumed = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert resumed.stdout.count("finished earlier, skipped") == finished
    runs = sorted((tmp_path / "whole").rglob("evaluation.csv"))
    assert len(runs) == 10
    for log in runs:
        for name in ("evaluation.csv", "episodes.csv"):
            again = tmp_path / out / log.parent.relative_to(tmp_path / "whole") / name
            assert again.read_bytes() == (log.parent / name).read_bytes(), again


@pytest.mark.parametrize("formula, what", [
    ("(" * 5000 + "yellow" + ")" * 5000, "nested more than 200 levels deep"),
    ("!" * 5000 + "yellow", "nested more than 200 levels deep"),
    (" -> ".join(["yellow"] * 3000), "nested more than 200 levels deep"),
    (" & ".join(["F yellow"] * 3000), "a syntax tree 3001 operators deep, at most 200"),
    ("<" + ";".join(["true"] * 3000) + ">end", "a syntax tree 3001 operators deep, at most 200"),
])
def test_formulas_too_deep_or_too_long_are_one_line(tmp_path, monkeypatch, capsys, formula, what):
    """Before: RecursionError tracebacks. The same shapes within the limit compile (tests/test_logic.py)."""
    monkeypatch.chdir(tmp_path)
    kind = "ldlf" if formula.startswith("<") else "ltlf"
    err = error_of(capsys, ["train", "--out", "out", "--set", f"levels.grid.task.kind={kind}",
                            "--set", f"levels.grid.task.formula={json.dumps(formula)}"])
    assert err.startswith("error: levels.grid.task.formula: position ") and what in err, err
    err = error_of(capsys, ["automaton", "--logic", kind, "--formula", formula])
    assert err.startswith("error: --formula: position ") and what in err, err
    assert list(tmp_path.iterdir()) == []


def test_a_formula_of_the_wrong_logic_says_which_it_was_read_as(tmp_path, monkeypatch, capsys):
    """Before: `position 2: expected an operator...` on an LDLf task, with no word of LDLf."""
    monkeypatch.chdir(tmp_path)
    err = error_of(capsys, ["train", "--out", "out", "--set", "levels.grid.task.formula=F(magenta)"])
    assert err == ("error: levels.grid.task.formula: position 2: expected an operator or the end of the formula, "
                   "got '(' (read as LDLf, the task's kind; it parses as LTLf: set levels.grid.task.kind=ltlf)\n")
    err = error_of(capsys, ["train", "--out", "out", "--set", "levels.grid.task.formula=F(magenta"])
    assert err.endswith("(read as LDLf, the task's kind)\n"), err


LONG = "x" * 300  # longer than a file name may be (255 bytes on Linux file systems)
OS_FAULTS = [
    (["train", "--out", LONG], LONG, "File name too long"),
    (["train", "--out", f"{LONG}/out"], LONG, "File name too long"),
    (["plot", "fig2a", "--out", LONG], LONG, "File name too long"),
    (["reproduce", "fig2a", "--figures", LONG], LONG, "File name too long"),
    (["train", "--params", f"{LONG}.yaml"], f"{LONG}.yaml", "File name too long"),
    (["test", "--params", ROOMS4, "--load", LONG], LONG, "File name too long"),
    (["train", "--out", "/proc/nope"], "--out: cannot create /proc/nope", "virtual file system"),
    (["reproduce", "fig2a", "--figures", "/proc/nope"], "--figures: cannot create", "virtual file system"),
    (["train", "--out", "loop/out"], "out: loop/out", "a loop of symbolic links"),
    (["train", "--params", "folder"], "folder", "not a regular file"),
    (["train", "--params", "/dev/null"], "/dev/null", "not a regular file"),
]


@pytest.mark.parametrize("argv, where, what", OS_FAULTS, ids=[" ".join(a)[:60] for a, _, _ in OS_FAULTS])
def test_operating_system_limits_on_paths_are_one_line(tmp_path, monkeypatch, capsys, argv, where, what):
    """Before: `--out /proc/nope` said "no space left on the device", a symbolic-link loop was a traceback."""
    monkeypatch.chdir(tmp_path)
    os.symlink("loop", "loop")
    Path("folder").mkdir()
    before = sorted(tmp_path.rglob("*"))
    err = error_of(capsys, argv)
    assert err.startswith("error: ") and where in err and what in err, err
    assert sorted(tmp_path.rglob("*")) == before


# ====================================================================================================== Ray clean-up
def test_a_stale_ray_directory_is_cleaned_of_its_instances_processes_only(tmp_path, monkeypatch):
    """Before: every process of the user whose command line named the stale directory was ended (a `tail -f` of its
    log). Now: only the processes its instance started (they carry its mark), not another instance's either."""
    from multinav.ray_session import INSTANCE_VARIABLE, _start_time

    monkeypatch.chdir(tmp_path)
    root = Path(tempfile.mkdtemp(prefix="mnray", dir="/tmp"))  # short: Ray's socket paths
    gone = subprocess.Popen(["sleep", "0"])  # the driver, killed long ago
    started = _start_time(gone.pid)
    gone.wait()
    stale = root / str(gone.pid)
    (stale / "logs").mkdir(parents=True)
    (stale / "logs/raylet.out").write_text("")
    instance = f"{stale}@{started}"
    (stale / "owner.json").write_text(json.dumps({"pid": gone.pid, "started": started, "instance": instance}))
    env = {k: v for k, v in os.environ.items() if k != INSTANCE_VARIABLE}
    raylet = subprocess.Popen(["sleep", "600"], env={**env, INSTANCE_VARIABLE: instance})  # what it started
    other = subprocess.Popen(["sleep", "600"], env={**env, INSTANCE_VARIABLE: f"{stale}@{started + 1}"})
    tail = subprocess.Popen(["tail", "-f", str(stale / "logs/raylet.out")], env=env)
    try:
        # A deep run: the command starts a Ray instance of its own, and cleans stale ones first (a tabular run
        # starts no Ray at all).
        from test_deep_runs import write_experiment

        params = write_experiment(tmp_path)
        command = [sys.executable, "-m", "multinav", "train", "--params", str(params), "--out", "out",
                   "--set", "levels.continuous.algorithm.total_steps=200"]
        done = subprocess.run(command, env={**env, "MULTINAV_RAY_TEMP": str(root)}, capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        assert raylet.wait(timeout=10) is not None and not stale.exists()
        assert tail.poll() is None and other.poll() is None
        assert list(root.iterdir()) == []  # the command's own instance ended too
    finally:
        for proc in (raylet, other, tail):
            proc.kill()
            proc.wait()
        shutil.rmtree(root, ignore_errors=True)


def test_an_address_answering_http2_but_not_grpc_is_one_line_at_once(tmp_path):
    """Before: a proxy accepting every address and answering HTTP/2 with status 404 passed the check, and ray.init
    printed 20 lines of gcs_client RpcErrors for 24 s."""
    from test_validation import _listener

    settings = bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
    not_found = bytes([0, 0, 1, 1, 4, 0, 0, 0, 1, 0x8D])  # HEADERS on stream 1: :status 404 (HPACK static entry 13)
    server, held = _listener(settings + not_found)
    start = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "multinav", "train", "--params", ROOMS4, "--out", "out",
                             "--address", "127.0.0.1:%d" % server.getsockname()[1]], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - start
    server.close()
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr[-2000:]
    assert result.stderr.startswith("error: --address: ") and "answers, but not as a Ray cluster" in result.stderr
    assert list(tmp_path.iterdir()) == [] and elapsed < CONNECT_TIMEOUT + 30


# ====================================================================================================== output
def test_rendered_episodes_are_separated_and_a_deep_test_prints_no_rllib_warning(tmp_path, monkeypatch):
    """Before: `test --render` printed its frames without episode separators (1800 lines), and a deep `test`
    printed RLlib's DeprecationWarning of its own RLModuleConfig."""
    monkeypatch.chdir(tmp_path)
    tabular = trained(ROOMS4, "levels.grid.algorithm.total_steps=2000")
    deep = trained(corridor())
    command = [sys.executable, "-m", "multinav", "test", "--render"]
    shown = subprocess.run([*command, "--params", str(tabular / "run.yaml"), "--episodes", "2",
                            "--load", str(tabular / "models/grid")], capture_output=True, text=True, timeout=300)
    assert shown.returncode == 0 and shown.stderr == "", shown.stderr
    lines = shown.stdout.splitlines()
    assert lines[0] == "===== episode 1/2 =====" and lines[1] == "step 0:"
    ends = [line for line in lines if line.startswith("===== end of episode")]
    assert len(ends) == 2 and "===== episode 2/2 =====" in lines and ends[1].startswith("===== end of episode 2/2: ")
    shown = subprocess.run([*command, "--params", str(deep / "run.yaml"), "--load", str(deep / "models/continuous")],
                           capture_output=True, text=True, timeout=300)
    assert shown.returncode == 0 and shown.stderr == "", shown.stderr
    assert shown.stdout.startswith("===== episode 1/1 =====\nstep 0:\n")
    assert "continuous: 1 greedy episode: " in shown.stdout


def test_a_gap_that_rounds_to_zero_prints_no_minus_sign(tmp_path, monkeypatch, capsys):
    """Before: an exact length a hair below the optimum (float rounding) printed a -0.0% gap."""
    from multinav.evaluation import TABULAR_COLUMNS, EvaluationLog

    monkeypatch.chdir(tmp_path)
    exp = load_experiment(ROOMS4, ["runs=1"], out="out")
    run = write_run_record(exp, 0, provenance())
    log = EvaluationLog(run / "logs/grid/evaluation.csv", TABULAR_COLUMNS)
    log.append({"step": 0, "total_step": 0, "length_mean": 11.48, "length_std": 0.0, "success_rate": 1.0,
                "return_mean": 0.5, "exact_length": 11.4799999, "optimal_length": 11.48, "exact_value": 0.5,
                "optimal_value": 0.5})
    log.write()
    (run / "finished.json").write_text(json.dumps({"seed": 0, "levels": {}}))
    assert main(["train", "--params", ROOMS4, "--runs", "1", "--out", "out"]) == 0
    out = capsys.readouterr().out
    assert "   0.0%" in out and "-0.0%" not in out, out


@pytest.mark.parametrize("name, argv", [
    ("run.yaml", ["test", "--params", "{run}/run.yaml", "--load", "{run}/models/grid"]),
    ("models/grid/q.npy", ["test", "--params", "{run}/run.yaml", "--load", "{run}/models/grid/q.npy"]),
    ("models/grid/q.npy", ["test", "--params", "{run}/run.yaml", "--load", "{run}/models/grid"]),
    ("run.yaml", ["analyze", "episodes", "{run}"]),
    ("run.yaml", ["plot", "{experiment}"]),
])
def test_the_files_of_a_run_that_other_commands_read_are_checked_too(tmp_path, monkeypatch, capsys, name, argv):
    """`test`, `analyze` and `plot` read a finished run: a truncated run.yaml or table is named, not half-read."""
    monkeypatch.chdir(tmp_path)
    run = trained(ROOMS4, "levels.grid.algorithm.total_steps=2000").relative_to(tmp_path)
    path = run / name
    path.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    argv = [a.format(run=run, experiment=run.parent) for a in argv]
    err = error_of(capsys, argv)
    assert err.startswith("error: ") and (str(path) in err or str(path.resolve()) in err), err  # plot: target first
    assert "damaged" in err or "does not match its checksum" in err or "not valid YAML" in err, err
