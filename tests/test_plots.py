"""Figures and tables from synthetic run outputs with known means, thresholds, gaps and areas."""

import argparse
from pathlib import Path

import numpy as np
import pytest
import yaml

from multinav.config import ConfigError
from multinav.evaluation import TABULAR_COLUMNS
from multinav.experiment import load_experiment
from multinav.plot_command import add_plot_arguments, plot_command
from multinav.plots import Source, band, length_bounds, load_curve, method_name, summarize, y_label
from multinav.run_store import provenance, write_run_record

STEPS = np.arange(0, 10001, 1000)  # 11 evaluations
OPTIMAL = 10.0
REPO = Path(__file__).resolve().parent.parent
DEEP_COLUMNS = [c for c in TABULAR_COLUMNS if c not in ("exact_length", "optimal_length", "exact_value",
                                                        "optimal_value")]


def level(name, kind="q_learning", shaping=None, episodes=10, time_limit=50, **env):
    return {"name": name, "env": {"time_limit": time_limit, **env}, "algorithm": {"kind": kind, "epsilon1": 0.005},
            "shaping": shaping, "evaluation": {"episodes": episodes}}


def write_run(experiment_dir, seed, exact, length, returns=(0.0,), levels=(level("grid"),), steps=STEPS,
              columns=TABULAR_COLUMNS, success=1.0, shift=0):
    """A finished run as multinav writes it: run.yaml, finished.json and the bottom level's evaluation.csv and
    episodes.csv (evaluated at `steps` of its own, i.e. total_step = step + shift)."""
    run = experiment_dir / f"seed{seed}"
    logs = run / "logs" / levels[-1]["name"]
    logs.mkdir(parents=True)
    (run / "run.yaml").write_text(yaml.safe_dump({"name": experiment_dir.name, "levels": list(levels)}))
    (run / "finished.json").write_text("{}")
    lines = [",".join(columns)]
    for i, step in enumerate(steps):
        row = {"step": step - shift, "total_step": step, "length_mean": length[i], "length_std": 0.0,
               "success_rate": np.broadcast_to(success, len(steps))[i], "return_mean": 0.5, "exact_length": exact[i],
               "optimal_length": OPTIMAL, "exact_value": 0.5, "optimal_value": 0.6}
        lines.append(",".join(str(row[c]) for c in columns))
    (logs / "evaluation.csv").write_text("\n".join(lines) + "\n")
    episodes = ["episode,length,return_active,return_passive"] + [f"{i},5,{r},{r}" for i, r in enumerate(returns)]
    (logs / "episodes.csv").write_text("\n".join(episodes) + "\n")


def drop_at(step, high=20.0):
    """Exact length `high` before `step`, the optimum from `step` on."""
    return np.where(STEPS < step, high, OPTIMAL)


def curve_of(directory, target="t", **kwargs):
    return load_curve(Source(directory.name, directory), target, **kwargs)


@pytest.fixture
def three_seeds(tmp_path):
    # Seed 0 reaches the optimum at 3000, seed 1 at 5000, seed 2 stays 20% above it. Greedy lengths 10, 20, 30.
    # Gap areas (trapezoid): 2·1000 + 500 = 2500; 4·1000 + 500 = 4500; 0.2·10000 = 2000 → mean 3000.
    exp = tmp_path / "outputs" / "exp-a"
    for seed, exact in enumerate([drop_at(3000), drop_at(5000), np.full(len(STEPS), 12.0)]):
        write_run(exp, seed, exact, np.full(len(STEPS), 10.0 * (seed + 1)), returns=[seed, seed + 1, 7, 8][:3 + seed])
    return exp


def test_table_numbers(three_seeds):
    row = summarize(curve_of(three_seeds), tolerance=0.05)
    assert row["seeds"] == 3 and row["method"] == "Q-learning"
    assert row["first_seeds"] == 2 and row["stays_seeds"] == 2
    assert row["first_median"] == 4000 and row["first_q25"] == 3500 and row["first_q75"] == 4500
    assert row["final_gap_percent"] == pytest.approx(20 / 3)
    assert row["gap_area"] == pytest.approx(3000)
    # A wider tolerance counts seed 2 as converged from the start.
    assert summarize(curve_of(three_seeds), tolerance=0.25)["first_median"] == 3000


