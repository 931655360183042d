"""Potential-based reward shaping from the level above (the paper's biased MDP, Definition of M^b_i).

The potential of level i is Φ = V̂*_{i+1} ∘ φ_i and the shaping term F(s, a, s') = γΦ(s') − Φ(s). By default Φ is
*not* zeroed at episode end, so the shaped return differs from the true one by γⁿΦ(s_n) − Φ(s_0): the persistent
exploration bias the paper argues for. ``return_invariant=True`` is the variant of Grzes (2017) compared in Fig. 3:
Φ(s') = 0 at every episode end (goal or time limit).
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np


def shaping_term(phi_s: float, phi_next: float, gamma: float, done: bool, return_invariant: bool) -> float:
    """F = γΦ(s') − Φ(s), with Φ(s') = 0 at episode end only for return-invariant shaping."""
    if return_invariant and done:
        phi_next = 0.0
    return gamma * phi_next - phi_s


class ShapedReward(gym.Wrapper):
    """Adds potential-based shaping to any env whose observations the potential understands.

    The true reward is returned unchanged (the passive learner of Algorithm 1 trains on it) and the shaped reward
    r + F goes to ``info["shaped_reward"]`` (the active learner trains on it), so one stream of transitions feeds
    both learners.
    """

    def __init__(self, env: gym.Env, potential: Callable[[Any], float], gamma: float, return_invariant: bool = False):
        super().__init__(env)
        self.potential, self.gamma, self.return_invariant = potential, gamma, return_invariant
        self._phi = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._phi = float(self.potential(obs))
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi_next = float(self.potential(obs))
        info = dict(info, shaped_reward=reward + shaping_term(
            self._phi, phi_next, self.gamma, terminated or truncated, self.return_invariant))
        self._phi = phi_next
        return obs, reward, terminated, truncated, info


def tabulate_potential(potential: Callable[[Any], float], product_env: Any) -> np.ndarray:
    """Φ by state id of a tabular product env: what the compiled tabular learners look up."""
    return np.array([potential(product_env.observation(s)) for s in range(product_env.model.n_states)])
