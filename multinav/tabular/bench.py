"""``python -m multinav bench tabular``: env steps/s of the compiled shaped active/passive Q-learning on the 8-rooms
grid, against the loop a user would write first (gymnasium env + shaping wrapper + dict Q-tables), same map, same
work per step (ε-greedy action, one shaped and one true Q update), measured in the same process and run.
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from multinav.config import EnvConfig, TaskConfig
from multinav.envs.factory import make_env
from multinav.shaping import ShapedReward, tabulate_potential
from multinav.tabular.q_learning import QLearning, QLearningConfig
from multinav.tabular.value_iteration import value_iteration

GAMMA = 0.98


def _rooms8_grid():
    return make_env(EnvConfig(kind="grid_rooms", map="rooms8", start=[2, 3], fail_p=0.04, time_limit=70),
                    TaskConfig(kind="reach", goal="G"))


def gymnasium_dict_loop(env, potential, steps: int, seed: int) -> float:
    """The baseline: Algorithm 1 written directly against the gymnasium API. Returns env steps/s."""
    shaped = ShapedReward(env, potential, GAMMA)
    rng = np.random.default_rng(seed)
    q_active: dict = defaultdict(lambda: np.zeros(6))
    q_passive: dict = defaultdict(lambda: np.zeros(6))
    obs, _ = shaped.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        s = tuple(obs)
        lr, eps = 0.05 + (0.01 - 0.05) * t / steps, max(0.1, 1.0 - t / steps)
        a = int(rng.integers(6)) if rng.random() < eps else int(np.argmax(q_active[s]))
        obs, r, terminated, truncated, info = shaped.step(a)
        s2 = tuple(obs)
        bootstrap = 0.0 if terminated else GAMMA
        q_active[s][a] += lr * (info["shaped_reward"] + bootstrap * q_active[s2].max() - q_active[s][a])
        q_passive[s][a] += lr * (r + bootstrap * q_passive[s2].max() - q_passive[s][a])
        if terminated or truncated:
            obs, _ = shaped.reset()
    return steps / (time.perf_counter() - start)


def compiled_loop(env, potential_table: np.ndarray, steps: int, seed: int) -> float:
    """Ours: the numba kernel on the env's exact model. Returns env steps/s (compilation excluded)."""
    cfg = QLearningConfig(total_steps=steps, gamma=GAMMA, learning_rate=0.05, learning_rate_end=0.01,
                          epsilon=1.0, epsilon_end=0.1)
    warm = QLearning(cfg, env.model, potential_table, GAMMA, False, np.random.default_rng(seed))
    warm.train(10)  # compile (or load the cache) outside the timing
    learner = QLearning(cfg, env.model, potential_table, GAMMA, False, np.random.default_rng(seed))
    start = time.perf_counter()
    learner.train(steps)
    return steps / (time.perf_counter() - start)


def bench_tabular(steps: int | None = None, seed: int = 0) -> dict:
    env = _rooms8_grid()
    # A meaningful potential: the exact abstract-like value of the grid itself is as good as any for timing.
    v_star, _ = value_iteration(env.model, GAMMA)
    potential = lambda obs: float(v_star[env.state_id(obs)])
    table = tabulate_potential(potential, env)
    baseline_steps = steps or 100_000
    ours_steps = (steps or 100_000) * 30
    baseline = gymnasium_dict_loop(_rooms8_grid(), potential, baseline_steps, seed)
    ours = compiled_loop(env, table, ours_steps, seed)
    result = {"baseline_steps_per_s": baseline, "ours_steps_per_s": ours, "ratio": ours / baseline}
    print(f"8-rooms grid, shaped active/passive Q-learning, {ours_steps} steps (ours) / {baseline_steps} (baseline)")
    print(f"  gymnasium loop + shaping wrapper + dict Q-tables: {baseline:12,.0f} env steps/s")
    print(f"  multinav compiled kernel on the exact model:      {ours:12,.0f} env steps/s")
    print(f"  ratio: {ours / baseline:.1f}x")
    return result
