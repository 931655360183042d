"""Registered ids carry the shaping wrapper: Φ from a finished run's level, the reward and info identities, the same
shaping as the compiled kernel, and one-line errors for a run that does not fit."""

import gymnasium as gym
import numpy as np
import pytest

import multinav
from multinav.config import ConfigError
from multinav.envs.registration import ray_env_creator, registered_envs
from multinav.run_potential import potential_from_run
from multinav.shaping import ShapedReward, find_wrapper, product_of
from multinav.tabular.q_learning import QLearning, QLearningConfig, sample_outcome

GRID = "multinav/Rooms8Grid-v0"


def test_potential_is_the_abstract_value_of_the_cell_room(rooms8_run):
    """Φ(x, y, q) = V̂*_abstract(room of (x, y), q), read from models/abstract/value.npy, on every grid state."""
    value = np.load(rooms8_run / "models/abstract/value.npy")
    env = gym.make(GRID, shaping={"from": str(rooms8_run), "level": "abstract"})
    wrapper, product = find_wrapper(env, ShapedReward), product_of(env)
    upper = potential_from_run(rooms8_run, "abstract").env
    n_q = product.task.dfa.n_states
    phis = []
    for s in range(product.model.n_states):
        x, y, q = product.observation(s)
        room = upper.rooms_map.room_id(product.rooms_map.letter((int(x), int(y))))
        phis.append(wrapper.potential(product.observation(s)))
        assert phis[-1] == value[room * n_q + q]
    assert len(set(phis)) > 5  # a potential that separates rooms, not a constant
    assert wrapper.gamma == 0.98  # default: the γ this run shaped its grid level with


@pytest.mark.parametrize("return_invariant", [False, True])
def test_reward_is_true_reward_plus_shaping_from_info(rooms8_run, return_invariant):
    """reward = r + γΦ(s') − Φ(s) with every term from info; reward="true" returns r with the same info."""
    section = {"from": str(rooms8_run), "level": "abstract", "return_invariant": return_invariant, "gamma": 0.95}
    near_goal = {"kind": "grid_rooms", "map": "rooms8", "start": [19, 7], "fail_p": 0.04, "time_limit": 30}
    shaped = gym.make(GRID, env=near_goal, shaping=section)
    true = gym.make(GRID, env=near_goal, shaping={**section, "reward": "true"})
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for episode in range(30):
        (_, info), (_, info_true) = shaped.reset(seed=episode), true.reset(seed=episode)
        phi = info["potential"]
        assert info_true["potential"] == phi
        while True:
            action = int(rng.integers(6))
            obs, reward, terminated, truncated, info = shaped.step(action)
            _, reward_true, *_, info_true = true.step(action)
            assert reward == info["true_reward"] + 0.95 * info["potential"] - phi == info["shaped_reward"]
            assert info["shaping"] == 0.95 * info["potential"] - phi
            assert reward_true == info["true_reward"] and info_true["shaped_reward"] == reward
            phi = info["potential"]
            if terminated or truncated:
                ends["terminated" if terminated else "truncated"] += 1
                assert phi == (0.0 if return_invariant else find_wrapper(shaped, ShapedReward).potential(obs))
                break
    assert ends["terminated"] > 0 and ends["truncated"] > 0


@pytest.mark.parametrize("return_invariant", [False, True])
def test_kernel_shapes_like_the_registered_env(rooms8_run, return_invariant):
    """The compiled kernel, fed the potential table of the registered env's wrapper, gives the same shaped returns
    as the registered env on the same transitions (the kernel's own random draws, replayed on the env)."""
    sections = {"env": {"kind": "grid_rooms", "map": "rooms8", "start": [19, 7], "fail_p": 0.0, "time_limit": 30},
                "shaping": {"from": str(rooms8_run), "level": "abstract", "return_invariant": return_invariant}}
    env = gym.make(GRID, **sections)
    wrapper, product = find_wrapper(env, ShapedReward), product_of(env)
    model = product.model
    steps = 3000
    cfg = QLearningConfig(total_steps=steps, gamma=0.98, epsilon=1.0, epsilon_end=1.0)  # ε = 1: 3 draws a step
    kernel = QLearning(cfg, model, wrapper.potential_table(), wrapper.gamma, wrapper.return_invariant,
                       np.random.default_rng(7))
    kernel.train(steps)
    log = kernel.episodes()

    rng = np.random.default_rng(7)  # the kernel's draws, in its order
    s = sample_outcome(model.start_cdf, rng.random())
    obs, _ = env.reset(seed=0)
    assert product.state_id(obs) == s
    returns, ret, discount = [], 0.0, 1.0
    for _ in range(steps):
        rng.random()
        a = int(rng.random() * model.n_actions)
        o = sample_outcome(model.cdf[s, a], rng.random())
        obs, reward, terminated, truncated, _ = env.step(a)
        assert product.state_id(obs) == model.next_state[s, a, o] and terminated == model.terminal[s, a, o]
        ret += discount * reward
        discount *= cfg.gamma
        s = model.next_state[s, a, o]
        if terminated or truncated:
            returns.append(ret)
            ret, discount = 0.0, 1.0
            s = sample_outcome(model.start_cdf, rng.random())
            obs, _ = env.reset()
    assert len(returns) == len(log["length"]) > 50
    assert np.ptp(returns) > 0.1
    np.testing.assert_allclose(log["return_active"], returns, atol=1e-12)


