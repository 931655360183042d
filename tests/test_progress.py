"""Progress lines: each level's first evaluation is printed, later ones at most once per PROGRESS_INTERVAL."""

from pathlib import Path

from multinav import progress as progress_module
from multinav.__main__ import main
from multinav.progress import Progress, clock

ROOT = Path(__file__).resolve().parent.parent


def test_each_levels_first_evaluation_is_printed_however_fast_the_level_above_ran():
    lines: list[str] = []
    progress = Progress(1, lines.append)
    for step in (0, 100, 200):  # a tabular level finishing within the interval: only its first line
        progress.evaluation("shaped/seed0", {"level": "grid", "step": step, "success_rate": 1.0})
    deep = {"level": "continuous", "step": 0, "success_rate": 0.0, "members": 2, "active_success_rate": 0.5,
            "train_successes": 0, "train_episodes": 3, "env_steps_per_s": 900.0, "eta_s": 60.0}
    progress.evaluation("shaped/seed0", deep)
    progress.evaluation("shaped/seed0", {**deep, "step": 500})  # within the interval: dropped
    assert [line.split(" level ")[1].split(" step ")[0] for line in lines] == ["grid", "continuous"]
    assert "(active 0.50)" in lines[1] and lines[1].endswith("900 env steps/s, ETA 00:01:00; command ETA ?")


def test_a_deep_levels_rate_and_eta_are_of_wall_clock_since_it_started(monkeypatch):
    """The rate and the ETA are of the wall clock since the level started or resumed, not learner.csv's
    training-only throughput, which leaves out the evaluations and the other seeds of a batched trial (an ETA from
    it is 3-5x short on a 3-seed trial at the reference's ratio)."""
    from types import SimpleNamespace

    from multinav.rllib import level

    monkeypatch.setattr(level.time, "perf_counter", lambda: 110.0)
    trainer = SimpleNamespace(cfg=SimpleNamespace(total_steps=10_000), members=1)
    run = SimpleNamespace(wall=(100.0, 1_000), step=6_000, successes=2, episodes=[{}] * 30,
                          learner_rows=[{"env_steps_per_s": 5_000.0}])
    row = level.DeepLevelTrainer.progress(trainer, run)
    assert row["env_steps_per_s"] == 500.0 and row["eta_s"] == 8.0  # 5000 steps in 10 s; 4000 left
    assert row["train_successes"] == 2 and row["train_episodes"] == 30
    run.step = 1_000  # nothing trained since it resumed: no rate, no ETA yet
    row = level.DeepLevelTrainer.progress(trainer, run)
    assert row["env_steps_per_s"] == 0.0 and row["eta_s"] != row["eta_s"]


def test_the_command_eta_is_of_all_its_runs_at_the_rate_so_far(monkeypatch):
    """The README put `reproduce fig6-ablations` at ≈ 4 h while its progress line said 00:01:57: that was one run's
    time left. The command's ETA is the share of all its runs still to train over the share trained per second since
    it started; what a resumed run had done before does not count as speed."""
    now = [0.0]
    monkeypatch.setattr(progress_module.time, "monotonic", lambda: now[0])
    lines: list[str] = []
    work = {f"shaped/seed{s}": [("grid", 0), ("continuous", 1000)] for s in range(3)}
    progress = Progress(3, lines.append, work)
    now[0] = 5.0
    progress.evaluation("shaped/seed0", {"level": "grid", "step": 3000, "success_rate": 1.0})  # the upper level
    assert lines[-1].endswith("; command ETA ?")  # nothing of the deep level trained yet
    now[0] = 10.0  # the rate is counted from here: Ray's start and the grid level are no deep training
    progress.evaluation("shaped/seed0", {"level": "continuous", "step": 0, "success_rate": 0.0})
    now[0] = 20.0
    progress.evaluation("shaped/seed0", {"level": "continuous", "step": 500, "success_rate": 0.0})
    assert progress.command_eta() == 50.0  # half a run in 10 s, 2.5 runs left
    progress.evaluation("shaped/seed1", {"level": "continuous", "step": 800, "success_rate": 0.0})  # resumed
    assert progress.command_eta() == 34.0  # 1.7 runs left at the same rate
    now[0] = 30.0
    progress.ended("shaped/seed0", None)
    assert progress.command_eta() == 24.0 and lines[-1] == "shaped/seed0: done [1/3 runs]"
    assert clock(90061.4) == "25:01:01" and clock(float("nan")) == "?"


def test_a_commands_progress_lines_give_its_eta(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--params", str(ROOT / "experiments/fig2a/rooms4-q.yaml"), "--runs", "2",
                 "--set", "levels.grid.algorithm.total_steps=2000"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if " level grid step " in line]
    assert lines and all("; command ETA " in line for line in lines)
