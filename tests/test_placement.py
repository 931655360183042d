"""Where runs go and which seeds they are is set by the flags (--runs, --seed, --out), never by --set, and a run's
record lists what made it: --set of a placement key or of the record's own keys is one line naming what to use; a
run.yaml re-runs where the command says (without --out: the default `outputs`, not the out it recorded)."""

import shutil
from pathlib import Path

import pytest
import yaml

from multinav.__main__ import main

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--set", "levels.grid.algorithm.total_steps=3000", "--set", "levels.abstract.algorithm.total_steps=2000"]


@pytest.mark.parametrize("runs, assignment, message", [
    (["--runs", "2"], "seeds=[3,1]", "error: --set seeds: cannot be set this way: use --seed and --runs (or seeds: "
     "in the experiment file)"),
    (["--runs", "2"], "seeds=[]", "error: --set seeds: cannot be set this way: use --seed and --runs (or seeds: in "
     "the experiment file)"),
    (["--runs", "2"], "runs=100001", "error: --set runs: cannot be set this way: use --runs"),
    ([], "seed=4", "error: --set seed: cannot be set this way: use --seed"),
    ([], "out=elsewhere", "error: --set out: cannot be set this way: use --out"),
    ([], "overrides=[]", "error: --set overrides: cannot be set this way: the run record's list of --set "
     "assignments is written by --set itself"),
    ([], "provenance.git_commit=x", "error: --set provenance: cannot be set this way: the run record's provenance "
     "is written by the run itself"),
])
def test_set_of_a_placement_or_record_key_is_one_line_naming_the_flag(tmp_path, monkeypatch, capsys, runs,
                                                                       assignment, message):
    monkeypatch.chdir(tmp_path)
    code = main(["train", "--params", str(ROOT / "experiments/fig2a/rooms4-q.yaml"), *runs, *TINY[:2],
                 "--set", assignment])
    assert code == 2
    assert capsys.readouterr().err == message + "\n"
    assert list(tmp_path.iterdir()) == []


def test_tune_refuses_a_record_key_in_its_set_and_on_the_command_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("grid.yaml").write_text(yaml.safe_dump({
        "experiment": str(ROOT / "experiments/fig2a/rooms4-q.yaml"), "seeds": [0], "metric": "gap_area",
        "grid": {"levels.grid.algorithm.learning_rate": [0.1, 0.5]}, "set": ["overrides=[]"]}))
    assert main(["tune", "--params", "grid.yaml"]) == 2
    assert capsys.readouterr().err == ("error: set: overrides: cannot be set this way: the run record's list of "
                                       "--set assignments is written by --set itself\n")
    Path("grid.yaml").write_text(yaml.safe_dump({
        "experiment": str(ROOT / "experiments/fig2a/rooms4-q.yaml"), "seeds": [0], "metric": "gap_area",
        "grid": {"levels.grid.algorithm.learning_rate": [0.1, 0.5]}}))
    assert main(["tune", "--params", "grid.yaml", "--set", "provenance={}"]) == 2
    assert capsys.readouterr().err == ("error: --set provenance: cannot be set this way: the run record's "
                                       "provenance is written by the run itself\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.yaml"]


def test_a_run_yaml_without_out_reruns_into_outputs_not_its_recorded_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--params", str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"), *TINY,
                 "--out", "elsewhere"]) == 0
    shutil.move("elsewhere", "moved")
    [first] = Path("moved").glob("rooms4-shaped+*/seed0")
    assert yaml.safe_load((first / "run.yaml").read_text())["out"] == str(tmp_path / "elsewhere")
    capsys.readouterr()

    assert main(["train", "--params", str(first / "run.yaml")]) == 0
    assert not Path("elsewhere").exists()  # the recorded out, which the command did not name
    again = Path("outputs") / first.parent.name / "seed0"
    assert (again / "finished.json").is_file()
    for log in ("logs/abstract/evaluation.csv", "logs/grid/evaluation.csv"):  # exactly that run, re-run
        assert (again / log).read_bytes() == (first / log).read_bytes()
