"""Figures and tables from synthetic run outputs with known means, thresholds, gaps and areas."""

import argparse

import numpy as np
import pytest
import yaml

from multinav.config import ConfigError
from multinav.evaluation import TABULAR_COLUMNS
from multinav.plots import add_plot_arguments, band, load_curve, plot_command, summarize

STEPS = np.arange(0, 10001, 1000)  # 11 evaluations
OPTIMAL = 10.0


def write_run(experiment_dir, seed, exact, length, returns=(0.0,), levels=("abstract", "grid"),
              steps=STEPS, columns=TABULAR_COLUMNS):
    """A run as multinav writes it: run.yaml and the bottom level's evaluation.csv and episodes.csv."""
    run = experiment_dir / f"seed{seed}"
    logs = run / "logs" / levels[-1]
    logs.mkdir(parents=True)
    (run / "run.yaml").write_text(yaml.safe_dump({"name": experiment_dir.name,
                                                  "levels": [{"name": name} for name in levels]}))
    lines = [",".join(columns)]
    for i, step in enumerate(steps):
        row = {"step": step, "total_step": step, "length_mean": length[i], "length_std": 0.0,
               "success_rate": 1.0, "return_mean": 0.5, "exact_length": exact[i], "optimal_length": OPTIMAL,
               "exact_value": 0.5, "optimal_value": 0.6}
        lines.append(",".join(str(row[c]) for c in columns))
    (logs / "evaluation.csv").write_text("\n".join(lines) + "\n")
    episodes = ["episode,length,return_active,return_passive"] + [f"{i},5,{r},{r}" for i, r in enumerate(returns)]
    (logs / "episodes.csv").write_text("\n".join(episodes) + "\n")


def drop_at(step, high=20.0):
    """Exact length `high` before `step`, the optimum from `step` on."""
    return np.where(STEPS < step, high, OPTIMAL)


@pytest.fixture
def three_seeds(tmp_path):
    # Seed 0 reaches the optimum at 3000, seed 1 at 5000, seed 2 stays 20% above it. Greedy lengths 10, 20, 30.
    # Gap areas (trapezoid): 2·1000 + 500 = 2500; 4·1000 + 500 = 4500; 0.2·10000 = 2000 → mean 3000.
    exp = tmp_path / "outputs" / "exp-a"
    for seed, exact in enumerate([drop_at(3000), drop_at(5000), np.full(len(STEPS), 12.0)]):
        write_run(exp, seed, exact, np.full(len(STEPS), 10.0 * (seed + 1)), returns=[seed, seed + 1, 7, 8][:3 + seed])
    return exp


def test_table_numbers(three_seeds):
    row = summarize(load_curve("exp-a", three_seeds, "t"), tolerance=0.05)
    assert row["reached"] == 2 and row["seeds"] == 3
    assert row["steps_median"] == 4000 and row["steps_q25"] == 3500 and row["steps_q75"] == 4500
    assert row["final_gap_percent"] == pytest.approx(20 / 3)
    assert row["gap_area"] == pytest.approx(3000)
    # A wider tolerance counts seed 2 as converged from the start.
    assert summarize(load_curve("exp-a", three_seeds, "t"), tolerance=0.25)["steps_median"] == 3000


def test_curve_means_and_std_band(three_seeds):
    curve = load_curve("exp-a", three_seeds, "t")
    assert np.array_equal(curve.steps, STEPS)
    mean, low, high = band(curve.length, "std")
    assert np.allclose(mean, 20.0)
    assert np.allclose(high - mean, np.sqrt(200 / 3)) and np.allclose(mean - low, high - mean)


def test_bootstrap_ci_contains_the_mean_and_is_deterministic():
    values = np.random.default_rng(3).normal(size=(10, 50)) + np.linspace(0, 5, 50)
    mean, low, high = band(values, "bootstrap")
    assert np.all(low <= mean) and np.all(mean <= high) and np.all(low < high)
    again = band(values, "bootstrap")
    assert np.array_equal(low, again[1]) and np.array_equal(high, again[2])
    # Narrower than the spread of single seeds: it is a CI of the mean.
    assert np.all(high - low < 2 * values.std(axis=0))


