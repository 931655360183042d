"""Delayed Q-learning against hand-computed updates on tiny models, and learning on the 4-rooms grid."""

import math

import numpy as np
import pytest

from multinav.config import ConfigError
from multinav.envs.model import TabularModel
from multinav.evaluation import read_csv
from multinav.experiment import load_experiment
from multinav.levels import LevelContext
from multinav.run_store import run_one
from multinav.tabular.delayed_q import DelayedQ, DelayedQConfig, pac_m
from multinav.tabular.runners import run_delayed_q as run_level


def chain(transitions: list[tuple[int, float, bool]], start: int = 0, time_limit: int = 1000) -> TabularModel:
    """One action per state, deterministic: state s goes to transitions[s] = (next state, reward, terminal)."""
    outcomes = [[{t: 1.0}] for t in transitions]
    start_dist = np.zeros(len(transitions))
    start_dist[start] = 1.0
    return TabularModel.from_outcomes(outcomes, start_dist, time_limit)


def learner(model: TabularModel, gamma=0.5, epsilon1=0.01, m=2, total_steps=1000, seed=0) -> DelayedQ:
    cfg = DelayedQConfig(total_steps=total_steps, gamma=gamma, epsilon1=epsilon1, m=m)
    return DelayedQ(cfg, model, None, gamma, False, np.random.default_rng(seed))


def test_first_attempt_at_the_mth_visit():
    # One state, self-loop with r = 0.5, γ = 0.5: Q starts at r_max/(1−γ) = 2 and every sample is 0.5 + 0.5·2 = 1.5.
    agent = learner(chain([(0, 0.5, False)]), m=3)
    assert agent.q[0, 0] == 2.0
    agent.train(2)
    assert agent.q[0, 0] == 2.0 and agent.l[0, 0] == 2 and agent.u[0, 0] == pytest.approx(3.0)
    agent.train(1)  # the 3rd = m-th sample: Q − U/m = 0.5 ≥ 2ε1, so Q ← U/m + ε1 at t = 3
    assert agent.q[0, 0] == pytest.approx(1.51)
    assert agent.t_star[0] == 3 and agent.attempt_time[0, 0] == 3
    assert agent.l[0, 0] == 0 and agent.u[0, 0] == 0.0 and agent.learn[0, 0]


def test_a_zero_reward_cycle_stops_at_2_epsilon1_over_1_minus_gamma():
    # Self-loop with r = 0, m = 2: Q ← γQ + ε1 while Q − γQ ≥ 2ε1, i.e. 2, 1.01, 0.515, …, 0.03546875 after 7
    # successes (at t = 2, 4, …, 14). The 8th attempt (t = 16) fails and, no Q having changed since this pair's
    # previous attempt (t(s,a) = 14 = t*), clears LEARN. The floor lies in [(1+γ)ε1/(1−γ), 2ε1/(1−γ)): at γ = 0.98
    # and the paper's ε1 = 0.01 that is [0.995, 1.0), above every V* of a reach task with reward 1 (V* ≤ 1), so
    # the paper's ε1 cannot rank the 4-rooms values.
    agent = learner(chain([(0, 0.0, False)]))
    agent.train(14)
    assert agent.q[0, 0] == pytest.approx(0.03546875) and agent.t_star[0] == 14 and agent.learn[0, 0]
    agent.train(2)
    assert agent.q[0, 0] == pytest.approx(0.03546875) and agent.attempt_time[0, 0] == 16
    assert not agent.learn[0, 0]
    assert 1.5 * 0.01 / 0.5 <= agent.q[0, 0] < 2 * 0.01 / 0.5
    agent.train(10)  # LEARN false and t(s,a) ≥ t*: samples are ignored
    assert agent.l[0, 0] == 0 and agent.q[0, 0] == pytest.approx(0.03546875) and not agent.learn[0, 0]


