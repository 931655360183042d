"""The exact model of a finite episodic MDP over integer state ids.

Every tabular env of multinav exposes one (``env.unwrapped.model`` for the bare dynamics, ``product.model`` for the
product with a task), so value iteration gives the exact optimum, any greedy policy can be evaluated exactly, and the
tabular learners can sample transitions from arrays at compiled speed with the same distribution as ``env.step``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class TabularModel:
    """Next-state distribution, reward and termination per (state, action), padded to K outcomes.

    ``prob[s, a]`` sums to 1; padding outcomes have probability 0. ``terminal`` marks transitions that end the
    episode (terminated: no bootstrap); the time limit is truncation and lives in ``time_limit``.
    """

    next_state: np.ndarray  # int64 [S, A, K]
    prob: np.ndarray  # float64 [S, A, K]
    reward: np.ndarray  # float64 [S, A, K]
    terminal: np.ndarray  # bool [S, A, K]
    start: np.ndarray  # float64 [S], start-state distribution
    time_limit: int  # episode length after which the episode is truncated

    def __post_init__(self) -> None:
        shape = self.next_state.shape
        if len(shape) != 3 or any(a.shape != shape for a in (self.prob, self.reward, self.terminal)):
            raise ValueError("model arrays must all have shape [S, A, K]")
        if self.start.shape != (shape[0],):
            raise ValueError("start distribution must have shape [S]")
        if not np.allclose(self.prob.sum(axis=2), 1.0):
            raise ValueError("next-state probabilities do not sum to 1")

    @property
    def n_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def n_actions(self) -> int:
        return self.next_state.shape[1]

    @cached_property
    def cdf(self) -> np.ndarray:
        """Cumulative outcome probabilities, for sampling by inverse CDF (last entry forced to 1)."""
        cdf = np.cumsum(self.prob, axis=2)
        cdf[..., -1] = 1.0
        return cdf

    @cached_property
    def start_cdf(self) -> np.ndarray:
        """Cumulative start distribution, for sampling the first state by inverse CDF."""
        cdf = np.cumsum(self.start)
        cdf[-1] = 1.0
        return cdf

    @cached_property
    def reachable(self) -> np.ndarray:
        """bool [S]: the states an episode can be in, from the start distribution through non-terminal outcomes of
        positive probability under some actions (a terminal outcome ends the episode, so its next state is not
        reached as a state to act from)."""
        live = (self.prob > 0) & ~self.terminal
        seen = self.start > 0
        frontier = np.flatnonzero(seen)
        while frontier.size:
            successors = np.unique(self.next_state[frontier][live[frontier]])
            frontier = successors[~seen[successors]]
            seen[frontier] = True
        return seen

    def with_start(self, start: np.ndarray) -> "TabularModel":
        """The same dynamics with another start distribution."""
        return TabularModel(self.next_state, self.prob, self.reward, self.terminal, np.asarray(start, dtype=float),
                            self.time_limit)

    @classmethod
    def from_outcomes(cls, outcomes: list[list[dict]], start: np.ndarray, time_limit: int) -> "TabularModel":
        """Build from ``outcomes[s][a] = {(next_state, reward, terminal): probability}``, merging duplicates."""
        n_states, n_actions = len(outcomes), len(outcomes[0])
        width = max(len(o) for row in outcomes for o in row)
        next_state = np.zeros((n_states, n_actions, width), dtype=np.int64)
        prob = np.zeros((n_states, n_actions, width))
        reward = np.zeros((n_states, n_actions, width))
        terminal = np.zeros((n_states, n_actions, width), dtype=bool)
        for s, row in enumerate(outcomes):
            for a, dist in enumerate(row):
                for k, ((s2, r, done), p) in enumerate(sorted(dist.items())):
                    next_state[s, a, k], reward[s, a, k], terminal[s, a, k], prob[s, a, k] = s2, r, done, p
                # Padding repeats the first outcome with probability 0, so sampling never lands on garbage.
                for k in range(len(dist), width):
                    next_state[s, a, k], reward[s, a, k], terminal[s, a, k] = next_state[s, a, 0], reward[s, a, 0], terminal[s, a, 0]
        return cls(next_state, prob, reward, terminal, np.asarray(start, dtype=float), time_limit)
