"""The whole potential: exploring starts, V̂* from the empirical model of a level's own transitions,
``shaping.fill_unvisited``, and the measures of how close a handed-down potential is to V* (``analyze potential``)."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from multinav.__main__ import main
from multinav.config import EnvConfig, TaskConfig
from multinav.envs.factory import make_env
from multinav.envs.model import TabularModel
from multinav.evaluation import read_csv
from multinav.experiment import load_experiment
from multinav.hierarchy import TrainedLevel, filled_upper, load_finished_level
from multinav.potential_quality import potential_quality, shaping_terms
from multinav.run_store import run_one
from multinav.tabular.common import exploring_start_distribution
from multinav.tabular.value_iteration import value_iteration
from multinav.tabular.q_learning import QLearning, QLearningConfig, empirical_model

OFFICE_GRID = EnvConfig(kind="grid_rooms", map="office", start=[9, 1], fail_p=0.04, time_limit=70)
CORRIDOR = "#######\n#aaaab#\n#######"


def office_grid():
    return make_env(OFFICE_GRID, TaskConfig(kind="office"))


def live_states(env) -> np.ndarray:
    """The states an exploring start may draw, written out apart from the code under test: reachable by a
    breadth-first search over non-terminal outcomes of positive probability, automaton state not the sink."""
    m, dfa = env.model, env.task.dfa
    seen, frontier = set(np.flatnonzero(m.start > 0)), list(np.flatnonzero(m.start > 0))
    while frontier:
        s = frontier.pop()
        for a in range(m.n_actions):
            for o in range(m.next_state.shape[2]):
                nxt = int(m.next_state[s, a, o])
                if m.prob[s, a, o] > 0 and not m.terminal[s, a, o] and nxt not in seen:
                    seen.add(nxt)
                    frontier.append(nxt)
    live = np.zeros(m.n_states, dtype=bool)
    live[[s for s in seen if s % dfa.n_states != dfa.sink]] = True
    return live


def test_exploring_starts_are_uniform_over_the_reachable_states_outside_the_sink():
    env = office_grid()
    start = exploring_start_distribution(env)
    live = live_states(env)
    dfa = env.task.dfa
    q = np.arange(env.model.n_states) % dfa.n_states
    assert live.sum() < env.model.n_states  # some states are unreachable, or in the sink
    assert (env.model.reachable & (q == dfa.sink)).any()  # the sink is reachable: excluding it matters
    assert np.array_equal(start > 0, live)
    assert np.allclose(start[live], 1 / live.sum()) and start.sum() == pytest.approx(1.0)
    assert not (start[np.isin(q, list(dfa.accepting))] > 0).any()  # accepting: the episode has ended there


def test_every_live_state_is_started_from_and_no_other():
    """One-step episodes (time limit 1) on the exploring-start model: each episode's only transition leaves its start,
    so the counted transitions per state are the starts; 30 episodes per live state start from every one of them."""
    env = office_grid()
    live = live_states(env)
    m = env.model.with_start(exploring_start_distribution(env))
    one_step = TabularModel(m.next_state, m.prob, m.reward, m.terminal, m.start, time_limit=1)
    cfg = QLearningConfig(total_steps=30 * int(live.sum()), gamma=0.98, value_from="empirical_model")
    learner = QLearning(cfg, one_step, None, 0.98, False, np.random.default_rng(0))
    learner.train(cfg.total_steps)
    starts = learner.visits()
    assert starts.sum() == cfg.total_steps
    assert (starts[live] > 0).all() and (starts[~live] == 0).all()


def experiment_file(tmp_path: Path, **algorithm) -> Path:
    """The office abstract and grid levels of Fig. 6 (short budgets), the grid level's algorithm updated."""
    base = yaml.safe_load((Path(__file__).parent.parent /
                           "experiments/fig6-whole-potential/candidates/grid-fixed-start.yaml").read_text())
    base["levels"][0]["algorithm"]["total_steps"] = 2000
    grid = base["levels"][1]
    grid["algorithm"].update(total_steps=20000, epsilon_decay_steps=15000, **algorithm)
    grid["evaluation"] = {"interval": 5000, "episodes": 3}
    path = tmp_path / f"office-{len(list(tmp_path.glob('*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump({**base, "runs": 1}, sort_keys=False))
    return path