def test_failed_attempt_keeps_learn_after_a_more_recent_success_elsewhere():
    # Two states alternating 1 → 0 → 1 → … (start 1), r = 0, γ = 0.5, m = 2: pair B = (1,0) is visited at odd t,
    # pair A = (0,0) at even t. A starts just above its floor, B at the optimistic 2.
    agent = learner(chain([(1, 0.0, False), (0, 0.0, False)], start=1))
    agent.q[0, 0] = 0.01
    agent.train(3)  # B's samples 0.5·Q_A = 0.005 twice: 2 − 0.005 ≥ 0.02, Q_B ← 0.015, t* = 3
    assert agent.q[1, 0] == pytest.approx(0.015) and agent.t_star[0] == 3
    agent.train(1)  # A's samples 0.5·2 (t = 2) and 0.5·0.015 (t = 4): U/m = 0.50375 > Q_A, the attempt fails
    assert agent.q[0, 0] == 0.01 and agent.attempt_time[0, 0] == 4
    # A's previous attempt time (0) is before the success at t* = 3: A keeps learning. The reference overwrote
    # t(s,a) ← 4 before comparing it with t*, so its 4 ≥ 3 would have cleared LEARN here.
    assert agent.learn[0, 0]
    reference_learn = not (4 >= agent.t_star[0])
    assert reference_learn != agent.learn[0, 0]
    agent.train(3)  # B fails at t = 7 (0.015 − 0.005 < 0.02) with no success since its attempt at t = 3: locked
    assert not agent.learn[1, 0] and agent.attempt_time[1, 0] == 7
    agent.train(1)  # A fails at t = 8 with no success since its attempt at t = 4: locked too
    assert not agent.learn[0, 0] and agent.attempt_time[0, 0] == 8


def test_learn_is_restored_when_a_q_changed_after_the_last_attempt():
    agent = learner(chain([(1, 0.0, False), (0, 0.0, False)], start=1))
    agent.q[0, 0] = 0.01
    agent.train(8)  # as above: both pairs locked, t(B) = 7, t(A) = 8, t* = 3
    assert not agent.learn.any()
    agent.train(1)  # B at t = 9: t(B) = 7 ≥ t* = 3, stays locked
    assert not agent.learn[1, 0]
    agent.t_star[0] = 9  # as if another pair had just succeeded at t = 9
    agent.train(1)  # A at t = 10: t(A) = 8 < t* = 9 → LEARN ← true; this sample is not used
    assert agent.learn[0, 0] and agent.l[0, 0] == 0 and agent.u[0, 0] == 0.0
    agent.train(1)  # B at t = 11: t(B) = 7 < 9 → LEARN ← true, sample discarded
    assert agent.learn[1, 0] and agent.l[1, 0] == 0
    agent.train(1)  # A at t = 12 learns again: its sample is counted
    assert agent.l[0, 0] == 1 and agent.u[0, 0] == pytest.approx(0.5 * agent.q[1, 0])


def test_terminal_transitions_do_not_bootstrap_and_episodes_log_the_true_return():
    # 0 → 1 (r = 0) → goal 2 (r = 1, terminal); the goal row keeps its optimistic 2 but is never bootstrapped from.
    agent = learner(chain([(1, 0.0, False), (2, 1.0, True), (2, 0.0, True)]))
    agent.train(4)  # pair (0,0): samples 0.5·Q(1) = 1 at t = 1, 3; pair (1,0): samples r = 1 at t = 2, 4
    assert agent.q[0, 0] == pytest.approx(1.01) and agent.q[1, 0] == pytest.approx(1.01)  # bootstrapping: stays 2
    assert agent.q[2, 0] == 2.0
    episodes = agent.episodes()
    assert list(episodes["length"]) == [2, 2]
    assert list(episodes["return_active"]) == [0.5, 0.5] and list(episodes["return_passive"]) == [0.5, 0.5]


def test_time_limit_truncation_bootstraps():
    # Self-loop, r = 0, every episode truncated after 1 step: the sample is still 0 + 0.5·Q = 1, so Q ← 1.01.
    agent = learner(chain([(0, 0.0, False)], time_limit=1))
    agent.train(2)
    assert agent.q[0, 0] == pytest.approx(1.01)
    assert list(agent.episodes()["length"]) == [1, 1]


def test_ties_are_broken_at_random_on_the_optimistic_table():
    # One state, 6 self-loop actions, all Q equal: lowest-index ties would give action 0 all 60 samples.
    model = TabularModel.from_outcomes([[{(0, 0.0, False): 1.0}] * 6], np.ones(1), 1000)
    agent = learner(model, m=100)
    agent.train(60)
    assert (agent.l[0] > 0).sum() > 1 and agent.l[0].sum() == 60


def test_pac_m():
    # |S||A| = 20, γ = 0.9, ε1 = 0.1, δ = 0.1: κ = 1/(0.1·0.1) = 100, ln(3·20·(1 + 20·100)/0.1) = ln(1200600)
    # = 13.99833…, over 2·0.1²·0.1² = 0.0002: 69991.66… → 69992.
    assert math.log(1200600) / 0.0002 == pytest.approx(69991.66, abs=0.01)
    assert pac_m(10, 2, 0.9, 0.1, 0.1) == 69992
    model = TabularModel.from_outcomes([[{(s, 0.0, False): 1.0}] * 2 for s in range(10)], np.eye(10)[0], 10)
    cfg = DelayedQConfig(total_steps=10, gamma=0.9, epsilon1=0.1, delta=0.1)
    assert DelayedQ(cfg, model, None, 0.9, False, np.random.default_rng(0)).m == 69992
    # The paper's 4-rooms grid (204 product states, 6 actions, γ = 0.98, ε1 = 0.01): m ≈ 3·10⁸ ("too high").
    assert pac_m(204, 6, 0.98, 0.01, 0.1) == 326726871


