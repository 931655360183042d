"""`reproduce` of a deep-level figure on a tiny profile: both arms trained through Tune from a temporary working
directory with relative paths, then the figure (active, passive and training-length panels) and the table (per arm
and member: first total_step with mean greedy success ≥ 95%, final success from final.csv); a second call trains
nothing. And `analyze potential` against the exact V* of the upper level."""

from pathlib import Path

import numpy as np
import yaml

from multinav.__main__ import main
from multinav.evaluation import read_csv

CORRIDOR = "#####\n#bbb#\n#aaa#\n#aaa#\n#aaa#\n#####"
CONTINUOUS = {"name": "continuous",
              "env": {"kind": "continuous_rooms", "map": CORRIDOR, "start": [2, 4], "fail_p": 0.0, "time_limit": 30},
              "task": {"kind": "reach", "goal": "b"},
              "algorithm": {"kind": "dqn", "total_steps": 1500, "gamma": 0.9, "learning_rate": 0.001,
                            "learning_starts": 100, "buffer_size": 5000, "update_on": "episodes",
                            "updates_per_episode": 16, "target_update_interval": 100, "checkpoint_interval": 1500},
              "evaluation": {"interval": 500, "episodes": 2, "final_episodes": 4}}
GRID = {"name": "grid", "env": {"kind": "grid_rooms", "map": CORRIDOR, "start": [2, 4], "time_limit": 30},
        "task": {"kind": "reach", "goal": "b"},
        "algorithm": {"kind": "q_learning", "total_steps": 3000, "gamma": 0.9},
        "evaluation": {"interval": 1000, "episodes": 2}}


def write_figure(root):
    folder = root / "experiments" / "fig6-reference"
    folder.mkdir(parents=True)
    # batch_seeds 2: a seed pair per trial (the same runs as alone), so fewer trials start.
    plain = {"name": "tiny-dqn", "runs": 2, "batch_seeds": 2, "levels": [CONTINUOUS]}
    shaped = {"name": "tiny-dqn-shaped", "runs": 2, "batch_seeds": 2,
              "levels": [GRID, {**CONTINUOUS, "shaping": {"from": "grid"}}]}
    upper = {"name": "tiny-grid", "runs": 2, "levels": [GRID]}  # as fig6's upper levels: trained, not an arm
    tandem = {"name": "tiny-dqn-tandem", "runs": 1,  # a passive DQN beside plain DQN's acting one
              "levels": [{**CONTINUOUS, "algorithm": {**CONTINUOUS["algorithm"], "tandem": True}}]}
    for exp in (plain, shaped, upper, tandem):
        (folder / f"{exp['name']}.yaml").write_text(yaml.safe_dump(exp, sort_keys=False))


def reproduce_here(root, monkeypatch, capsys, figure: str, runs: int) -> str:
    """``reproduce <figure> --out runs`` from ``root`` (relative paths, as a user types it): its output."""
    monkeypatch.chdir(root)
    assert main(["reproduce", figure, "--out", "runs"]) == 0
    out = capsys.readouterr().out
    assert f"{runs} runs" in out and f"done [{runs}/{runs} runs]" in out
    return out