def test_exploring_starts_same_seed_same_run_and_evaluation_keeps_the_level_start(tmp_path):
    runs = []
    for out in ("a", "b"):
        exp = load_experiment(str(experiment_file(tmp_path, exploring_starts=True)), out=str(tmp_path / out))
        run_one(exp, seed=3)
        runs.append(exp.run_dir(3))
    for name in ("logs/grid/evaluation.csv", "logs/grid/episodes.csv", "models/grid/value.npy",
                 "models/grid/visits.npy"):
        assert (runs[0] / name).read_bytes() == (runs[1] / name).read_bytes(), name
    # Evaluation from the fixed start: the logged optimum is V* of the level's start, not of the exploring starts.
    env = make_env(exp.levels[1].env, exp.levels[1].task, "grid")
    v_star, _ = value_iteration(env.model, exp.levels[1].algorithm.gamma)
    start = int(np.argmax(env.model.start))
    rows = read_csv(runs[0] / "logs/grid/evaluation.csv")
    assert rows[-1]["optimal_value"] == pytest.approx(v_star[start])
    # Training started elsewhere: it visited states a fixed-start run of the same budget never does.
    exp_fixed = load_experiment(str(experiment_file(tmp_path)), out=str(tmp_path / "fixed"))
    run_one(exp_fixed, seed=3)
    visits = {k: np.load(r / "models/grid/visits.npy") for k, r in (("exploring", runs[0]),
                                                                   ("fixed", exp_fixed.run_dir(3)))}
    assert (visits["exploring"] > 0).sum() > (visits["fixed"] > 0).sum()


def test_the_empirical_model_of_a_deterministic_corridor_is_its_value_iteration():
    """Once every reachable state-action was tried, the certainty-equivalence V̂* of a deterministic level is its
    exact V*: one observation of each transition is the model."""
    env = make_env(EnvConfig(kind="grid_rooms", map=CORRIDOR, start=[1, 1], fail_p=0.0, time_limit=20),
                   TaskConfig(kind="reach", goal="b"))
    cfg = QLearningConfig(total_steps=5000, gamma=0.9, epsilon=1.0, epsilon_end=1.0, value_from="empirical_model")
    model = env.model.with_start(exploring_start_distribution(env))
    learner = QLearning(cfg, model, None, 0.9, False, np.random.default_rng(1))
    learner.train(cfg.total_steps)
    reachable = env.model.reachable
    assert (learner.counts.sum(axis=2)[reachable] > 0).all()
    v_star, q_star = value_iteration(env.model, 0.9)
    q_hat = learner.output_q()
    np.testing.assert_allclose(q_hat[reachable], q_star[reachable], rtol=0, atol=1e-9)
    assert v_star[int(np.argmax(env.model.start))] == pytest.approx(0.9 ** 3)  # 4 cells to b: reward on step 4
    # Before anything is tried the estimate values nothing.
    fresh = QLearning(cfg, model, None, 0.9, False, np.random.default_rng(1))
    assert not fresh.output_q().any()


def test_empirical_model_counts_are_saved_and_give_the_saved_value(tmp_path):
    exp = load_experiment(str(experiment_file(tmp_path, exploring_starts=True, value_from="empirical_model")),
                          out=str(tmp_path / "out"))
    run_one(exp, seed=0)
    models = exp.run_dir(0) / "models/grid"
    counts = np.load(models / "counts.npy")
    level = load_finished_level(exp.run_dir(0), exp.levels[1])
    v, _ = value_iteration(empirical_model(level.env.model, counts), exp.levels[1].algorithm.gamma)
    np.testing.assert_allclose(level.value, v, rtol=0, atol=1e-9)
    assert np.array_equal(counts.sum(axis=(1, 2)), np.load(models / "visits.npy"))


def _tiny_level(value, visits=None) -> TrainedLevel:
    env = make_env(EnvConfig(kind="grid_rooms", map="office", start=[9, 1], fail_p=0.04, time_limit=70),
                   TaskConfig(kind="office"))
    return TrainedLevel("grid_rooms", env, value, 1, 0, visits)