def delayed_q_experiment(tmp_path, yaml="experiments/fig2a/rooms4-q.yaml", overrides=(), **algorithm):
    body = {"total_steps": 1000, "gamma": 0.98, "epsilon1": 0.01, "delta": 0.1, "m": 15, **algorithm}
    fields = ", ".join(f"{k}: {v}" for k, v in body.items())
    return load_experiment(yaml, [f"levels.grid.algorithm={{kind: delayed_q, {fields}}}", f"out={tmp_path}",
                                  "runs=1", "name=dq", *overrides])


@pytest.mark.parametrize("field, value", [("gamma", 1.0), ("epsilon1", 0), ("delta", 1.5), ("r_max", 0), ("m", 0),
                                          ("total_steps", 0)])
def test_config_errors_name_the_field(tmp_path, field, value):
    with pytest.raises(ConfigError) as err:
        delayed_q_experiment(tmp_path, **{field: value})
    assert err.value.where == f"levels.grid.algorithm.{field}"


def test_shaping_is_refused(tmp_path):
    exp = delayed_q_experiment(tmp_path, yaml="experiments/fig2a/rooms4-shaped.yaml")
    level = exp.levels[-1]
    ctx = LevelContext(level, np.random.SeedSequence(0), tmp_path / "logs", tmp_path / "models",
                       make_env=lambda: pytest.fail("no env is built"), potential=lambda obs: 0.0, step_offset=0,
                       report=lambda row: None)
    with pytest.raises(ConfigError) as err:
        run_level(ctx)
    assert err.value.where == "levels.grid.shaping" and "unshaped baseline" in err.value.what


def test_rewards_above_r_max_are_refused(tmp_path):
    exp = delayed_q_experiment(tmp_path, r_max=0.5)
    with pytest.raises(ConfigError) as err:
        run_one(exp, 0)
    assert err.value.where == "levels.grid.algorithm.r_max"


def test_paper_epsilon1_in_reference_units_learns_the_4rooms_optimum(tmp_path):
    """experiments/fig2a/rooms4-delayedq.yaml: the paper's ε1 = 0.01 in the reference's units (its values were 50×
    ours), i.e. ε1 = 0.0002 with Q starting at r_max = 1, and m = 15: optimal within the paper's 60000 steps."""
    exp = load_experiment("experiments/fig2a/rooms4-delayedq.yaml", [f"out={tmp_path}"])
    run_one(exp, 0)
    rows = read_csv(exp.run_dir(0) / "logs/grid/evaluation.csv")
    assert rows[0]["exact_length"] > 49  # the optimistic table starts by timing out (limit 50)
    last = rows[-1]
    assert last["total_step"] == 60000
    assert last["exact_length"] <= 1.01 * last["optimal_length"]


def test_paper_epsilon1_unscaled_never_learns(tmp_path):
    """Why the experiment rescales ε1: with terminal goals, values in [0, 1] and Q from r_max/(1−γ) = 50, an update
    must lower Q by 2ε1 = 0.02, so zero-reward cycles stop at Q ≈ 2ε1/(1−γ) = 1 ≥ V*: greedy never reaches the goal."""
    exp = delayed_q_experiment(tmp_path, total_steps=60000)
    run_one(exp, 0)
    assert read_csv(exp.run_dir(0) / "logs/grid/evaluation.csv")[-1]["exact_length"] > 49


def test_q_init_sets_the_optimistic_table_and_must_be_optimistic(tmp_path):
    model = TabularModel.from_outcomes([[{(0, 1.0, True): 1.0}] * 2], np.array([1.0]), 10)
    cfg = DelayedQConfig(total_steps=10, gamma=0.9, epsilon1=0.1, m=1, q_init=1.0)
    assert np.all(DelayedQ(cfg, model, None, 0.9, False, np.random.default_rng(0)).q == 1.0)
    with pytest.raises(ConfigError) as err:
        delayed_q_experiment(tmp_path, q_init=0.5)
    assert err.value.where == "levels.grid.algorithm.q_init"