def test_ray_env_config_takes_the_same_shaping_section(rooms8_run):
    entry = next(e for e in registered_envs() if e.id == GRID)
    env = ray_env_creator(entry)({"shaping": {"from": str(rooms8_run), "level": "abstract"}})
    reference = gym.make(GRID, shaping={"from": str(rooms8_run), "level": "abstract"})
    (_, info), (_, ref_info) = env.reset(seed=1), reference.reset(seed=1)
    assert info["potential"] == ref_info["potential"]
    for action in [2, 2, 3, 3, 2, 2, 2]:
        assert env.step(action)[1] == reference.step(action)[1]
    with pytest.raises(ConfigError, match=r"^env_config.shapping: unknown key \(known: env, task, shaping\)$"):
        ray_env_creator(entry)({"shapping": {}})


def test_potential_from_run_shapes_any_wrapper(rooms8_run):
    """multinav.potential_from_run is the same Φ, composed with the env's mapping by ShapedReward itself."""
    phi = multinav.potential_from_run(str(rooms8_run), level="abstract")
    mine = ShapedReward(gym.make(GRID), phi, gamma=0.98, reward="shaped")
    registered = gym.make(GRID, shaping={"from": str(rooms8_run), "level": "abstract"})
    (_, a), (_, b) = mine.reset(seed=3), registered.reset(seed=3)
    assert a["potential"] == b["potential"] == phi.on(gym.make(GRID))(np.array([2, 3, 0]))
    for action in [1, 2, 2, 3, 5, 0]:
        assert mine.step(action)[1] == registered.step(action)[1]


@pytest.mark.parametrize("kwargs, message", [
    ({"shaping": {"from": "/no/such/run"}}, "shaping.from: /no/such/run has no run.yaml: not a run directory"),
    ({"shaping": {"from": "{run}", "level": "nope"}},
     "shaping.from: {run} has no level 'nope' (levels: abstract, grid)"),
    ({"shaping": {"from": "{run}", "reward": "both"}}, "shaping.reward: must be one of ['shaped', 'true'], got 'both'"),
    ({"shaping": {"from": "{run}", "level": "abstract", "source": 1}}, "shaping.source: unknown key"),
    ({"shaping": {"from": "{run}"}},
     "shaping.from: level 'grid' of {run} (grid_rooms, map rooms8, task reach G) does not fit this env "
     "(grid_rooms, map rooms8, task reach G): no mapping from grid_rooms to grid_rooms"),
    ({"env": {"kind": "grid_rooms", "map": "rooms4", "start": [1, 9]}, "task": {"kind": "reach", "goal": "y"},
      "shaping": {"from": "{run}", "level": "abstract"}},
     "shaping.from: level 'abstract' of {run} (abstract_rooms, map rooms8, task reach G) does not fit this env "
     "(grid_rooms, map rooms4, task reach y): different maps"),
    ({"task": {"kind": "reach", "goal": "y"}, "shaping": {"from": "{run}", "level": "abstract"}},
     "shaping.from: level 'abstract' of {run} (abstract_rooms, map rooms8, task reach G) does not fit this env "
     "(grid_rooms, map rooms8, task reach y): different task automata"),
])
def test_a_run_that_does_not_fit_is_one_config_error(rooms8_run, kwargs, message):
    def fill(value):
        return {k: fill(v) for k, v in value.items()} if isinstance(value, dict) else \
            value.format(run=rooms8_run) if isinstance(value, str) else value
    with pytest.raises(ConfigError) as err:
        gym.make(GRID, **fill(kwargs))
    assert str(err.value).startswith(fill({"m": message})["m"]) and "\n" not in str(err.value)


def test_abstract_env_cannot_be_shaped_by_an_abstract_level(rooms8_run):
    with pytest.raises(ConfigError, match="does not fit this env .abstract_rooms, map rooms8, task reach G.: "
                                          "no mapping from abstract_rooms to abstract_rooms$"):
        gym.make("multinav/Rooms8Abstract-v0", shaping={"from": str(rooms8_run), "level": "abstract"})