def test_first_within_versus_stays_within(tmp_path):
    """A seed that touches the optimum early, leaves it and comes back counts its first hit in "first within" and
    its return in "stays within from"; a seed that ends outside counts in the first only."""
    exp = tmp_path / "exp-osc"
    oscillating = np.where((STEPS == 2000) | (STEPS >= 7000), OPTIMAL, 20.0)  # in at 2000, out 3000..6000, in from 7000
    ends_outside = np.where((STEPS >= 1000) & (STEPS < 9000), OPTIMAL, 20.0)  # in 1000..8000, out at 9000 and 10000
    always = np.full(len(STEPS), OPTIMAL)
    for seed, exact in enumerate([oscillating, ends_outside, always]):
        write_run(exp, seed, exact, exact)
    row = summarize(curve_of(exp), 0.05)
    assert (row["first_seeds"], row["first_q25"], row["first_median"], row["first_q75"]) == (3, 500, 1000, 1500)
    assert (row["stays_seeds"], row["stays_q25"], row["stays_median"], row["stays_q75"]) == (2, 1750, 3500, 5250)


def test_curve_means_and_std_band_clipped_to_possible_lengths(three_seeds):
    curve = curve_of(three_seeds)
    assert np.array_equal(curve.steps, STEPS) and curve.time_limit == 50 and curve.episodes == 10
    mean, low, high = band(curve.length, "std")
    assert np.allclose(mean, 20.0)
    assert np.allclose(high - mean, np.sqrt(200 / 3)) and np.allclose(mean - low, high - mean)
    # Lengths 10, 20, 30 against [optimum 10, limit 22]: the upper side is cut at the episode limit.
    assert length_bounds(curve) == (OPTIMAL, 50.0)
    mean, low, high = band(curve.length, "std", (OPTIMAL, 22.0))
    assert np.allclose(low, 20.0 - np.sqrt(200 / 3)) and np.allclose(high, 22.0)
    # A mean below the optimum (by chance, over few episodes) stays inside its own band.
    mean, low, high = band(np.array([[9.0], [9.4]]), "std", (OPTIMAL, 50.0))
    assert low[0] == pytest.approx(9.2) and high[0] == pytest.approx(9.4)


def test_bootstrap_ci_contains_the_mean_and_is_deterministic():
    values = np.random.default_rng(3).normal(size=(10, 50)) + np.linspace(0, 5, 50)
    mean, low, high = band(values, "bootstrap")
    assert np.all(low <= mean) and np.all(mean <= high) and np.all(low < high)
    again = band(values, "bootstrap")
    assert np.array_equal(low, again[1]) and np.array_equal(high, again[2])
    # Narrower than the spread of single seeds (it is a CI of the mean) and within the seeds' values.
    assert np.all(high - low < 2 * values.std(axis=0))
    assert np.all(low >= values.min(axis=0)) and np.all(high <= values.max(axis=0))


def test_method_names_in_the_papers_words():
    abstract = level("abstract", add_edges=[["p", "G"], ["b", "p"]])
    assert method_name([level("grid")]) == "Q-learning"
    assert method_name([level("grid", kind="delayed_q")]) == "Delayed Q-learning (ε1 = 0.005)"
    assert method_name([level("abstract"), level("grid", shaping={"from": "abstract"})]) == "Q-learning + RS (ours)"
    assert method_name([level("abstract"), level("grid", shaping={"from": "abstract", "return_invariant": True})]) \
        == "Q-learning + return-invariant RS"
    assert method_name([abstract, level("grid", shaping={"from": "abstract"})]) \
        == "Q-learning + RS (ours), abstraction + p–G, b–p"
    assert method_name([level("continuous", kind="dqn")]) == "Dueling DQN"


def test_legend_names_seeds_and_shift_only_of_shifted_curves(tmp_path):
    plain, shaped = tmp_path / "rooms8-q", tmp_path / "rooms8-shaped"
    hierarchy = (level("abstract"), level("grid", shaping={"from": "abstract"}, episodes=20))
    for seed in range(2):
        write_run(plain, seed, drop_at(3000), drop_at(3000))
        write_run(shaped, seed, drop_at(3000), drop_at(3000), levels=hierarchy, shift=1000)
    write_run(shaped, 2, drop_at(3000), drop_at(3000), levels=hierarchy, shift=1000)
    plain_curve, shaped_curve = curve_of(plain), curve_of(shaped)
    assert plain_curve.label() == "Q-learning — rooms8-q, 2 seeds"
    assert shaped_curve.label() == "Q-learning + RS (ours) — rooms8-shaped, 3 seeds, shifted by the upper levels' " \
        "1000 steps"
    assert shaped_curve.label(over_steps=False) == "Q-learning + RS (ours) — rooms8-shaped, 3 seeds"  # Fig. 3's panel
    assert y_label([plain_curve]) == "episode length, greedy\n(mean of 10 episodes per evaluation)"
    assert y_label([plain_curve, shaped_curve]) == "episode length, greedy\n(mean of 10 or 20 episodes per evaluation)"


