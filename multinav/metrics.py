"""One definition of each measure the results are read with: when an evaluation curve converged, how far it is from
the optimum, and the greedy episodes a policy gives on an env. ``train``'s summary, the figures' tables, the Tune
ranking, the arm comparison, the deep level's evaluations and ``test`` all use these.

Converged means, with a known model (tabular levels), an exact greedy length within ``tolerance`` of the optimal one,
``exact ≤ (1 + tolerance)·optimal``; without one (the deep level), a greedy success rate ≥ :data:`SUCCESS_CRITERION`.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from multinav.evaluation import episode_footer, episode_header

#: Without a known model (the deep level), a seed has converged once its greedy episodes succeed this often.
SUCCESS_CRITERION = 0.95
#: The default relative gap to the exact optimum counted as converged (``--tolerance``, a tuning's ``tolerance``).
TOLERANCE = 0.05
#: Final greedy success at or above which a seed counts as having learned the task (a deep figure's comparison).
LEARNED = 0.9


# ============================================================================================ convergence of a curve
def within_tolerance(exact: np.ndarray, optimal, tolerance: float) -> np.ndarray:
    """Per evaluation: the exact greedy length is within ``tolerance`` of the optimum."""
    return np.asarray(exact) <= (1.0 + tolerance) * optimal


def succeeded(success: np.ndarray) -> np.ndarray:
    """Per evaluation: the greedy success rate meets :data:`SUCCESS_CRITERION`."""
    return np.asarray(success) >= SUCCESS_CRITERION


def first_step(steps, hits: np.ndarray):
    """The step of the first evaluation in ``hits`` (``None``: never)."""
    hit = np.flatnonzero(hits)
    return steps[hit[0]] if len(hit) else None


def stays_from(steps, hits: np.ndarray):
    """The step from which every later evaluation is in ``hits`` (``None``: the last one is not)."""
    if not hits[-1]:
        return None
    outside = np.flatnonzero(~np.asarray(hits))
    return steps[outside[-1] + 1] if len(outside) else steps[0]


def relative_gap(exact, optimal):
    """(exact − optimal) / optimal: the relative excess length of the greedy policy."""
    return (exact - optimal) / optimal


def gap_area(steps: np.ndarray, exact: np.ndarray, optimal) -> float:
    """The area under max(0, exact/optimal − 1) over the steps (trapezoids): how long and how far from the optimum."""
    return float(np.trapezoid(np.maximum(0.0, exact / optimal - 1.0), steps))


# ============================================================================================= greedy episodes
def episode_success(terminated: bool, info: dict) -> int:
    """1 if an episode that just ended succeeded: the env's own ``info["is_success"]`` if it reports one (the
    gymnasium convention), else termination (on our levels the automaton accepting: the goal; an env whose
    termination is a failure, as CartPole's, should report ``is_success``)."""
    return int(bool(info["is_success"] if "is_success" in info else terminated))


def run_episodes(env, policy: Callable[[Any], int], seeds: list[int], gamma: float,
                 render: bool = False) -> list[tuple[int, float, bool]]:
    """Episodes of a deterministic policy, episode i reset with ``seeds[i]``: (length, discounted return, success),
    rendered frame by frame when ``render`` (the env made with ``render_mode="ansi"``)."""
    results = []
    for episode, seed in enumerate(seeds):
        obs, _ = env.reset(seed=seed)
        length, ret, discount = 0, 0.0, 1.0
        if render:
            print(f"{episode_header(episode, len(seeds))}\nstep 0:\n{env.render()}")
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            length += 1
            ret += discount * reward
            discount *= gamma
            if render:
                print(f"step {length}:\n{env.render()}")
            if terminated or truncated:
                success = bool(episode_success(terminated, info))
                results.append((length, ret, success))
                if render:
                    print(episode_footer(episode, len(seeds), length, success))
                break
    return results
