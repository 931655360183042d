"""Exact figures of the paper's levels (docs/reference.md §Exact figures), from value iteration on the product
models."""

import numpy as np
import pytest

from multinav.envs.abstract_rooms import AbstractRoomsEnv
from multinav.envs.grid_rooms import GridRoomsEnv
from multinav.envs.fluents import OfficeHidden
from multinav.envs.product import TaskProduct
from multinav.envs.tasks import OfficeTask, ReachTask
from multinav.metrics import run_episodes
from multinav.tabular.value_iteration import (expected_length, greedy_policy, policy_value, success_probability,
                                              value_iteration)


def solve(product: TaskProduct, gamma: float):
    model = product.model
    v, q = value_iteration(model, gamma)
    return model, v, greedy_policy(q)


@pytest.mark.parametrize("name, start, goal, limit, length, shortest, v_start", [
    ("rooms4", (1, 9), "y", 50, 11.4805, 11, 0.80931),
    ("rooms8", (2, 3), "G", 70, 27.2055, 26, 0.58919),
])
def test_grid_reach_optimum(name, start, goal, limit, length, shortest, v_start):
    product = TaskProduct(GridRoomsEnv(name, start, fail_p=0.04, time_limit=limit), ReachTask(goal))
    model, v, policy = solve(product, 0.98)
    assert round(expected_length(model, policy), 1) == round(length, 1)  # docs/reference.md §Exact figures
    assert expected_length(model, policy) == pytest.approx(length, abs=5e-5)
    assert float(model.start @ v) == pytest.approx(v_start, abs=5e-6)
    assert success_probability(model, policy) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(policy_value(model, policy, 0.98), v, atol=1e-9)

    deterministic = TaskProduct(GridRoomsEnv(name, start, fail_p=0.0, time_limit=limit), ReachTask(goal))
    model, _, policy = solve(deterministic, 0.98)
    assert expected_length(model, policy) == shortest


def test_rooms4_length_two_decimals():
    product = TaskProduct(GridRoomsEnv("rooms4", (1, 9), fail_p=0.04, time_limit=50), ReachTask("y"))
    model, _, policy = solve(product, 0.98)
    assert round(expected_length(model, policy), 2) == 11.48


CORRECT_8 = dict(B=0.98901, p=0.88033, o=0.88033, y=0.78359, r=0.69748, g=0.62083, b=0.55261)


@pytest.mark.parametrize("name, start, goal, add_edges, values", [
    ("rooms4", "r", "y", [], dict(b=0.98901, g=0.98901, r=0.88033)),
    ("rooms8", "g", "G", [], CORRECT_8),
    ("rooms8", "g", "G", [["p", "G"]], {**CORRECT_8, "p": 0.98901, "y": 0.88033, "r": 0.78359, "g": 0.69748,
                                        "b": 0.62083}),
    ("rooms8", "g", "G", [["b", "p"], ["p", "G"]], {**CORRECT_8, "b": 0.88033, "g": 0.78359, "p": 0.98901,
                                                    "y": 0.88033, "r": 0.78359}),
])
def test_abstract_values(name, start, goal, add_edges, values):
    product = TaskProduct(AbstractRoomsEnv(name, start, fail_p=0.1, time_limit=30, add_edges=add_edges),
                          ReachTask(goal))
    _, v, _ = solve(product, 0.9)
    rooms = product.rooms_map.rooms
    n_q = product.task.dfa.n_states
    got = {letter: round(float(v[rooms.index(letter) * n_q]), 5) for letter in values}
    assert got == values
    # The rule of docs/reference.md §Exact figures: V1 = 0.9/0.91, V_d = (0.81/0.91)·V_{d−1}.
    assert values[next(iter(values))] == round(0.9 / 0.91, 5)
    # The goal product state (goal room, accepting q) has value 0: the episode has ended there.
    assert v[rooms.index(goal) * n_q + 1] == 0.0


