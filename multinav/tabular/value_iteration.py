"""Exact dynamic programming on a :class:`~multinav.envs.model.TabularModel`.

The optimum is the infinite-horizon discounted one (terminal transitions do not bootstrap; the time limit is
truncation), which is what the learners estimate. Policies are evaluated exactly: discounted value, and, under the
model's time limit, expected episode length and success probability, the paper's evaluation measures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np

from multinav.config import check
from multinav.envs.model import TabularModel


def value_iteration(model: TabularModel, gamma: float, tol: float = 1e-12,
                    v0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Optimal values ``V* [S]`` and ``Q* [S, A]``, iterated from ``v0`` (default 0) until the largest change is
    below ``tol`` (so the error is at most tol·γ/(1 − γ)). A ``v0`` near the answer (the values of a slightly
    different model) only saves iterations."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    expected_reward = (model.prob * model.reward).sum(axis=2)  # [S, A]
    weight = model.prob * gamma * ~model.terminal  # [S, A, K]
    v = np.zeros(model.n_states) if v0 is None else np.array(v0, dtype=float)
    while True:
        q = expected_reward + (weight * v[model.next_state]).sum(axis=2)
        v_new = q.max(axis=1)
        if np.abs(v_new - v).max() < tol:
            return v_new, q
        v = v_new


def greedy_policy(q: np.ndarray) -> np.ndarray:
    """The greedy action per state, ties to the lowest index."""
    return np.argmax(q, axis=1)


def _under_policy(model: TabularModel, policy: np.ndarray) -> tuple[np.ndarray, ...]:
    """Next states, probabilities, rewards and terminal flags [S, K] of the action ``policy`` picks in each state."""
    rows = np.arange(model.n_states)
    policy = np.asarray(policy, dtype=np.int64)
    return (model.next_state[rows, policy], model.prob[rows, policy], model.reward[rows, policy],
            model.terminal[rows, policy])


@numba.njit(cache=True)
def _episode_recursion(next_state, prob, reward, terminal, start, time_limit, policy, gamma):
    """Finite-horizon recursion over the steps left: L_t = 1 + Σ p·(¬term)·L_{t−1}(s'), V_t = Σ p·(r + γ(¬term)·
    V_{t−1}(s')), P_t = Σ p·(term + (¬term)·P_{t−1}(s')), from L_0 = V_0 = P_0 = 0.
    """
    n_states, n_out = next_state.shape[0], next_state.shape[2]
    length, value, success = np.zeros(n_states), np.zeros(n_states), np.zeros(n_states)
    new_length, new_value, new_success = np.zeros(n_states), np.zeros(n_states), np.zeros(n_states)
    for _ in range(time_limit):
        for s in range(n_states):
            a = policy[s]
            l, v, p_succ = 1.0, 0.0, 0.0
            for k in range(n_out):
                p = prob[s, a, k]
                if p == 0.0:
                    continue
                v += p * reward[s, a, k]
                if terminal[s, a, k]:
                    p_succ += p
                else:
                    s2 = next_state[s, a, k]
                    l += p * length[s2]
                    v += p * gamma * value[s2]
                    p_succ += p * success[s2]
            new_length[s], new_value[s], new_success[s] = l, v, p_succ
        length, new_length = new_length, length
        value, new_value = new_value, value
        success, new_success = new_success, success
    return start @ length, start @ value, start @ success


def exact_episode(model: TabularModel, policy: np.ndarray, gamma: float) -> tuple[float, float, float]:
    """Expected length, discounted return and success probability of a deterministic policy's episodes from the
    start distribution, under the time limit: the exact counterparts of what greedy rollouts estimate (an episode
    ends at a terminal transition or after ``time_limit`` steps)."""
    length, value, success = _episode_recursion(model.next_state, model.prob, model.reward, model.terminal,
                                                model.start, model.time_limit, np.asarray(policy, np.int64), gamma)
    return float(length), float(value), float(success)


def expected_length(model: TabularModel, policy: np.ndarray) -> float:
    """Expected episode length from the start distribution under the time limit."""
    return exact_episode(model, policy, 1.0)[0]


def success_probability(model: TabularModel, policy: np.ndarray) -> float:
    """Probability of a terminal transition within ``time_limit`` steps from the start distribution."""
    return exact_episode(model, policy, 1.0)[2]


def policy_value(model: TabularModel, policy: np.ndarray, gamma: float, tol: float = 1e-10) -> np.ndarray:
    """Exact discounted value ``V^π [S]`` (infinite horizon), to within ``tol`` in every state.

    Iterates V ← r_π + γ P_π V from 0; stopping when the change is below tol·(1 − γ)/γ bounds the error by tol. This
    is much faster than a dense linear solve on the product models (1500 states), since good policies reach a
    terminal transition within a few dozen steps.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    next_state, prob, reward, terminal = _under_policy(model, policy)
    expected_reward, weight = (prob * reward).sum(axis=1), gamma * prob * ~terminal
    threshold = tol * (1.0 - gamma) / gamma if gamma > 0 else np.inf
    v = np.zeros(model.n_states)
    while True:
        v_new = expected_reward + (weight * v[next_state]).sum(axis=1)
        if np.abs(v_new - v).max() < threshold:
            return v_new
        v = v_new


# ====================================================================================================== as a level
@dataclass
class ValueIterationConfig:
    """A level solved exactly on its known model (zero environment steps): the exact V* is passed down."""

    kind: ClassVar[str] = "value_iteration"
    total_steps: ClassVar[int] = 0  # it samples no transitions
    gamma: float  # discount of the level

    def validate(self, where: str) -> None:
        check(0.0 <= self.gamma < 1.0, f"{where}.gamma", f"must be in [0, 1), got {self.gamma}")


class ValueIteration:
    """The learner interface of :mod:`multinav.tabular.common` around the exact optimum."""

    def __init__(self, cfg: ValueIterationConfig, model: TabularModel, potential, shaping_gamma, return_invariant,
                 rng):
        self.t = 0
        self.q = value_iteration(model, cfg.gamma)[1]

    def train(self, n_steps: int) -> None:
        raise RuntimeError("value iteration samples no transitions")

    def output_q(self) -> np.ndarray:
        return self.q

    def tables(self) -> dict[str, np.ndarray]:
        return {"q": self.q}

    def episodes(self) -> dict[str, np.ndarray]:
        return {"length": np.zeros(0), "return_active": np.zeros(0), "return_passive": np.zeros(0)}
