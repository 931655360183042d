"""Progress lines: each level's first evaluation is printed, later ones at most once per PROGRESS_INTERVAL."""

from multinav.progress import Progress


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
    assert "(active 0.50)" in lines[1] and lines[1].endswith("900 env steps/s, ETA 00:01:00")


def test_a_deep_levels_rate_and_eta_are_of_wall_clock_since_it_started(monkeypatch):
    """Before: the rate was learner.csv's training-only throughput, which leaves out the evaluations and the other
    seeds of a batched trial, and the ETA it gave was 3-5x short (measured on a 3-seed trial at the reference's
    ratio). Now both are of the wall clock since the level started or resumed."""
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
