"""Tabular Q-learning, and Algorithm 1's active/passive pair, as one compiled kernel.

With shaping, two Q-tables see the same transitions (Algorithm 1): the **active** one is trained on the shaped
reward r + F and chooses the actions (ε-greedy); the **passive** one is trained off-policy on the true reward r and
is the level's output: its greedy policy is evaluated and its max-Q is the next level's potential. Without shaping
there is one table, trained on r, which both acts and is the output (plain Q-learning).

Schedules are linear in the training step t (paper appendix): α from ``learning_rate`` at t = 0 to
``learning_rate_end`` at ``total_steps``; ε from ``epsilon`` to ``epsilon_end`` at ``epsilon_decay_steps``, then
constant. Goal transitions are terminal (no bootstrap); the time limit is truncation (bootstrap), as the reference's
tabular learners did implicitly (made explicit here: docs/design.md §5. Terminated and truncated).

Transitions are sampled from the level's exact model (the same distribution as stepping the gymnasium env, see
tests/test_envs.py), which lets the whole loop run in numba: tens of millions of steps per second instead of ~10⁵
through a Python env loop (``python -m multinav bench tabular``).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np

from multinav.config import check
from multinav.envs.model import TabularModel
from multinav.shaping import shaping_term
from multinav.tabular.value_iteration import value_iteration

_shaping_term = numba.njit(cache=True)(shaping_term)  # the wrapper's F, compiled into the training loop


@dataclass
class QLearningConfig:
    """Tabular Q-learning; with shaping, the active/passive pair of Algorithm 1."""

    kind: ClassVar[str] = "q_learning"
    total_steps: int  # training env steps of this level
    gamma: float  # discount of the level (paper: 0.9 abstract, 0.98 grid)
    learning_rate: float = 0.1  # α at step 0
    learning_rate_end: float | None = None  # α at total_steps, linear in between; null = constant α
    epsilon: float = 1.0  # exploration ε at step 0 (of the acting learner)
    epsilon_end: float = 0.0  # ε reached at epsilon_decay_steps, constant afterwards
    epsilon_decay_steps: int | None = None  # null = total_steps
    passive: bool = True  # with shaping: train a passive learner on the true reward and output it (Algorithm 1)
    exploring_starts: bool = False  # start each training episode uniformly in a reachable state outside the sink
    value_from: typing.Literal["q_table", "empirical_model"] = "q_table"  # the output Q: the (passive) Q-table,
    # or value iteration on the model estimated from the level's own transitions (certainty equivalence)

    def validate(self, where: str) -> None:
        check(self.total_steps > 0, f"{where}.total_steps", f"must be > 0, got {self.total_steps}")
        check(0.0 < self.gamma <= 1.0, f"{where}.gamma", f"must be in (0, 1], got {self.gamma}")
        # Value iteration needs a discount below 1 to converge on a model with cycles.
        check(self.value_from == "q_table" or self.gamma < 1.0, f"{where}.value_from",
              f"empirical_model needs gamma < 1, got {self.gamma}")
        for name in ("learning_rate", "learning_rate_end"):
            value = getattr(self, name)
            check(value is None or 0.0 < value <= 1.0, f"{where}.{name}", f"must be in (0, 1], got {value}")
        for name in ("epsilon", "epsilon_end"):
            value = getattr(self, name)
            check(0.0 <= value <= 1.0, f"{where}.{name}", f"must be in [0, 1], got {value}")
        check(self.epsilon_decay_steps is None or self.epsilon_decay_steps > 0, f"{where}.epsilon_decay_steps",
              f"must be > 0, got {self.epsilon_decay_steps}")


@numba.njit(cache=True)
def sample_outcome(cdf_row: np.ndarray, u: float) -> int:
    k = 0
    while cdf_row[k] <= u:
        k += 1
    return k


@numba.njit(cache=True)
def argmax_random_ties(row: np.ndarray, rng) -> int:
    best, count, choice = row[0], 1, 0
    for a in range(1, row.shape[0]):
        if row[a] > best:
            best, count, choice = row[a], 1, a
        elif row[a] == best:
            count += 1
            if rng.random() * count < 1.0:  # reservoir sampling: uniform among the maxima
                choice = a
    return choice


@numba.njit(cache=True)
def _train(next_state, cdf, reward, terminal, start_cdf, time_limit,
           potential, shaping_gamma, return_invariant,
           q_act, q_out, two_learners, gamma,
           lr0, lr1, eps0, eps1, eps_steps, total_steps,
           t0, n_steps, episode, returns, log_len, log_ret_act, log_ret_out, n_logged, counts, rng):
    """Advance training by up to ``n_steps`` env steps from global step ``t0``; the episode carries over between
    calls. Returns the steps taken: fewer than ``n_steps`` when the ``log_*`` arrays are full (grow them, call again).
    ``counts[s, a, o]`` counts the transitions taken (outcome ``o`` of the model's row, i.e. one distinct
    (next state, reward, terminal) triple).

    ``episode`` = [state, steps in episode]; ``returns`` = [discounted shaped return, discounted true return,
    current discount] of the running episode; finished episodes are appended to the ``log_*`` arrays.
    """
    n_actions = q_act.shape[1]
    s, k = episode[0], episode[1]
    for t in range(t0, t0 + n_steps):
        if n_logged[0] == log_len.shape[0]:  # no room for an episode ending at this step
            episode[0], episode[1] = s, k
            return t - t0
        frac = t / total_steps
        lr = lr0 + (lr1 - lr0) * frac
        eps = eps1 if t >= eps_steps else eps0 + (eps1 - eps0) * (t / eps_steps)
        if rng.random() < eps:
            a = int(rng.random() * n_actions)
        else:
            a = argmax_random_ties(q_act[s], rng)
        o = sample_outcome(cdf[s, a], rng.random())
        counts[s, a, o] += 1
        s2, r, done = next_state[s, a, o], reward[s, a, o], terminal[s, a, o]
        k += 1
        truncated = (not done) and k >= time_limit
        phi2 = 0.0 if return_invariant and (done or truncated) else potential[s2]
        r_shaped = r + _shaping_term(potential[s], phi2, shaping_gamma)

        target = r_shaped if done else r_shaped + gamma * np.max(q_act[s2])
        q_act[s, a] += lr * (target - q_act[s, a])
        if two_learners:
            target = r if done else r + gamma * np.max(q_out[s2])
            q_out[s, a] += lr * (target - q_out[s, a])

        returns[0] += returns[2] * r_shaped
        returns[1] += returns[2] * r
        returns[2] *= gamma
        if done or truncated:
            i = n_logged[0]
            log_len[i], log_ret_act[i], log_ret_out[i] = k, returns[0], returns[1]
            n_logged[0] = i + 1
            returns[0], returns[1], returns[2] = 0.0, 0.0, 1.0
            s, k = sample_outcome(start_cdf, rng.random()), 0
        else:
            s = s2
    episode[0], episode[1] = s, k
    return n_steps


#: First capacity of a training-episode log; it doubles when full, so a level's memory follows the episodes it runs,
#: not its total_steps (a preallocated log of total_steps rows made total_steps: 1e12 ask for terabytes).
EPISODE_LOG_START = 4096


def episode_log(names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {name: np.zeros(EPISODE_LOG_START) for name in names}


def grown(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The log with twice the capacity, its rows kept."""
    return {name: np.concatenate([values, np.zeros(len(values))]) for name, values in log.items()}


