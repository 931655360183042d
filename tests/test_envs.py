"""The rooms envs: gymnasium API, failure semantics, agreement with their exact models, time limits, seeding."""

import warnings
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import multinav.envs  # noqa: F401  (registers the ids)
from multinav.config import ConfigError
from multinav.envs.abstract_rooms import AbstractRoomsEnv
from multinav.envs.grid_rooms import DOWN, INTERACT, LEFT, NOOP, RIGHT, UP, GridRoomsEnv
from multinav.envs.registration import register_envs
from multinav.envs.product import TaskProduct
from multinav.envs.tasks import OfficeTask, ReachTask

MULTINAV_IDS = sorted(i for i in gym.registry if i.startswith("multinav/"))


def test_paper_ids_registered():
    expected = {"AbstractRooms", "GridRooms", "Rooms4Abstract", "Rooms4Grid", "Rooms8Abstract", "Rooms8Grid",
                "OfficeAbstract", "OfficeGrid"}
    assert {f"multinav/{name}-v0" for name in expected} <= set(MULTINAV_IDS)


@pytest.mark.parametrize("env_id", MULTINAV_IDS)
def test_check_env(env_id):
    env = gym.make(env_id)
    # Check our outermost env (the product for the composed ids), below gymnasium's own checking wrappers.
    while isinstance(env, gym.Wrapper) and not isinstance(env, TaskProduct):
        env = env.env
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        check_env(env)


def test_paper_settings_of_composed_ids():
    grid = gym.make("multinav/Rooms4Grid-v0").unwrapped
    assert (grid.start, grid.fail_p, grid.time_limit, grid.rooms_map.name) == ((1, 9), 0.04, 50, "rooms4")
    office = gym.make("multinav/OfficeAbstract-v0")
    assert office.action_space.n == 6 and office.unwrapped.interact_action == 5
    assert gym.make("multinav/Rooms8Abstract-v0").action_space.n == 8


def test_ray_registration():
    from ray.tune.registry import ENV_CREATOR, _global_registry

    ids = register_envs()
    assert set(ids) == set(MULTINAV_IDS)
    assert register_envs(with_ray=False) == ids  # idempotent
    office = _global_registry.get(ENV_CREATOR, "multinav/OfficeGrid-v0")({})
    assert office.observation_space.nvec.tolist() == [21, 11, 10] and office.unwrapped.start == (9, 1)
    rooms4 = _global_registry.get(ENV_CREATOR, "multinav/Rooms8Grid-v0")(
        {"env": {"kind": "grid_rooms", "map": "rooms4", "start": [1, 9]}, "task": {"goal": "y"}})
    assert rooms4.rooms_map.name == "rooms4" and rooms4.task.goal == "y"
    bare = _global_registry.get(ENV_CREATOR, "multinav/AbstractRooms-v0")(
        {"env": {"map": "office", "start": "G"}, "task": {"kind": "office"}})
    assert bare.action_space.n == 6 and bare.interact_action == 5


def test_gymnasium_sections_override():
    env = gym.make("multinav/Rooms4Abstract-v0", env={"kind": "abstract_rooms", "map": "rooms8", "start": "g"},
                   task={"goal": "G"})
    assert env.observation_space.nvec.tolist() == [8, 3]
    with pytest.raises(ConfigError, match="env.time_limit"):
        gym.make("multinav/Rooms4Grid-v0", env={"kind": "grid_rooms", "start": [2, 3], "time_limit": 0},
                 task={"goal": "G"})


def test_grid_failure_replaces_action_uniformly():
    env = GridRoomsEnv("rooms8", (2, 3), fail_p=0.3, time_limit=10**6)
    env.reset(seed=1)
    n = 30000
    executed = Counter(env.step(RIGHT)[4]["executed_action"] for _ in range(n))
    tol = 4 * np.sqrt(0.25 * 0.75 / n)
    assert abs(executed[RIGHT] / n - (0.7 + 0.3 / 6)) < tol
    for a in (LEFT, UP, DOWN, INTERACT, NOOP):
        assert abs(executed[a] / n - 0.3 / 6) < tol


def test_abstract_move_succeeds_with_one_minus_fail_p():
    env = AbstractRoomsEnv("rooms8", "g", fail_p=0.1, time_limit=10**6)
    blue, green, red = (env.rooms_map.room_id(c) for c in "bgr")
    env.reset(seed=2)
    n, moved = 20000, 0
    for _ in range(n):
        room = env.step(blue)[0]
        moved += room == blue
        if room == blue:
            assert env.step(green)[0] in (blue, green)
            while env.step(green)[0] != green:
                pass
    assert abs(moved / n - 0.9) < 4 * np.sqrt(0.09 / n)
    # Not an edge (g–y), or the current room: stay, always.
    env.reset(seed=0)
    assert all(env.step(a)[0] == green for a in (env.rooms_map.room_id("y"), green) for _ in range(200))


