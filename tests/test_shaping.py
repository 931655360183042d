"""Potential-based shaping: the telescoping identity (paper eq. 1), on the wrapper and in the compiled learner."""

import numpy as np
import pytest

from multinav.config import EnvConfig, TaskConfig
from multinav.envs.factory import make_env
from multinav.envs.model import TabularModel
from multinav.shaping import ShapedReward, tabulate_potential
from multinav.tabular.q_learning import QLearning, QLearningConfig

GAMMA = 0.98


def rooms4_grid():
    return make_env(EnvConfig(kind="grid_rooms", map="rooms4", start=[1, 9], fail_p=0.04, time_limit=50),
                    TaskConfig(kind="reach", goal="y"))


@pytest.mark.parametrize("return_invariant", [False, True])
def test_shaped_return_telescopes(return_invariant):
    """return' = return + γⁿΦ(s_n) − Φ(s_0); the return-invariant variant drops the γⁿΦ(s_n) term."""
    env = rooms4_grid()
    table = np.random.default_rng(1).uniform(-1, 1, env.model.n_states)
    potential = lambda obs: table[env.state_id(obs)]
    shaped = ShapedReward(env, potential, GAMMA, return_invariant)
    rng = np.random.default_rng(2)
    for episode in range(20):
        obs, _ = shaped.reset(seed=episode)
        phi_0, ret, ret_shaped, discount, done = potential(obs), 0.0, 0.0, 1.0, False
        while not done:
            obs, reward, terminated, truncated, info = shaped.step(int(rng.integers(6)))
            ret += discount * reward
            ret_shaped += discount * info["shaped_reward"]
            discount *= GAMMA
            done = terminated or truncated
        end = 0.0 if return_invariant else discount * potential(obs)
        assert ret_shaped == pytest.approx(ret + end - phi_0, abs=1e-12)


def test_wrapper_returns_the_true_reward():
    env = rooms4_grid()
    shaped = ShapedReward(rooms4_grid(), lambda obs: 5.0, GAMMA)
    env.reset(seed=3), shaped.reset(seed=3)
    for action in [2, 2, 1, 1, 1]:
        a, b = env.step(action), shaped.step(action)
        assert a[1] == b[1] and np.array_equal(a[0], b[0])
        assert b[4]["shaped_reward"] == pytest.approx(a[1] + GAMMA * 5.0 - 5.0)


@pytest.mark.parametrize("return_invariant", [False, True])
def test_learner_sees_the_same_shaping(return_invariant):
    """The compiled learner's logged returns obey the identity too: with Φ ≡ c from a fixed start,
    shaped return = true return + c·γⁿ − c (return-invariant: true return − c)."""
    env, c = rooms4_grid(), 0.7
    cfg = QLearningConfig(total_steps=20000, gamma=GAMMA, learning_rate=0.1)
    learner = QLearning(cfg, env.model, np.full(env.model.n_states, c), GAMMA, return_invariant,
                        np.random.default_rng(0))
    learner.train(cfg.total_steps)
    log = learner.episodes()
    assert len(log["length"]) > 100
    end = 0.0 if return_invariant else c * GAMMA ** log["length"]
    np.testing.assert_allclose(log["return_active"], log["return_passive"] + end - c, atol=1e-9)


def test_potential_table_matches_the_function():
    env = rooms4_grid()
    table = tabulate_potential(lambda obs: float(obs[0] + 10 * obs[1] + 100 * obs[2]), env)
    for s in [0, 7, env.model.n_states - 1]:
        x, y, q = env.observation(s)
        assert table[s] == x + 10 * y + 100 * q