class ChunkedTraining:
    """``train(n)`` of a compiled learner: its loop (:meth:`train_chunk`) stops early when the training-episode log
    is full; the log then doubles and training goes on, so a level's memory grows with its episodes only."""

    def train(self, n_steps: int) -> None:
        while n_steps:
            done = self.train_chunk(n_steps)
            self.t, n_steps = self.t + done, n_steps - done
            if n_steps:
                self.log = grown(self.log)

    def train_chunk(self, n_steps: int) -> int:
        """Up to ``n_steps`` steps of the compiled loop; the steps it ran."""
        raise NotImplementedError


class QLearning(ChunkedTraining):
    """The learner state of one level: tables, schedules, the running episode and the training-episode log."""

    def __init__(self, cfg: QLearningConfig, model: TabularModel, potential: np.ndarray | None,
                 shaping_gamma: float, return_invariant: bool, rng: np.random.Generator):
        self.cfg, self.model, self.rng = cfg, model, rng
        self.shaped = potential is not None
        self.potential = potential if self.shaped else np.zeros(model.n_states)
        self.shaping_gamma, self.return_invariant = shaping_gamma, return_invariant
        self.two_learners = self.shaped and cfg.passive
        shape = (model.n_states, model.n_actions)
        self.q_active = np.zeros(shape)
        self.q_passive = np.zeros(shape) if self.two_learners else self.q_active
        self.t = 0
        self.episode = np.array([sample_outcome(model.start_cdf, rng.random()), 0], dtype=np.int64)
        self.returns = np.array([0.0, 0.0, 1.0])
        self.log = episode_log(("length", "return_active", "return_passive"))
        self.n_logged = np.zeros(1, dtype=np.int64)
        self.counts = np.zeros(model.next_state.shape, dtype=np.int64)
        self._empirical: tuple[int, np.ndarray, np.ndarray] | None = None  # (t, V, Q) of the last estimate

    def train_chunk(self, n_steps: int) -> int:
        cfg, m = self.cfg, self.model
        lr1 = cfg.learning_rate if cfg.learning_rate_end is None else cfg.learning_rate_end
        return _train(m.next_state, m.cdf, m.reward, m.terminal, m.start_cdf, m.time_limit,
                      self.potential, self.shaping_gamma, self.return_invariant,
                      self.q_active, self.q_passive, self.two_learners, cfg.gamma,
                      cfg.learning_rate, lr1, cfg.epsilon, cfg.epsilon_end,
                      cfg.epsilon_decay_steps or cfg.total_steps, cfg.total_steps, self.t, n_steps, self.episode,
                      self.returns, self.log["length"], self.log["return_active"], self.log["return_passive"],
                      self.n_logged, self.counts, self.rng)

    def output_q(self) -> np.ndarray:
        """Q of the level's output: the passive table when there is one, else the single table; with
        ``value_from: empirical_model``, Q* of the model estimated from the transitions so far."""
        if self.cfg.value_from == "q_table":
            return self.q_passive
        if self._empirical is None or self._empirical[0] != self.t:
            # Warm-started from the previous estimate: the model changed little since, so few sweeps are needed.
            v0 = None if self._empirical is None else self._empirical[1]
            v, q = value_iteration(empirical_model(self.model, self.counts), self.cfg.gamma, v0=v0)
            self._empirical = (self.t, v, q)
        return self._empirical[2]

    def tables(self) -> dict[str, np.ndarray]:
        tables = {"active": self.q_active, "passive": self.q_passive} if self.two_learners else {"q": self.q_active}
        if self.cfg.value_from == "empirical_model":
            tables["counts"] = self.counts
        return tables

    def visits(self) -> np.ndarray:
        """Training steps taken from each state (the learner's record of which states it valued)."""
        return self.counts.sum(axis=(1, 2))

    def episodes(self) -> dict[str, np.ndarray]:
        """Per training episode: length, discounted return seen by the acting learner and by the output learner."""
        n = int(self.n_logged[0])
        return {name: values[:n] for name, values in self.log.items()}


def empirical_model(model: TabularModel, counts: np.ndarray) -> TabularModel:
    """The certainty-equivalence estimate of ``model`` from transition counts ``[S, A, K]`` over its outcomes.

    Each outcome of a model row is one distinct (next state, reward, terminal) triple, so counting outcomes is
    counting the observed transitions: P̂(o | s, a) = n(s, a, o) / n(s, a), with the observed reward and end. A
    state-action never tried leads nowhere and earns nothing (a terminal outcome of reward 0), so its Q̂ is 0:
    the estimate values only what the learner saw.
    """
    tried = counts.sum(axis=2)  # [S, A]
    prob = np.where(tried[..., None] > 0, counts / np.maximum(tried, 1)[..., None], 0.0)
    untried = tried == 0
    prob[untried, 0] = 1.0
    reward = np.where(untried[..., None], 0.0, model.reward)
    terminal = model.terminal | untried[..., None]
    return TabularModel(model.next_state, prob, reward, terminal, model.start, model.time_limit)
