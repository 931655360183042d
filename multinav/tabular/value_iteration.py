"""Exact dynamic programming on a :class:`~multinav.envs.model.TabularModel`.

The optimum is the infinite-horizon discounted one (terminal transitions do not bootstrap; the time limit is
truncation), which is what the learners estimate. Policies are evaluated exactly: discounted value, and, under the
model's time limit, expected episode length and success probability, the paper's evaluation measures.
"""

from __future__ import annotations

import numpy as np

from multinav.envs.model import TabularModel


def value_iteration(model: TabularModel, gamma: float, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Optimal values ``V* [S]`` and ``Q* [S, A]``, iterated from 0 until the largest change is below ``tol`` (so
    the error is at most tol·γ/(1 − γ))."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    expected_reward = (model.prob * model.reward).sum(axis=2)  # [S, A]
    weight = model.prob * gamma * ~model.terminal  # [S, A, K]
    v = np.zeros(model.n_states)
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


def expected_length(model: TabularModel, policy: np.ndarray) -> float:
    """Expected episode length from the start distribution: an episode ends at a terminal transition or after
    ``time_limit`` steps (finite-horizon recursion L_t = 1 + Σ P·(not terminal)·L_{t−1}, L_0 = 0)."""
    next_state, prob, _, terminal = _under_policy(model, policy)
    go_on = prob * ~terminal
    length = np.zeros(model.n_states)
    for _ in range(model.time_limit):
        length = 1.0 + (go_on * length[next_state]).sum(axis=1)
    return float(model.start @ length)


def success_probability(model: TabularModel, policy: np.ndarray) -> float:
    """Probability of a terminal transition within ``time_limit`` steps from the start distribution."""
    next_state, prob, _, terminal = _under_policy(model, policy)
    now, go_on = (prob * terminal).sum(axis=1), prob * ~terminal
    success = np.zeros(model.n_states)
    for _ in range(model.time_limit):
        success = now + (go_on * success[next_state]).sum(axis=1)
    return float(model.start @ success)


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