def _empirical_matches_model(env, n=6000):
    """For each action from the start state, compare env.step's next-state frequencies with model.prob."""
    model = env.model
    s0 = int(np.flatnonzero(model.start)[0])
    for a in range(env.action_space.n):
        env.reset(seed=a)
        counts = Counter()
        for _ in range(n):
            env.reset()
            counts[env.state_id(env.step(a)[0])] += 1
        expected = Counter()
        for s2, p in zip(model.next_state[s0, a], model.prob[s0, a]):
            expected[int(s2)] += p
        for s2 in set(counts) | set(expected):
            p = expected[s2]
            assert abs(counts[s2] / n - p) < 4 * np.sqrt(max(p * (1 - p), 1 / n) / n), (a, s2)


def test_grid_model_matches_env():
    # (1, 9) is a corner: LEFT and DOWN are blocked, so their probability merges into staying.
    _empirical_matches_model(GridRoomsEnv("rooms4", (1, 9), fail_p=0.3, time_limit=50))
    _empirical_matches_model(GridRoomsEnv("rooms8", (3, 4), fail_p=0.3, time_limit=70))  # a doorway cell


def test_abstract_model_matches_env():
    _empirical_matches_model(AbstractRoomsEnv("rooms8", "p", fail_p=0.3, add_edges=[["p", "G"]], interact_action=True))


def test_grid_model_rows():
    env = GridRoomsEnv("rooms4", (1, 9), fail_p=0.3, time_limit=50)
    model, s0 = env.model, env.state_id(np.array([1, 9]))
    up, right = env.state_id(np.array([1, 8])), env.state_id(np.array([2, 9]))

    def dist(a):
        d = Counter()
        for s2, p in zip(model.next_state[s0, a], model.prob[s0, a]):
            d[int(s2)] += p
        return {s: p for s, p in d.items() if p > 0}

    assert dist(UP) == pytest.approx({up: 0.75, right: 0.05, s0: 0.2})
    assert dist(LEFT) == pytest.approx({up: 0.05, right: 0.05, s0: 0.9})
    # Merged: no two positive-probability outcomes of a row share a next state.
    for s in range(model.n_states):
        for a in range(6):
            positive = model.next_state[s, a][model.prob[s, a] > 0]
            assert len(set(positive.tolist())) == len(positive)


def test_walls_block():
    env = GridRoomsEnv("rooms4", (1, 9), fail_p=0.0, time_limit=50)
    env.reset(seed=0)
    for a in (LEFT, DOWN, INTERACT, NOOP):
        assert env.step(a)[0].tolist() == [1, 9]
    assert env.step(UP)[0].tolist() == [1, 8]
    assert env.step(RIGHT)[0].tolist() == [2, 8]
    env.reset(seed=0)
    for _ in range(5):
        obs = env.step(RIGHT)[0]
    assert obs.tolist() == [4, 9]  # (5, 9) is a wall


@pytest.mark.parametrize("make", [
    lambda: GridRoomsEnv("rooms4", (1, 9), fail_p=0.04, time_limit=13),
    lambda: AbstractRoomsEnv("rooms8", "g", time_limit=13),
    lambda: TaskProduct(GridRoomsEnv("rooms8", (2, 3), time_limit=13), ReachTask("G")),
    lambda: TaskProduct(AbstractRoomsEnv("office", "G", time_limit=13, interact_action=True), OfficeTask()),
])
def test_truncation_at_time_limit(make):
    env = make()
    for seed in range(2):
        env.reset(seed=seed)
        flags = [env.step(0)[3] for _ in range(13)]
        assert flags == [False] * 12 + [True]


def test_same_seed_same_trajectory():
    def trajectory(seed):
        env = TaskProduct(GridRoomsEnv("office", (9, 1), fail_p=0.3, time_limit=70), OfficeTask())
        actions = np.random.default_rng(0).integers(6, size=70)
        obs, _ = env.reset(seed=seed)
        out = [obs.tolist(), tuple(env.hidden)]
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            out.append((obs.tolist(), r, term, trunc))
            if term or trunc:
                break
        return out

    assert trajectory(5) == trajectory(5)
    assert trajectory(5) != trajectory(6)


def test_render_ansi():
    grid = GridRoomsEnv("rooms4", (1, 9), render_mode="ansi")
    grid.reset(seed=0)
    assert grid.render().splitlines()[9] == "#@rrr#bbbb#"
    abstract = AbstractRoomsEnv("rooms4", "r", render_mode="ansi")
    abstract.reset(seed=0)
    assert "room r" in abstract.render()
    product = TaskProduct(abstract, ReachTask("y"))
    product.reset(seed=0)
    assert product.render().endswith("automaton: q0")
