"""The command line: bad input gives one line `error: <where>: <what>`, exit 2 and writes nothing; train, test and
reproduce work end to end (tabular runs without Ray: in the command's process, or its worker processes)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from multinav.__main__ import main
from conftest import experiment_dir

ROOT = Path(__file__).resolve().parent.parent
ROOM4_TINY = ["--params", "experiments/fig2a/rooms4-shaped.yaml", "--runs", "1",
              "--set", "levels.grid.algorithm.total_steps=3000", "--set", "levels.abstract.algorithm.total_steps=2000"]


def run_cli(capsys, *argv):
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


BAD_INPUT = [
    (["train", "--params", "nope.yaml"], "error: nope.yaml: no such file"),
    (["train", "--set", "levels.grid.env.map=nowhere"], "error: levels.grid.env.map: map 'nowhere'"),
    (["train", "--set", "levels.grid.env.start=[0, 0]"], "error: levels.grid.env.start: start [0, 0] is not a free"),
    (["train", "--set", "levels.grid.task.formula=<true*; purple>end"], "error: levels.grid.task.formula: atom 'purple'"),
    (["train", "--set", "levels.grid.algorithm.gamma=2"], "error: levels.grid.algorithm.gamma: must be in (0, 1]"),
    (["train", "--set", "levels.grid.evaluation.episodes=0"], "error: levels.grid.evaluation.episodes"),
    (["train", "--set", "nokey"], "error: --set nokey: expected dotted.key=value"),
    (["train", "--runs", "0"], "error: --runs: must be > 0"),
    (["train", "--runs", "two"], "error: multinav train: argument --runs: invalid int value"),
    (["train", "--bogus"], "error: multinav: unrecognized arguments: --bogus"),
    (["frobnicate"], "error: multinav: argument command: invalid choice"),
    (["test", "--params", "experiments/fig2a/rooms4-q.yaml", "--load", "missing.npy"],
     "error: --load: no such file or directory"),
]


@pytest.mark.parametrize("argv, message", BAD_INPUT, ids=[" ".join(a) for a, _ in BAD_INPUT])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    if argv[0] == "train":
        argv = [*argv, "--out", str(out)]
    code, stdout, stderr = run_cli(capsys, *argv)
    assert code == 2
    assert stderr.startswith(message), stderr
    assert stderr.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("text, what", [
    ("#####\n#a.a#\n#####\n", "only '#' and room letters"),
    ("#####\n#aaa#\n#aa\n#####\n", "not rectangular"),
    ("#####\n#aaab\n#####\n", "not closed by walls"),
    ("#######\n#aa#bb#\n#######\n", "not reachable"),
])
def test_bad_map_file(tmp_path, capsys, text, what):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    code, _, stderr = run_cli(capsys, "train", "--set", f"levels.grid.env.map={path}", "--out", str(tmp_path / "o"))
    assert code == 2 and stderr.startswith("error: levels.grid.env.map:") and what in stderr, stderr
    assert not (tmp_path / "o").exists()


def test_help_everywhere():
    for argv in (["--help"], ["train", "--help"], ["test", "--help"], ["bench", "--help"]):
        result = subprocess.run([sys.executable, "-m", "multinav", *argv], capture_output=True, text=True)
        assert result.returncode == 0 and "usage: multinav" in result.stdout


def test_train_then_test_a_saved_table(tmp_path, capsys, monkeypatch):
    code, stdout, _ = run_cli(capsys, "train", *ROOM4_TINY, "--out", str(tmp_path))
    assert code == 0
    assert "within 5% at" in stdout  # the result table
    run = experiment_dir(tmp_path, "rooms4-shaped") / "seed0"
    for part in ("run.yaml", "finished.json", "logs/abstract/evaluation.csv", "logs/grid/evaluation.csv",
                 "models/grid/active.npy", "models/grid/passive.npy", "models/abstract/q.npy"):
        assert (run / part).is_file(), part

    code, stdout, _ = run_cli(capsys, "test", "--params", str(run / "run.yaml"),
                              "--load", str(run / "models/grid/passive.npy"), "--episodes", "2", "--render")
    assert code == 0
    assert "@" in stdout and "grid: 2 greedy episodes" in stdout

    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((3, 6)))
    code, _, stderr = run_cli(capsys, "test", "--params", str(run / "run.yaml"), "--load", str(wrong),
                              "--level", "grid")
    assert code == 2 and "does not match level 'grid'" in stderr

    # Same command again: the finished run is skipped, its files untouched.
    before = (run / "logs/grid/evaluation.csv").stat().st_mtime_ns
    code, stdout, _ = run_cli(capsys, "train", *ROOM4_TINY, "--out", str(tmp_path))
    assert code == 0 and "finished earlier, skipped" in stdout
    assert (run / "logs/grid/evaluation.csv").stat().st_mtime_ns == before

    # A different config into the same run directory is refused: the run's own record with one value edited.
    import yaml

    record = yaml.safe_load((run / "run.yaml").read_text())
    record["levels"][-1]["algorithm"]["gamma"] = 0.9
    (tmp_path / "edited.yaml").write_text(yaml.safe_dump(record))
    code, _, stderr = run_cli(capsys, "train", "--params", str(tmp_path / "edited.yaml"), "--out", str(tmp_path))
    assert code == 2 and "made by a different config" in stderr

    # The same run reached through a relative --out from another working directory is the same run: skipped.
    monkeypatch.chdir(tmp_path.parent)
    code, stdout, _ = run_cli(capsys, "train", *[str(ROOT / a) if a.endswith(".yaml") else a for a in ROOM4_TINY],
                              "--out", f"{tmp_path.name}/")
    assert code == 0 and "finished earlier, skipped" in stdout


def test_reproduce_trains_what_is_missing_then_plots(tmp_path, capsys, monkeypatch):
    """`reproduce fig2a` in a working directory whose experiments/fig2a holds two tiny curves: both are trained,
    then drawn with their table next to the runs (<out>/figures), experiments/results untouched; a second call
    trains nothing, and --figures puts the figure where it says."""
    import yaml

    folder = tmp_path / "experiments" / "fig2a"
    folder.mkdir(parents=True)
    for name in ("rooms4-q", "rooms4-shaped"):
        raw = yaml.safe_load((Path(__file__).resolve().parent.parent / f"experiments/fig2a/{name}.yaml").read_text())
        raw["runs"] = 2
        raw["levels"][-1]["algorithm"]["total_steps"] = 3000
        (folder / f"{name}.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    monkeypatch.chdir(tmp_path)
    code, stdout, _ = run_cli(capsys, "reproduce", "fig2a", "--out", "runs")
    assert code == 0
    assert "4 runs" in stdout and "done [4/4 runs]" in stdout
    figures = tmp_path / "runs" / "figures"
    assert (figures / "fig2a.png").is_file() and (figures / "fig2a.pdf").is_file()
    table = (figures / "fig2a-table.md").read_text()
    assert "| rooms4-q | Q-learning |" in table and "| rooms4-shaped | Q-learning + RS (ours) |" in table
    assert not (tmp_path / "experiments" / "results").exists()
    code, stdout, _ = run_cli(capsys, "reproduce", "fig2a", "--out", "runs", "--figures", "experiments/results")
    assert code == 0 and stdout.count("finished earlier, skipped") == 4
    assert (tmp_path / "experiments" / "results" / "fig2a-table.md").read_text() == table

    # --seed: another sample, the same number of runs from that seed on, beside the first one's; plot finds it.
    code, _, stderr = run_cli(capsys, "plot", "fig2a", "--outputs", "runs", "--seed", "7", "--out", "figs7")
    assert code == 2 and "reproduce fig2a --out runs --seed 7` trains" in stderr and not (tmp_path / "figs7").exists()
    code, stdout, _ = run_cli(capsys, "reproduce", "fig2a", "--out", "runs", "--seed", "7", "--figures", "sample7")
    assert code == 0 and "4 runs" in stdout and "finished earlier" not in stdout
    assert sorted(p.name for p in (tmp_path / "runs" / "rooms4-q").iterdir()) == ["seed0", "seed1", "seed7", "seed8"]
    sample = (tmp_path / "sample7" / "fig2a-table.md").read_text()
    assert sample != table and "| rooms4-shaped | Q-learning + RS (ours) |" in sample
    assert run_cli(capsys, "plot", "fig2a", "--outputs", "runs", "--seed", "7", "--out", "figs7")[0] == 0
    assert (tmp_path / "figs7" / "fig2a-table.md").read_text() == sample
    assert run_cli(capsys, "plot", "fig2a", "--outputs", "runs", "--out", "figs0")[0] == 0
    assert (tmp_path / "figs0" / "fig2a-table.md").read_text() == table