def test_experiment_dir_writes_figure_and_tables(three_seeds, tmp_path, capsys):
    out = tmp_path / "figs"
    assert plot_command([str(three_seeds)], str(out), "bootstrap") == 0
    assert (out / "exp-a.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "exp-a.pdf").read_bytes()[:4] == b"%PDF"
    table = (out / "exp-a-table.csv").read_text().splitlines()
    assert table[0] == ("curve,method,seeds,first_seeds,first_median,first_q25,first_q75,stays_seeds,stays_median,"
                        "stays_q25,stays_q75,final_gap_percent,gap_area,criterion")
    assert table[1].startswith("exp-a,Q-learning,3,2,4000.0,3500.0,4500.0,2,4000.0,3500.0,4500.0,6.66")
    markdown = (out / "exp-a-table.md").read_text()
    assert "| curve | method | first within 5% of the optimum: median [IQR], seeds | stays within 5% from: median " \
           "[IQR], seeds |" in markdown
    assert "| exp-a | Q-learning | 4000 [3500, 4500], 2/3 seeds | 4000 [3500, 4500], 2/3 seeds | 6.67% | 3000 |" \
        in markdown
    assert markdown in capsys.readouterr().out


def test_two_directories_overlay_in_one_figure(three_seeds, tmp_path):
    other = tmp_path / "outputs" / "exp-b"
    write_run(other, 0, drop_at(1000), np.full(len(STEPS), 12.0))
    out = tmp_path / "figs"
    assert plot_command([str(three_seeds), str(other)], str(out)) == 0
    assert sorted(p.name for p in out.iterdir()) == ["exp-a_vs_exp-b-table.csv", "exp-a_vs_exp-b-table.md",
                                                     "exp-a_vs_exp-b.pdf", "exp-a_vs_exp-b.png"]
    rows = (out / "exp-a_vs_exp-b-table.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["exp-a", "exp-b"]


def figure(tmp_path, monkeypatch, name, experiments, runs=1):
    """experiments/<name>/*.yaml (4-rooms Q-learning under other names) in a working directory of its own; the
    synthetic runs already under outputs/ get the run records of those experiments (a figure's runs are checked to
    have been made by its experiments' configs)."""
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "experiments" / name
    folder.mkdir(parents=True)
    raw = yaml.safe_load((REPO / "experiments/fig2a/rooms4-q.yaml").read_text())
    for experiment in experiments:
        path = folder / f"{experiment}.yaml"
        path.write_text(yaml.safe_dump({**raw, "name": experiment, "runs": runs}))
        exp = load_experiment(str(path), out="outputs")
        for seed in exp.run_seeds:
            if exp.run_dir(seed).is_dir():
                write_run_record(exp, seed, provenance())


def test_figure_target_one_curve_per_yaml_and_default_out(three_seeds, tmp_path, monkeypatch):
    write_run(tmp_path / "outputs" / "exp-b", 0, drop_at(1000), np.full(len(STEPS), 12.0))
    write_run(tmp_path / "outputs" / "exp-b", 1, drop_at(1000), np.full(len(STEPS), 12.0))
    write_run(tmp_path / "outputs" / "exp-b", 7, drop_at(9000), np.full(len(STEPS), 12.0))  # not in the yaml's seeds
    figure(tmp_path, monkeypatch, "fig2a", ["exp-a", "exp-b"], runs=2)
    assert plot_command(["fig2a"], None, outputs_root="outputs") == 0
    out = tmp_path / "outputs" / "figures"
    assert (out / "fig2a.png").is_file() and (out / "fig2a.pdf").is_file()
    rows = (out / "fig2a-table.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["exp-a", "exp-b"]
    assert rows[1].startswith("exp-a,Q-learning,2,2,4000.0,3500.0,4500.0")  # seeds 0 and 1 of exp-a only
    assert rows[2].startswith("exp-b,Q-learning,2,2,1000.0,1000.0,1000.0,2,1000.0,1000.0,1000.0,0.0,500.0")


def test_figure_with_missing_runs_names_them_and_the_command(three_seeds, tmp_path, monkeypatch):
    write_run(tmp_path / "outputs" / "exp-b", 0, drop_at(1000), np.full(len(STEPS), 12.0))
    figure(tmp_path, monkeypatch, "fig2b", ["exp-a", "exp-b", "exp-c"], runs=3)
    (three_seeds / "seed2" / "finished.json").unlink()  # a run still training
    for outputs, command in (("outputs", "`python -m multinav reproduce fig2b` trains"),
                             ("elsewhere", "`python -m multinav reproduce fig2b --out elsewhere` trains")):
        with pytest.raises(ConfigError) as err:
            plot_command(["fig2b"], "figs", outputs_root=outputs)
        assert err.value.where == "fig2b" and command in err.value.what
    assert "outputs/exp-a (seed 2 of experiments/fig2b/exp-a.yaml); outputs/exp-b (2 seeds 1..2 of " \
           "experiments/fig2b/exp-b.yaml); outputs/exp-c (3 seeds 0..2 of experiments/fig2b/exp-c.yaml)" \
           in str(plot_command_error(["fig2b"]))
    assert not (tmp_path / "figs").exists()


def plot_command_error(targets):
    with pytest.raises(ConfigError) as err:
        plot_command(targets, "figs", outputs_root="outputs")
    return err.value


def test_fig3_returns_over_the_episodes_common_to_all_seeds(three_seeds, tmp_path, monkeypatch):
    # Seeds logged 3, 4 and 4 episodes: the panel uses the first 3, mean [1, 2, 7].
    curve = curve_of(three_seeds, "fig3", with_returns=True)
    assert curve.returns.shape == (3, 3)
    assert np.allclose(band(curve.returns, "std")[0], [1.0, 2.0, 7.0])
    figure(tmp_path, monkeypatch, "fig3", ["exp-a"], runs=3)
    assert plot_command(["fig3"], "figs", outputs_root="outputs") == 0
    assert (tmp_path / "figs" / "fig3.png").is_file() and (tmp_path / "figs" / "fig3.pdf").is_file()


def test_bottom_level_is_the_last_of_run_yaml(tmp_path):
    exp = tmp_path / "exp-c"
    write_run(exp, 0, drop_at(2000), np.full(len(STEPS), 11.0),
              levels=(level("abstract"), level("grid"), level("continuous")))
    assert summarize(curve_of(exp), 0.05)["first_median"] == 2000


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
    nolimit = tmp_path / "outputs" / "nolimit"
    write_run(nolimit, 0, drop_at(2000), np.full(len(STEPS), 11.0), levels=({"name": "grid", "env": {}},))
    figure(tmp_path, monkeypatch, "fig4", ["good", "untrained"])
    return {
        "fig9": "neither a figure (fig2a, fig2b, fig3, fig4, fig6, fig6-reference,",  # the deep ones too
        "outputs/missing": "neither a figure",
        "outputs/empty": "has no runs",
        "outputs/nocol": "lacks the column(s) exact_length",
        "outputs/misaligned": "different total_step grids",
        "outputs/norecord": "run.yaml: no such file",
        "outputs/nolimit": "has no evaluation.episodes or env.time_limit",
        "fig4": "outputs/untrained (seed 0 of experiments/fig4/untrained.yaml)",
    }


@pytest.mark.parametrize("target", ["fig9", "outputs/missing", "outputs/empty", "outputs/nocol",
                                    "outputs/misaligned", "outputs/norecord", "outputs/nolimit", "fig4"])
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
    args = parser.parse_args(["fig2a", "outputs/x", "--ci", "std", "--tolerance", "0.1"])
    assert args.targets == ["fig2a", "outputs/x"] and args.ci == "std" and args.tolerance == 0.1
    args = parser.parse_args(["fig2a"])
    assert args.out is None and args.outputs == "outputs" and args.ci == "bootstrap"


def test_curves_without_a_known_model_use_the_success_criterion(tmp_path, capsys):
    """Deep-level outputs (no exact columns): converged once greedy success ≥ 95%; no gap columns; and
    --together draws several experiments in one figure."""
    shaped, plain = tmp_path / "outputs" / "dqn-shaped", tmp_path / "outputs" / "dqn"
    deep = (level("continuous", kind="dqn", episodes=2, time_limit=200),)
    rising = np.where(STEPS >= 4000, 1.0, 0.0)
    for seed in range(2):
        write_run(shaped, seed, drop_at(0), np.full(len(STEPS), 50.0), levels=deep, columns=DEEP_COLUMNS,
                  success=rising)
        write_run(plain, seed, drop_at(0), np.full(len(STEPS), 200.0), levels=deep, columns=DEEP_COLUMNS,
                  success=0.0)
    row = summarize(curve_of(shaped), 0.05)
    assert row["first_median"] == 4000 and row["first_seeds"] == 2 and row["stays_median"] == 4000
    assert row["gap_area"] is None and row["criterion"] == "success >= 0.95"
    # The std band of a deep curve: lengths between 1 step and the episode limit.
    assert length_bounds(curve_of(plain)) == (1.0, 200.0)
    out = tmp_path / "figs"
    assert plot_command([str(shaped), str(plain)], str(out), together="fig6") == 0
    markdown = (out / "fig6-table.md").read_text()
    assert "first with greedy success ≥ 95%: median [IQR], seeds | greedy success stays ≥ 95% from" in markdown
    assert "| dqn-shaped | Dueling DQN | 4000 [4000, 4000], 2/2 seeds | 4000 [4000, 4000], 2/2 seeds | - | - |" \
        in markdown
    assert "| dqn | Dueling DQN | never, 0/2 seeds | never, 0/2 seeds | - | - |" in markdown
    assert (out / "fig6.png").exists() and not (out / "dqn.png").exists()