def test_reproduce_a_deep_figure_then_analyze_its_potential(tmp_path, monkeypatch, capsys):
    write_figure(tmp_path)
    out = reproduce_here(tmp_path, monkeypatch, capsys, "fig6-reference", 7)
    assert "env steps/s, ETA" in out  # the progress line of a deep run
    progress = [line for line in out.splitlines() if "env steps/s, ETA" in line]
    for name, members in (("tiny-dqn-shaped", 2), ("tiny-dqn-tandem", 2), ("tiny-dqn", 1)):
        lines = [line for line in progress if line.startswith(f"{name}/seed")]
        assert lines and all((" (active " in line) == (members == 2) for line in lines), name
    figures = tmp_path / "runs" / "figures"
    assert (figures / "fig6-reference.png").is_file() and (figures / "fig6-reference.pdf").is_file()
    table = (figures / "fig6-reference-table.csv").read_text().splitlines()
    assert table[0].startswith("experiment,member,seeds,evaluated_to,first_mean_success_95")
    rows = [line.split(",") for line in table[1:]]
    assert [(r[0], r[1]) for r in rows] == [("tiny-dqn-shaped", "active"), ("tiny-dqn-shaped", "passive"),
                                            ("tiny-dqn-tandem", "active"), ("tiny-dqn-tandem", "passive"),
                                            ("tiny-dqn", "single")]
    run = tmp_path / "runs" / "tiny-dqn-shaped" / "seed0"
    # The late success column: each seed's evaluations after step 0 (fewer than LATE_EVALUATIONS here), per member.
    header = table[0].split(",")
    for line in table[1:]:
        row = dict(zip(header, line.split(",")))
        column = "active_success_rate" if row["member"] == "active" else "success_rate"
        logs = [read_csv(tmp_path / f"runs/{row['experiment']}/seed{s}/logs/continuous/evaluation.csv")
                for s in range(int(row["seeds"]))]
        assert row["late_success_per_seed"] == " ".join(
            f"{np.mean([r[column] for r in log if r['step'] > 0]):.2f}" for log in logs)
    final = (run / "logs/continuous/final.csv").read_text().splitlines()
    assert final[0].startswith("member,") and [line.split(",")[0] for line in final[1:]] == ["passive", "active"]
    assert all(line.split(",")[3] == "4" for line in final[1:])  # final_episodes greedy episodes per member
    evaluation = (run / "logs/continuous/evaluation.csv").read_text().splitlines()[0].split(",")
    assert evaluation[-3:] == ["active_length_mean", "active_success_rate", "active_return_mean"]

    assert main(["reproduce", "fig6-reference", "--out", "runs"]) == 0
    assert capsys.readouterr().out.count("finished earlier, skipped") == 7

    # `test --member`: each member's greedy policy from the final checkpoint reproduces its logged evaluation.
    last = read_csv(run / "logs/continuous/evaluation.csv")[-1]
    models = "runs/tiny-dqn-shaped/seed0/models/continuous"
    for member, column in (("active", "active_length_mean"), ("passive", "length_mean"), ("output", "length_mean")):
        assert main(["test", "--params", str(run / "run.yaml"), "--load", models, "--member", member,
                     "--episodes", "2"]) == 0
        assert f"length mean {last[column]:.2f}" in capsys.readouterr().out, member
    assert main(["test", "--params", "runs/tiny-dqn/seed0/run.yaml", "--load", "runs/tiny-dqn/seed0/models/continuous",
                 "--member", "passive"]) == 2
    assert "--member: this checkpoint has one member" in capsys.readouterr().err

    assert main(["analyze", "potential", "runs/tiny-dqn-shaped/seed0", "runs/tiny-dqn-shaped/seed1"]) == 0
    report = capsys.readouterr().out.splitlines()
    assert report[0] == "Potential from level 'grid', over its reachable states with V* > 0:"
    assert report[2].startswith("| run | V̂*(start) | V*(start)")
    overall = report[2:report.index("", 2)]
    assert [row.split(" | ")[0] for row in overall[2:]] == ["| tiny-dqn-shaped/seed0", "| tiny-dqn-shaped/seed1",
                                                             "| mean of 2"]
    v_hat, v_star = (float(v) for v in report[4].split("|")[2:4])
    assert v_star == round(0.9 ** 2, 3)  # 3 cells up to the goal row, no failures: reward on the 3rd step
    assert 0 < v_hat <= v_star + 1e-9

    # `analyze episodes`: the training episodes of each run per window of level steps, as its episodes.csv has them.
    assert main(["analyze", "episodes", "runs/tiny-dqn/seed0", "runs/tiny-dqn-shaped/seed1", "--window", "100"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("| run | to step | 0–100 | 100–200 | ")
    for line, run in zip(table[2:], ("runs/tiny-dqn/seed0", "runs/tiny-dqn-shaped/seed1")):
        episodes = read_csv(tmp_path / run / "logs/continuous/episodes.csv")
        goal, sink = sum(int(e["success"]) for e in episodes), sum(int(e["sink"]) for e in episodes)
        assert line.split(" | ")[-1] == f"{goal}/{len(episodes)} ({100 * sink / len(episodes):.0f}% sink) |"
        assert line.split(" | ")[1] == str(int(episodes[-1]["step"]))

    # `analyze support`: each member's greedy episodes at the newest checkpoint are the last logged evaluation's.
    assert main(["analyze", "support", "runs/tiny-dqn-shaped/seed0", "runs/tiny-dqn/seed0", "--episodes", "2"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("| run | step | member | greedy success | visited states with < 10 replay rows near")
    for line, (run, member, column) in zip(table[2:5], (
            ("tiny-dqn-shaped/seed0", "active", "active_success_rate"), ("tiny-dqn-shaped/seed0", "passive", "success_rate"),
            ("tiny-dqn/seed0", "single", "success_rate"))):
        cells = line.split(" | ")
        last = read_csv(tmp_path / f"runs/{run}/logs/continuous/evaluation.csv")[-1]
        assert cells[:3] == [f"| {run}", "1500", member]
        assert cells[3] == f"{last[column]:.2f} (2 episodes)"
    assert main(["analyze", "support", "runs/tiny-dqn/seed0", "--step", "7"]) == 2
    assert "--step: no checkpoint of step 7" in capsys.readouterr().err
    assert main(["analyze", "support", "runs/tiny-grid/seed0"]) == 2
    assert "its bottom level is grid_rooms, not a deep level" in capsys.readouterr().err

    # A run still training: `plot` of the figure refuses (naming the command), `plot --in-progress` draws it too.
    (tmp_path / "runs/tiny-dqn/seed1/finished.json").unlink()
    assert main(["plot", "fig6-reference", "--outputs", "runs"]) == 2
    assert "not finished: run `python -m multinav reproduce <figure>`" in capsys.readouterr().err
    assert main(["plot", "fig6-reference", "--outputs", "runs", "--in-progress"]) == 0
    progress = (figures / "fig6-reference-progress-table.csv").read_text().splitlines()
    assert [line.split(",")[:4] for line in progress[1:]] == [  # shaped: shifted by the grid's 3000 steps
        ["tiny-dqn-shaped", "active", "2", "4500"], ["tiny-dqn-shaped", "passive", "2", "4500"],
        ["tiny-dqn-tandem", "active", "1", "1500"], ["tiny-dqn-tandem", "passive", "1", "1500"],
        ["tiny-dqn", "single", "2", "1500"]]
    # Training successes compared at the level step every run got to (the unfinished seed's last episode).
    header = progress[0].split(",")
    arms = {"tiny-dqn-shaped": 2, "tiny-dqn-tandem": 1, "tiny-dqn": 2}  # seeds
    common = min(read_csv(tmp_path / f"runs/{name}/seed{seed}/logs/continuous/episodes.csv")[-1]["step"]
                 for name, seeds in arms.items() for seed in range(seeds))
    for line, name in zip(progress[1:], ("tiny-dqn-shaped", "tiny-dqn-shaped", "tiny-dqn-tandem", "tiny-dqn-tandem",
                                         "tiny-dqn")):
        row = dict(zip(header, line.split(",")))
        assert int(row["common_step"]) == common
        assert row["training_goal_by_common_step"] == " ".join(
            str(sum(int(e["success"]) for e in read_csv(tmp_path / f"runs/{name}/seed{seed}/logs/continuous/"
                                                               "episodes.csv") if e["step"] <= common))
            for seed in range(arms[name]))
    assert (figures / "fig6-reference-progress.png").is_file()
    # The same arms from their output directories: the same figure and table, under the --together name.
    assert main(["plot", "runs/tiny-dqn-shaped", "runs/tiny-dqn-tandem", "runs/tiny-dqn", "--deep", "--together",
                 "arms", "--in-progress", "--out", "runs/figures"]) == 0
    assert (figures / "arms-progress-table.csv").read_text() == "\n".join(progress) + "\n"
    assert (figures / "arms-progress.png").is_file()
    assert main(["plot", "runs/tiny-dqn-shaped", "runs/tiny-dqn", "--deep", "--out", "runs/figures"]) == 2
    assert "runs/tiny-dqn/seed1: not finished (--in-progress draws it as it is)" in capsys.readouterr().err
    assert main(["plot", "runs/tiny-dqn-shaped", "runs/tiny-grid", "--deep", "--in-progress"]) == 2
    assert "runs/tiny-grid: not an output directory of a deep level's runs (--deep)" in capsys.readouterr().err
    assert main(["plot", "fig2a", "--in-progress"]) == 2
    assert "--in-progress: only for a deep-level figure" in capsys.readouterr().err


def test_late_success_is_the_mean_of_the_last_evaluations_after_step_0():
    from multinav.deep_plots import LATE_EVALUATIONS, DeepRun, late_success

    # Step 0, then LATE_EVALUATIONS + 5 evaluations: the first 5 (all successes) fall out of the window, which
    # holds 3 successes then failures, and the last one fails (what a final checkpoint alone would report).
    success = [1.0] * 5 + [1.0, 1.0, 1.0] + [0.0] * (LATE_EVALUATIONS - 3)
    rows = [{"step": 0.0, "success_rate": 1.0, "active_success_rate": 0.0}] + [
        {"step": 500.0 * (i + 1), "success_rate": s, "active_success_rate": 1.0} for i, s in enumerate(success)]
    run = DeepRun(seed=0, evaluation=rows, episodes=[], final=[], offset=0)
    assert late_success(run, "success_rate") == 3 / LATE_EVALUATIONS
    assert late_success(run, "active_success_rate") == 1.0
    assert np.isnan(late_success(DeepRun(0, rows[:1], [], [], 0), "success_rate"))  # nothing after step 0


def test_replay_support_counts_rows_of_the_same_automaton_state_within_the_radius():
    from multinav.analysis import SUPPORT_RADIUS, replay_support

    r = SUPPORT_RADIUS
    states = np.array([[2.0, 4.0], [2.0 + 0.99 * r, 4.0], [2.0, 4.0 + r], [2.0, 4.0], [5.0, 5.0]])
    automaton = np.array([0, 0, 0, 1, 0])
    # (2, 4) in q0: itself and the row 0.99 r away; the row exactly r away is outside; the q1 row does not count.
    route = np.array([[2.0, 4.0], [2.0, 4.0], [9.0, 9.0]])
    assert replay_support(route, np.array([0, 1, 0]), states, automaton).tolist() == [2, 1, 0]


def test_episode_windows_count_each_episode_in_the_window_of_the_step_it_ended_at():
    from multinav.analysis import episode_windows

    episodes = [{"step": 100, "success": 0, "sink": 1}, {"step": 101, "success": 1, "sink": 0},
                {"step": 200, "success": 1, "sink": 0}, {"step": 450, "success": 0, "sink": 0}]
    # (0, 100]: 1 episode (sink); (100, 200]: 2, both goals; (200, 300] and (300, 400] empty; (400, 500]: 1.
    assert episode_windows(episodes, 100) == {0: (1, 0, 1), 1: (2, 2, 0), 4: (1, 0, 0)}
    assert episode_windows(episodes, 1000) == {0: (4, 2, 1)}


def test_every_ablation_derives_from_the_figure_it_is_drawn_against():
    # An ablation figure draws its base figure's arms beside it (figures.COMPARED): an ablation of the other
    # replay ratio put in its folder would be compared with the wrong arms.
    from multinav.figures import COMPARED, DEEP_FIGURES

    root = Path(__file__).resolve().parents[1] / "experiments"
    assert set(COMPARED) | set(COMPARED.values()) <= set(DEEP_FIGURES)
    for figure, base_figure in COMPARED.items():
        files = sorted((root / figure).glob("*.yaml"))
        assert files, figure
        for path in files:
            base = (path.parent / yaml.safe_load(path.read_text())["base"]).resolve()
            assert base.parent == root / base_figure and base.is_file(), (path.name, base)
