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