def test_fill_unvisited_takes_the_upper_value_where_the_level_never_was():
    grid = _tiny_level(np.zeros(0))
    n = grid.env.model.n_states
    abstract_env = make_env(EnvConfig(kind="abstract_rooms", map="office", start="G", fail_p=0.1, time_limit=30),
                            TaskConfig(kind="office"))
    abstract_value = np.arange(abstract_env.model.n_states, dtype=float) + 1.0
    abstract = TrainedLevel("abstract_rooms", abstract_env, abstract_value, 1, 0)
    learned = np.full(n, 0.5)
    visits = np.ones(n, dtype=np.int64)
    unvisited = grid.env.state_id(np.array([16, 6, 4]))  # a cell of room G in automaton state q4
    visits[unvisited] = 0
    filled = filled_upper(_tiny_level(learned, visits), abstract, "test").value
    room_g = abstract_env.state_id(np.array([abstract_env.rooms_map.room_id("G"), 4]))
    assert filled[unvisited] == abstract_value[room_g]
    assert np.all(np.delete(filled, unvisited) == 0.5)  # visited: the learned V̂*, untouched
    with pytest.raises(Exception, match="no visit record"):
        filled_upper(_tiny_level(learned), abstract, "test")


def test_potential_quality_measures_against_a_hand_made_potential():
    """Φ = V* gives error 0 and rank correlation 1; Φ = V* + c everywhere shifts F by (γ − 1)c per state-action and
    the value by c; Φ = 0 on one automaton state shows there only."""
    env = office_grid()
    m, gamma = env.model, 0.99
    v_star, _ = value_iteration(m, 0.98)
    dfa = env.task.dfa
    quality = lambda phi: potential_quality(m, phi, v_star, gamma, dfa.n_states, dfa.state_names)  # noqa: E731
    exact = quality(v_star)["overall"]
    assert exact["shaping_term_error"] == 0 and exact["value_error"] == 0 and exact["within_10pc"] == 1
    assert exact["spearman"] == pytest.approx(1.0) and exact["zero_share"] == 0
    matters = m.reachable & (v_star > 0)
    c = 0.01
    shifted = quality(v_star + c)["overall"]
    f_star = shaping_terms(m, v_star, gamma)[matters]
    assert shifted["shaping_term_error"] == pytest.approx(abs(gamma - 1) * c / np.abs(f_star).mean())
    assert shifted["value_error"] == pytest.approx(float((c / v_star[matters]).mean()))
    assert shifted["spearman"] == pytest.approx(1.0)
    q = np.arange(m.n_states) % dfa.n_states
    holed = np.where(q == 4, 0.0, v_star)
    result = quality(holed)
    assert result["by_automaton_state"]["q4"]["zero_share"] == 1.0
    assert result["by_automaton_state"]["q0"]["shaping_term_error"] > 0  # q0 leads into q4: its F changed
    assert result["by_automaton_state"]["q6"]["shaping_term_error"] == 0  # q6 never reaches q4
    assert result["overall"]["zero_share"] == pytest.approx(((q == 4) & matters).sum() / matters.sum())
    assert result["overall"]["states"] == matters.sum()


