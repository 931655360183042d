"""analyze and plot say the state of the runs they read, from a temporary working directory with relative paths: a
tabular run is no deep level's log (not "damaged"), a run without finished.json is not finished (and not drawn
among the finished), and `plot --in-progress` before the first evaluation says when it comes."""

from pathlib import Path

from test_fig6 import write_figure

from multinav.__main__ import main

ROOT = Path(__file__).resolve().parent.parent


def tabular_run(tmp_path, monkeypatch, capsys) -> Path:
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--params", str(ROOT / "experiments/fig2a/rooms4-q.yaml"), "--runs", "2",
                 "--set", "levels.grid.algorithm.total_steps=2000"]) == 0
    capsys.readouterr()
    (run,) = Path("outputs").glob("rooms4-q*")
    return run


def test_analyze_episodes_of_a_tabular_run_says_so_not_damaged(tmp_path, monkeypatch, capsys):
    run = tabular_run(tmp_path, monkeypatch, capsys)
    assert main(["analyze", "episodes", f"{run}/seed0"]) == 2
    assert capsys.readouterr().err == (f"error: {run}/seed0: its bottom level 'grid' is tabular, whose episode log "
                                       "records lengths and returns, not goal or sink episodes: analyze episodes "
                                       "reads a deep level's\n")


def test_plot_of_a_directory_does_not_draw_a_run_without_finished_json(tmp_path, monkeypatch, capsys):
    run = tabular_run(tmp_path, monkeypatch, capsys)
    (run / "seed1" / "finished.json").unlink()
    assert main(["plot", str(run)]) == 2
    assert capsys.readouterr().err == (f"error: {run}: {run}: seed1 not finished (no finished.json): plot draws "
                                       "finished runs; the command that trains them resumes them\n")
    assert not Path("outputs/figures").exists()


def test_plot_in_progress_before_the_first_evaluation_says_when_it_comes(tmp_path, monkeypatch, capsys):
    write_figure(tmp_path)
    monkeypatch.chdir(tmp_path)
    argv = ["plot", "fig6-reference", "--outputs", "runs", "--in-progress"]
    assert main(argv) == 2  # nothing trains there
    assert capsys.readouterr().err == ("error: fig6-reference: no run started under runs: `python -m multinav "
                                       "reproduce fig6-reference --out runs` trains them\n")
    # A run started (its record written), its deep level not yet at its first checkpoint: no error, nothing drawn.
    Path("runs/tiny-dqn/seed0").mkdir(parents=True)
    Path("runs/tiny-dqn/seed0/run.yaml").write_text("{}")
    assert main(argv) == 0
    assert capsys.readouterr().out == ("fig6-reference: nothing drawn yet: 1 of 5 runs started, none has logged an "
                                       "evaluation of its deep level; the first are logged with its first "
                                       "checkpoint, at level step 1500 (a shaped run trains its upper levels "
                                       "first)\n")
    assert sorted(p.name for p in Path("runs").iterdir()) == ["tiny-dqn"]