def test_experiment_dir_writes_figure_and_tables(three_seeds, tmp_path, capsys):
    out = tmp_path / "figs"
    assert plot_command([str(three_seeds)], str(out), "bootstrap") == 0
    assert (out / "exp-a.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "exp-a.pdf").read_bytes()[:4] == b"%PDF"
    table = (out / "exp-a-table.csv").read_text().splitlines()
    assert table[0] == "curve,seeds,reached,steps_median,steps_q25,steps_q75,final_gap_percent,gap_area,criterion"
    assert table[1].startswith("exp-a,3,2,4000.0,3500.0,4500.0,6.66")
    markdown = (out / "exp-a-table.md").read_text()
    assert "| exp-a | 4000 [3500, 4500] | 2/3 seeds | 6.67% | 3000 |" in markdown
    assert markdown in capsys.readouterr().out


def figure(tmp_path, monkeypatch, name, experiments):
    """experiments/<name>/*.yaml in a working directory of its own."""
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "experiments" / name
    folder.mkdir(parents=True)
    for experiment in experiments:
        (folder / f"{experiment}.yaml").write_text(f"name: {experiment}\nlevels: []\n")


def test_figure_target_one_curve_per_yaml_and_default_out(three_seeds, tmp_path, monkeypatch):
    write_run(tmp_path / "outputs" / "exp-b", 0, drop_at(1000), np.full(len(STEPS), 12.0))
    figure(tmp_path, monkeypatch, "fig2a", ["exp-a", "exp-b"])
    assert plot_command(["fig2a"], None, outputs_root="outputs") == 0
    out = tmp_path / "outputs" / "figures"
    assert (out / "fig2a.png").is_file() and (out / "fig2a.pdf").is_file()
    rows = (out / "fig2a-table.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["exp-a", "exp-b"]
    assert rows[2].startswith("exp-b,1,1,1000.0,1000.0,1000.0,0.0,500.0")


def test_fig3_returns_over_the_episodes_common_to_all_seeds(three_seeds, tmp_path, monkeypatch):
    # Seeds logged 3, 4 and 4 episodes: the panel uses the first 3, mean [1, 2, 7].
    curve = load_curve("exp-a", three_seeds, "fig3", with_returns=True)
    assert curve.returns.shape == (3, 3)
    assert np.allclose(band(curve.returns, "std")[0], [1.0, 2.0, 7.0])
    figure(tmp_path, monkeypatch, "fig3", ["exp-a"])
    assert plot_command(["fig3"], "figs", outputs_root="outputs") == 0
    assert (tmp_path / "figs" / "fig3.png").is_file() and (tmp_path / "figs" / "fig3.pdf").is_file()


def test_bottom_level_is_the_last_of_run_yaml(tmp_path):
    exp = tmp_path / "exp-c"
    write_run(exp, 0, drop_at(2000), np.full(len(STEPS), 11.0), levels=("abstract", "grid", "continuous"))
    assert summarize(load_curve("exp-c", exp, "t"), 0.05)["steps_median"] == 2000


def bad_inputs(tmp_path, monkeypatch):
    good = tmp_path / "outputs" / "good"
    write_run(good, 0, drop_at(2000), np.full(len(STEPS), 11.0))
    (tmp_path / "outputs" / "empty").mkdir()
    write_run(tmp_path / "outputs" / "nocol", 0, drop_at(2000), np.full(len(STEPS), 11.0),
              columns=[c for c in TABULAR_COLUMNS if c != "exact_length"])
    misaligned = tmp_path / "outputs" / "misaligned"
    write_run(misaligned, 0, drop_at(2000), np.full(len(STEPS), 11.0))
    write_run(misaligned, 1, drop_at(2000), np.full(len(STEPS), 11.0), steps=STEPS + 500)
    norecord = tmp_path / "outputs" / "norecord"
    write_run(norecord, 0, drop_at(2000), np.full(len(STEPS), 11.0))
    (norecord / "seed0" / "run.yaml").unlink()
    figure(tmp_path, monkeypatch, "fig4", ["good", "untrained"])
    return {
        "fig9": "neither a figure",
        "outputs/missing": "neither a figure",
        "outputs/empty": "has no runs",
        "outputs/nocol": "lacks the column(s) exact_length",
        "outputs/misaligned": "different total_step grids",
        "outputs/norecord": "run.yaml: no such file",
        "fig4": "untrained: no such directory",
    }


@pytest.mark.parametrize("target", ["fig9", "outputs/missing", "outputs/empty", "outputs/nocol",
                                    "outputs/misaligned", "outputs/norecord", "fig4"])
def test_bad_input_names_the_target_and_writes_nothing(tmp_path, monkeypatch, target):
    expected = bad_inputs(tmp_path, monkeypatch)[target]
    with pytest.raises(ConfigError) as err:
        plot_command(["outputs/good", target], "figs", outputs_root="outputs")
    assert err.value.where == target and expected in err.value.what
    assert not (tmp_path / "figs").exists()


def test_bad_options():
    with pytest.raises(ConfigError) as err:
        plot_command(["fig2a"], None, ci="sem")
    assert err.value.where == "--ci"
    with pytest.raises(ConfigError) as err:
        plot_command(["fig2a"], None, tolerance=-0.1)
    assert err.value.where == "--tolerance"


def test_parser_arguments():
    parser = argparse.ArgumentParser()
    add_plot_arguments(parser)
    args = parser.parse_args(["fig2a", "outputs/x", "--ci", "bootstrap", "--tolerance", "0.1"])
    assert args.targets == ["fig2a", "outputs/x"] and args.ci == "bootstrap" and args.tolerance == 0.1
    assert args.out is None and args.outputs == "outputs"


def test_curves_without_a_known_model_use_the_success_criterion(tmp_path, capsys):
    """Deep-level outputs (no exact columns): converged once greedy success ≥ 95%; no gap columns; and
    --together draws several experiments in one figure."""
    deep_columns = [c for c in TABULAR_COLUMNS if c not in ("exact_length", "optimal_length", "exact_value",
                                                            "optimal_value")]
    shaped, plain = tmp_path / "outputs" / "dqn-shaped", tmp_path / "outputs" / "dqn"
    for seed in range(2):
        write_run(shaped, seed, drop_at(0), np.full(len(STEPS), 50.0), columns=deep_columns)
        write_run(plain, seed, drop_at(0), np.full(len(STEPS), 200.0), columns=deep_columns)
    # write_run logs success 1.0 everywhere: the shaped seeds "converge" at the first evaluation.
    row = summarize(load_curve("dqn-shaped", shaped, "t"), 0.05)
    assert row["steps_median"] == 0 and row["reached"] == 2 and row["gap_area"] is None
    assert row["criterion"] == "success >= 0.95"
    out = tmp_path / "figs"
    assert plot_command([str(shaped), str(plain)], str(out), together="fig6") == 0
    markdown = (out / "fig6-table.md").read_text()
    assert "| dqn-shaped | 0 [0, 0] (success ≥ 95%) | 2/2 seeds | - | - |" in markdown
    assert (out / "fig6.png").exists() and not (out / "dqn.png").exists()