def test_abstract_values_rule():
    product = TaskProduct(AbstractRoomsEnv("rooms8", "g", fail_p=0.1), ReachTask("G"))
    _, v, _ = solve(product, 0.9)
    rooms = product.rooms_map.rooms
    by_distance = [v[rooms.index(c) * 3] for c in "Bpyrgb"]  # distance 1, 2, 3, 4, 5, 6 from G
    assert by_distance[0] == pytest.approx(0.9 / 0.91, abs=1e-12)
    assert np.allclose(np.array(by_distance[1:]) / by_distance[:-1], 0.81 / 0.91, atol=1e-12)


def test_office_deterministic_optimum():
    """Without failures the optimal (non-clairvoyant) policy matches the clairvoyant shortest completions."""
    product = TaskProduct(GridRoomsEnv("office", (9, 1), fail_p=0.0, time_limit=70), OfficeTask())
    model, _, policy = solve(product, 0.98)
    length = expected_length(model, policy)
    assert length >= 24.75 - 1e-9  # docs/reference.md §Exact figures: the clairvoyant mean
    assert length == pytest.approx(24.75, abs=1e-9)  # measured: the optimum needs no clairvoyance
    assert success_probability(model, policy) == pytest.approx(1.0, abs=1e-12)
    # The same policy on the real env, one episode per combination of doors and persons.
    lengths = []
    for hidden in (OfficeHidden(*bits) for bits in np.ndindex(2, 2, 2, 2)):
        obs, _ = product.reset(seed=0)
        product.hidden = OfficeHidden(*(bool(b) for b in hidden))
        for t in range(1, 71):
            obs, reward, terminated, truncated, _ = product.step(policy[product.state_id(obs)])
            if terminated:
                break
        assert reward == 1.0
        lengths.append(t)
    assert (min(lengths), max(lengths), np.mean(lengths)) == (21, 29, 24.75)


def monte_carlo(product, policy, episodes, seed):
    """Episode lengths and successes of a policy on the real env (hidden variables drawn at every reset)."""
    outcomes = run_episodes(product, lambda obs: int(policy[product.state_id(obs)]),
                            [seed + e for e in range(episodes)], gamma=1.0)
    return np.array([o[0] for o in outcomes]), [o[2] for o in outcomes]


def test_office_hidden_marginalisation_matches_episodes():
    """The exact model marginalises the hidden variables step by step; the real env draws them once per episode.
    Both give the same episode distribution because each hidden variable is read at most once (OfficeTask)."""
    product = TaskProduct(GridRoomsEnv("office", (9, 1), fail_p=0.04, time_limit=70), OfficeTask())
    model, _, policy = solve(product, 0.98)
    exact_length, exact_success = expected_length(model, policy), success_probability(model, policy)
    assert exact_length == pytest.approx(25.9410, abs=5e-5)

    lengths, successes = monte_carlo(product, policy, 3000, seed=123)
    assert abs(lengths.mean() - exact_length) < 4 * lengths.std() / np.sqrt(len(lengths))
    assert abs(np.mean(successes) - exact_success) < 0.01


def test_office_abstract_model_against_episodes():
    """Same check at the abstract level, with a policy that reaches the sink in some episodes."""
    product = TaskProduct(AbstractRoomsEnv("office", "G", fail_p=0.1, time_limit=30, interact_action=True),
                          OfficeTask(p_closed=0.3, p_person=0.6))
    model = product.model
    # Never interact: succeeds only when each room has its door closed or no person inside.
    G, b, g, r, y = range(5)
    to_room1, to_room2 = {G: r, r: g, g: r, b: G, y: b}, {G: b, r: G, g: r, b: y, y: b}
    policy = np.array([(to_room1 if q < 4 else to_room2)[room] for room in range(5) for q in range(10)])
    exact_length, exact_success = expected_length(model, policy), success_probability(model, policy)
    assert exact_success == pytest.approx((0.3 + 0.7 * 0.4) ** 2, abs=0.02)  # minus the timeouts
    lengths, successes = monte_carlo(product, policy, 4000, seed=7)
    assert abs(lengths.mean() - exact_length) < 4 * lengths.std() / np.sqrt(len(lengths))
    assert abs(np.mean(successes) - exact_success) < 4 * np.sqrt(0.25 / len(successes))


