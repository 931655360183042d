"""Potential-based reward shaping from the level above (the paper's biased MDP, Definition of M^b_i).

The potential of level i is Φ = V̂*_{i+1} ∘ φ_i and the shaping term F(s, a, s') = γΦ(s') − Φ(s). By default Φ is
*not* zeroed at episode end, so the shaped return differs from the true one by γⁿΦ(s_n) − Φ(s_0): the persistent
exploration bias the paper argues for. ``return_invariant=True`` is the variant of Grzes (2017) compared in Fig. 3:
Φ(s') = 0 at every episode end (goal or time limit).

One function builds every shaped level, :func:`shape_level`: the registered ids (``gymnasium.make(id,
shaping={...})``, Ray's ``env_config["shaping"]``, through :func:`multinav.run_potential.shape_from_run`), the deep trainer, and the tabular
kernel (which reads the potential table, γ and the return-invariant flag off the wrapper it returns), so what we
train on and what a third-party learner gets cannot drift apart.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from multinav.envs.product import TaskProduct

#: What ``step`` returns as the reward: r + F (a learner trained on the shaped level) or r (Algorithm 1's stream,
#: whose active learner reads r + F from ``info``).
REWARDS = ("shaped", "true")


def shaping_term(phi_s: float, phi_next: float, gamma: float) -> float:
    """F = γΦ(s') − Φ(s), the one definition of the shaping term (the shaping wrapper here, compiled into tabular
    Q-learning). ``phi_next`` is Φ of the state reached, 0 at an episode's end for return-invariant shaping only."""
    return gamma * phi_next - phi_s


class PotentialError(ValueError):
    """Φ was not finite on a state: one line naming it (a NaN reward would otherwise poison every update after)."""


def describe_state(obs: Any) -> str:
    """An observation on one line (arrays as lists), for errors."""
    if isinstance(obs, dict):
        return "{" + ", ".join(f"{k!r}: {describe_state(v)}" for k, v in obs.items()) + "}"
    return repr(obs.tolist() if isinstance(obs, np.ndarray) else obs)


class ShapedReward(gym.Wrapper):
    """Adds potential-based shaping to any env whose observations the potential understands.

    ## Rewards

    With ``reward="shaped"`` ``step`` returns r + F, so any gymnasium learner trains on the shaped level; with
    ``reward="true"`` (the default) it returns r, as the passive learner of Algorithm 1 needs, and the active one
    reads r + F from ``info``, so one stream of transitions feeds both learners.

    ## Info

    ``reset``: ``potential`` = Φ(s_0). ``step``: ``potential`` = the Φ(s') used in F (0 at episode end if
    return-invariant), ``shaping`` = F, ``true_reward`` = r, ``shaped_reward`` = r + F; so the step reward of the
    shaped level is ``true_reward + gamma * potential − potential of the previous step`` exactly.

    ``potential`` is Φ on the wrapped env's observations, or a source with ``on(env)`` giving it, such as a finished
    run's level (:func:`multinav.run_potential.potential_from_run`), composed there with the mapping from this env
    to that level.
    """

    def __init__(self, env: gym.Env, potential: "Callable[[Any], float]", gamma: float,
                 return_invariant: bool = False, reward: str = "true"):
        super().__init__(env)
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {list(REWARDS)}, got {reward!r}")
        if hasattr(potential, "on"):  # a potential source, not Φ itself
            potential = potential.on(env)
        self.potential, self.gamma, self.return_invariant, self.reward = potential, gamma, return_invariant, reward
        self._phi = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._phi = self.phi(obs)
        return obs, {**info, "potential": self._phi}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = terminated or truncated
        phi_next = 0.0 if self.return_invariant and done else self.phi(obs)
        f = shaping_term(self._phi, phi_next, self.gamma)
        shaped = reward + f
        info = {**info, "potential": phi_next, "shaping": f, "true_reward": reward, "shaped_reward": shaped}
        self._phi = phi_next
        return obs, shaped if self.reward == "shaped" else reward, terminated, truncated, info

    def resume(self, obs: Any) -> None:
        """Continue a running episode at ``obs`` (an inner env restored from a checkpoint): Φ(s) of that state."""
        self._phi = self.phi(obs)

    def phi(self, obs: Any) -> float:
        """Φ(obs), refused unless finite (:class:`PotentialError`)."""
        value = float(self.potential(obs))
        if not math.isfinite(value):
            raise PotentialError(f"the potential is {value} on the state {describe_state(obs)}: it must be finite")
        return value

    def potential_table(self) -> np.ndarray:
        """Φ by state id of the wrapped tabular product env: what the compiled tabular learners look up."""
        return tabulate_potential(self.potential, product_of(self.env))


def tabulate_potential(potential: Callable[[Any], float], product_env: Any) -> np.ndarray:
    """Φ by state id of a tabular product env."""
    return np.array([potential(product_env.observation(s)) for s in range(product_env.model.n_states)])


def shape_level(env: gym.Env, potential: "Callable[[Any], float]", shaping: Any, level_gamma: float,
                reward: str = "true") -> ShapedReward:
    """The shaped level: ``env`` with Φ, γ = ``shaping.gamma`` (null: ``level_gamma``) and ``shaping``'s
    return-invariant flag. ``shaping`` is a level's :class:`~multinav.config.ShapingConfig` or a registered id's
    :class:`~multinav.run_potential.EnvShapingConfig`."""
    gamma = level_gamma if shaping.gamma is None else shaping.gamma
    return ShapedReward(env, potential, gamma, return_invariant=shaping.return_invariant, reward=reward)


def product_of(env: gym.Env) -> Any:
    """The :class:`~multinav.envs.product.TaskProduct` inside ``env``'s wrappers (gymnasium 1.x wrappers do not
    forward attributes such as ``task`` or ``model``)."""

    return find_wrapper(env, TaskProduct)


def find_wrapper(env: gym.Env, cls: type) -> Any:
    """The outermost ``cls`` in ``env``'s chain of wrappers (``env`` itself included)."""
    inner = env
    while not isinstance(inner, cls):
        if not isinstance(inner, gym.Wrapper):
            raise TypeError(f"{env} has no {cls.__name__} inside")
        inner = inner.env
    return inner