def test_analyze_potential_of_a_tabular_run_measures_its_own_value(tmp_path, monkeypatch, capsys):
    """From a temporary working directory with relative paths: the grid level's own V̂*, and as fill_unvisited
    from the abstract level would hand it down (never worse where the grid level never was)."""
    monkeypatch.chdir(tmp_path)
    params = experiment_file(tmp_path)
    assert main(["train", "--params", params.name]) == 0
    run = "outputs/candidate-grid-fixed-start/seed0"
    capsys.readouterr()
    assert main(["analyze", "potential", run, "--gamma", "0.99"]) == 0
    plain = capsys.readouterr().out.splitlines()
    assert plain[0] == "Potential from level 'grid', over its reachable states with V* > 0:"
    assert main(["analyze", "potential", run, "--gamma", "0.99", "--fill-unvisited", "abstract"]) == 0
    filled = capsys.readouterr().out.splitlines()
    zero = lambda lines: float(lines[4].split(" | ")[-1].rstrip("% |"))  # noqa: E731
    assert zero(plain) > 0 and zero(filled) < zero(plain)
    assert main(["analyze", "potential", run, "--fill-unvisited", "nowhere"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_run_shaped_with_fill_unvisited_resumes_to_identical_logs_and_a_damaged_visit_record_is_one_line(
        tmp_path, monkeypatch, capsys):
    """A tiny deep level shaped from the grid level, filled from the abstract one: retrained after its upper levels
    are loaded back from disk (a resume), its logs are the uninterrupted run's."""
    monkeypatch.chdir(tmp_path)
    base = yaml.safe_load(experiment_file(tmp_path).read_text())
    base["name"] = "filled"
    base["levels"].append({
        "name": "continuous",
        "env": {"kind": "continuous_rooms", "map": "office", "start": [16, 6], "fail_p": 0.03, "time_limit": 50},
        "task": {"kind": "office"},
        "algorithm": {"kind": "dqn", "total_steps": 400, "gamma": 0.99, "learning_starts": 100, "buffer_size": 1000,
                      "passive": False, "checkpoint_interval": 200},
        "shaping": {"from": "grid", "fill_unvisited": "abstract"},
        "evaluation": {"interval": 200, "episodes": 1, "final_episodes": 1}})
    Path("filled.yaml").write_text(yaml.safe_dump(base, sort_keys=False))
    assert main(["train", "--params", "filled.yaml"]) == 0
    run = Path("outputs/filled/seed0")
    logs = {p.name: p.read_bytes() for p in (run / "logs/continuous").iterdir() if p.name != "learner.csv"}
    for part in ("logs/continuous", "models/continuous", "finished.json"):
        target = run / part
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    assert main(["train", "--params", "filled.yaml"]) == 0
    again = {p.name: p.read_bytes() for p in (run / "logs/continuous").iterdir() if p.name != "learner.csv"}
    assert again == logs and "evaluation.csv" in logs

    visits = run / "models/grid/visits.npy"
    data = bytearray(visits.read_bytes())
    data[-1] ^= 0xFF
    visits.write_bytes(bytes(data))
    (run / "finished.json").unlink()
    capsys.readouterr()
    assert main(["train", "--params", "filled.yaml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "visits.npy" in err, err


def test_reproduce_fig6_whole_potential_compares_each_arm_with_the_plain_arm_of_its_timeouts(tmp_path, monkeypatch,
                                                                                         capsys):
    """A tiny factorial (plain and whole-potential arms, terminal and bootstrapped timeouts, the real arms' names):
    ``reproduce fig6-whole-potential`` trains them, draws the figure and table, and compares R4 with R0 and R4b with
    R0b, never across timeouts."""
    from test_fig6 import CONTINUOUS, GRID, reproduce_here

    folder = tmp_path / "experiments" / "fig6-whole-potential"
    folder.mkdir(parents=True)
    whole_grid = {**GRID, "algorithm": {**GRID["algorithm"], "exploring_starts": True,
                                        "value_from": "empirical_model"}}
    arms = {}
    for file, name, terminal, shaped in (("r0-plain", "as-reference-plain", True, False),
                                         ("r0b-plain-bootstrapped", "ablation-plain-reference-network", False, False),
                                         ("r4-whole-potential", "whole-potential-shaped", True, True),
                                         ("r4b-whole-potential-bootstrapped", "whole-potential-shaped-bootstrapped",
                                          False, True)):
        algorithm = {**CONTINUOUS["algorithm"], "timeout_terminal": terminal, "passive": False}
        continuous = {**CONTINUOUS, "algorithm": algorithm, **({"shaping": {"from": "grid"}} if shaped else {})}
        arms[file] = {"name": name, "runs": 1, "levels": [whole_grid, continuous] if shaped else [continuous]}
    for file, exp in arms.items():
        (folder / f"{file}.yaml").write_text(yaml.safe_dump(exp, sort_keys=False))
    reproduce_here(tmp_path, monkeypatch, capsys, "fig6-whole-potential", 4)
    figures = Path("runs/figures")
    assert (figures / "fig6-whole-potential.png").is_file()
    comparison = (figures / "fig6-whole-potential-comparison.csv").read_text().splitlines()
    header = comparison[0].split(",")
    pairs = {(row["experiment"], row["baseline"]) for row in (dict(zip(header, line.split(",")))
                                                              for line in comparison[1:])}
    assert pairs == {("whole-potential-shaped", "as-reference-plain"),
                     ("whole-potential-shaped-bootstrapped", "ablation-plain-reference-network")}
    assert (Path("runs/whole-potential-shaped/seed0/models/grid/counts.npy")).is_file()