def test_expected_length_hits_time_limit():
    product = TaskProduct(GridRoomsEnv("rooms4", (1, 9), fail_p=0.0, time_limit=50), ReachTask("y"))
    model = product.model
    noop = np.full(model.n_states, 5)
    assert expected_length(model, noop) == 50.0
    assert success_probability(model, noop) == 0.0
    value = policy_value(model, noop, 0.98)
    assert model.start @ value == 0.0
    # Staying on a goal cell still reads the goal once: value 1 there.
    assert value[product.state_id(np.array([6, 2, 0]))] == pytest.approx(1.0)


def test_value_iteration_level_passes_the_exact_optimum_down(tmp_path):
    """An abstract level solved by value iteration: zero steps, V* per room of docs/reference.md §Exact figures on
    disk, and the shaped grid below it reaches the optimum with its curve unshifted."""
    from multinav.evaluation import read_csv
    from multinav.experiment import load_experiment
    from multinav.run_store import run_one

    exp = load_experiment("experiments/fig2a/rooms4-shaped.yaml", [
        f"out={tmp_path}", "levels.abstract.algorithm={kind: value_iteration, gamma: 0.9}"])
    run_one(exp, 0)
    value = np.load(exp.run_dir(0) / "models/abstract/value.npy").reshape(4, 3)[:, 0]  # (room, q0)
    np.testing.assert_allclose(value[[0, 1, 2]], [0.98901, 0.98901, 0.88033], atol=1e-5)  # b, g, r
    rows = read_csv(exp.run_dir(0) / "logs/grid/evaluation.csv")
    assert rows[0]["total_step"] == 0
    assert rows[-1]["exact_length"] <= 1.05 * rows[-1]["optimal_length"]


def test_shaping_from_the_exact_upper_value(tmp_path):
    """shaping.value: exact replaces the abstract V̂* by its exact V* (analysis); the grid still reaches the optimum,
    and asking for it from a run directory is refused before anything runs."""
    from multinav.config import ConfigError
    from multinav.evaluation import read_csv
    from multinav.experiment import load_experiment
    from multinav.run_store import run_one

    exp = load_experiment("experiments/fig2a/rooms4-shaped.yaml", [f"out={tmp_path}", "levels.grid.shaping.value=exact",
                                                                    "levels.grid.algorithm.total_steps=20000"])
    run_one(exp, 0)
    rows = read_csv(exp.run_dir(0) / "logs/grid/evaluation.csv")
    assert rows[-1]["exact_length"] <= 1.05 * rows[-1]["optimal_length"]
    with pytest.raises(ConfigError) as err:
        load_experiment("experiments/fig2a/rooms4-shaped.yaml", ["levels.grid.shaping.value=exact",
                                                                 f"levels.grid.shaping.from={tmp_path}"])
    assert err.value.where == "levels.grid.shaping.value"


def test_exact_shaping_from_a_deep_upper_level_is_refused(tmp_path):
    """A deep level has no known model to take V* from (before: any algorithm section with a γ passed)."""
    import yaml

    from multinav.config import ConfigError
    from multinav.experiment import load_experiment

    corridor = "#####\n#bbb#\n#aaa#\n#####"
    continuous = {"name": "continuous", "env": {"kind": "continuous_rooms", "map": corridor, "start": [2, 2]},
                  "task": {"kind": "reach", "goal": "b"}, "algorithm": {"kind": "dqn", "total_steps": 1000, "gamma": 0.9}}
    grid = {"name": "grid", "env": {"kind": "grid_rooms", "map": corridor, "start": [2, 2]},
            "task": {"kind": "reach", "goal": "b"}, "algorithm": {"kind": "q_learning", "total_steps": 1000, "gamma": 0.9},
            "shaping": {"from": "continuous", "value": "exact"}}
    path = tmp_path / "deep-above.yaml"
    path.write_text(yaml.safe_dump({"name": "deep-above", "levels": [continuous, grid]}))
    with pytest.raises(ConfigError, match="exact needs a tabular upper level") as err:
        load_experiment(str(path))
    assert err.value.where == "levels.grid.shaping.value"
