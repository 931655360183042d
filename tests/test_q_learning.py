"""Tabular Q-learning and Algorithm 1's active/passive pair: exact updates, termination, learning, determinism."""

from pathlib import Path

import numpy as np
import pytest

from multinav.envs.model import TabularModel
from multinav.experiment import load_experiment
from multinav.evaluation import read_csv
from multinav.run_store import run_one
from multinav.tabular.q_learning import QLearning, QLearningConfig

ROOT = Path(__file__).resolve().parent.parent


def one_state(terminal: bool, reward: float = 1.0, time_limit: int = 100) -> TabularModel:
    """One state, one action, looping on itself with the given reward."""
    return TabularModel.from_outcomes([[{(0, reward, terminal): 1.0}]], np.array([1.0]), time_limit)


def learner(model, potential=None, return_invariant=False, gamma=0.9, lr=1.0, passive=True):
    cfg = QLearningConfig(total_steps=10, gamma=gamma, learning_rate=lr, epsilon=0.0, passive=passive)
    pot = None if potential is None else np.array([potential])
    return QLearning(cfg, model, pot, gamma, return_invariant, np.random.default_rng(0))


@pytest.mark.parametrize("return_invariant, active", [(False, 1 + 0.9 * 0.5 - 0.5), (True, 1 - 0.5)])
def test_active_learns_shaped_reward_passive_the_true_one(return_invariant, active):
    agent = learner(one_state(terminal=True), potential=0.5, return_invariant=return_invariant)
    agent.train(1)
    assert agent.q_active[0, 0] == pytest.approx(active)
    assert agent.q_passive[0, 0] == pytest.approx(1.0)  # the true reward, no bootstrap at the goal
    assert agent.output_q() is agent.q_passive


def test_truncation_bootstraps_termination_does_not():
    looping = learner(one_state(terminal=False, time_limit=1))
    looping.train(2)  # two one-step episodes, both truncated: 1, then 1 + γ·1
    assert looping.q_active[0, 0] == pytest.approx(1.9)
    ending = learner(one_state(terminal=True))
    ending.train(2)
    assert ending.q_active[0, 0] == pytest.approx(1.0)


def test_without_shaping_there_is_one_learner():
    agent = learner(one_state(terminal=True))
    assert agent.q_passive is agent.q_active and list(agent.tables()) == ["q"]


def test_linear_learning_rate_schedule():
    """α(t) = α0 + (α1 − α0)·t/T: the update of step t = 5 of 10 uses α = 0.3 between 0.5 and 0.1."""
    cfg = QLearningConfig(total_steps=10, gamma=0.5, learning_rate=0.5, learning_rate_end=0.1, epsilon=0.0)
    agent = QLearning(cfg, one_state(terminal=True), None, 0.5, False, np.random.default_rng(0))
    agent.train(5)
    before = agent.q_active[0, 0]
    agent.train(1)
    assert agent.q_active[0, 0] == pytest.approx(before + 0.3 * (1.0 - before))


def _rooms4(tmp_path, name, *overrides):
    return load_experiment(f"experiments/fig2a/{name}.yaml", [f"out={tmp_path}", *overrides])


def test_shaped_passive_policy_reaches_the_exact_optimum(tmp_path):
    """Fig. 2a's shaped hierarchy with the paper's parameters: the passive greedy policy is optimal at the end."""
    exp = _rooms4(tmp_path, "rooms4-shaped")
    run_one(exp, seed=0)
    rows = read_csv(exp.run_dir(0) / "logs/grid/evaluation.csv")
    assert rows[0]["total_step"] == 10000  # shifted by the abstract level's steps
    assert [r["step"] for r in rows] == list(range(0, 50001, 1000))
    last = rows[-1]
    assert last["optimal_length"] == pytest.approx(11.48, abs=0.01)
    assert last["exact_length"] <= 1.05 * last["optimal_length"]
    assert last["success_rate"] == 1.0


def test_same_seed_same_run_different_seed_different_run(tmp_path):
    runs = {}
    for out, seed in (("a", 3), ("b", 3), ("c", 4)):
        e = _rooms4(tmp_path / out, "rooms4-q", "levels.grid.algorithm.total_steps=8000")
        run_one(e, seed)
        runs[out] = (e.run_dir(seed) / "logs/grid/evaluation.csv").read_text(), np.load(
            e.run_dir(seed) / "models/grid/q.npy")
    assert runs["a"][0] == runs["b"][0] and np.array_equal(runs["a"][1], runs["b"][1])
    assert not np.array_equal(runs["a"][1], runs["c"][1])


def test_bench_times_a_runs_own_work(tmp_path):
    """`bench tabular`'s kernels alone are the run's training and evaluations: the rows of its evaluation.csv."""
    from multinav.tabular.bench import kernel_run

    exp = load_experiment(str(ROOT / "experiments/fig2b/rooms8-shaped.yaml"),
                          [f"out={tmp_path}", "runs=1", "levels.abstract.algorithm.total_steps=3000",
                           "levels.grid.algorithm.total_steps=5000"])
    run_one(exp, 2)
    seconds, rows = kernel_run(exp, 2)
    assert seconds > 0 and list(rows) == ["abstract", "grid"]
    for level, level_rows in rows.items():
        assert level_rows == read_csv(exp.run_dir(2) / "logs" / level / "evaluation.csv")
    assert rows["grid"][0]["total_step"] == 3000
