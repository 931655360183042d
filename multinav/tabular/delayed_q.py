"""Delayed Q-learning (Strehl, Li, Wiewiora, Langford, Littman, ICML 2006), the paper's unshaped PAC baseline.

The algorithm exactly as the original's pseudo-code, not the reference's (docs/reference.md §Delayed Q-learning):

* Q(s,a) ← R_max/(1−γ) (optimistic), U(s,a) ← 0, l(s,a) ← 0, t(s,a) ← 0, LEARN(s,a) ← true, t* ← 0;
* at each step t = 1, 2, …: a = argmax_a Q(s,·); if LEARN(s,a), add the sample r + γ max Q(s',·) to U(s,a) and
  count it in l(s,a); at the m-th sample **attempt an update**: if Q(s,a) − U/m ≥ 2ε1 then Q(s,a) ← U/m + ε1 and
  t* ← t (the time of the last successful update), else if t(s,a) ≥ t* then LEARN(s,a) ← false; in both cases
  t(s,a) ← t (the time of this attempt), U ← 0, l ← 0. If LEARN(s,a) is false and t(s,a) < t*, some Q changed
  since the pair's last attempt, so LEARN(s,a) ← true (the sample itself is not used).

The reference sets t(s,a) ← t *before* comparing it with t*, so every failed attempt stopped learning; here a failed
attempt stops learning only if no Q value changed since that pair's previous attempt, as in the original.

Goal transitions are terminal (U gets r alone); the time limit is truncation (U bootstraps), as in Q-learning. There
is no ε-greedy exploration: optimism explores. Transitions are sampled from the level's exact model in numba, like
:mod:`multinav.tabular.q_learning`, whose sampling and tie-breaking kernels this module reuses.

If ``m`` is null it is the PAC value of the original's Theorem 1,
m = ⌈ln(3|S||A|(1 + |S||A|κ)/δ) / (2ε1²(1−γ)²)⌉ with κ = 1/((1−γ)ε1) and |S| the number of product states; δ is
used only there. The paper found that m far too large to compete and used m = 15 (appendix, Hyper-parameter
selection).

ε1 sets the resolution: an attempt succeeds only if it lowers Q by ≥ 2ε1, so a zero-reward cycle is never lowered
below ≈ 2ε1/(1−γ). On a reach task (reward 1 at the goal, V* ≤ 1) that must be well below V*: at γ = 0.98 the
paper's ε1 = 0.01 gives 1.0 and the greedy policy may keep preferring cycles; the reference escaped this only
because its goal rows kept Q = 1/(1−γ) (docs/reference.md §Delayed Q-learning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np

from multinav.config import check
from multinav.envs.model import TabularModel
from multinav.tabular.q_learning import ChunkedTraining, argmax_random_ties, episode_log, sample_outcome


@dataclass
class DelayedQConfig:
    """Delayed Q-learning (Strehl et al. 2006); an unshaped baseline."""

    kind: ClassVar[str] = "delayed_q"
    total_steps: int  # training env steps of this level
    gamma: float  # discount of the level (paper: 0.98 grid)
    epsilon1: float  # ε1: an attempted update succeeds if it lowers Q by at least 2ε1; Q ← U/m + ε1
    delta: float = 0.1  # δ: failure probability of the PAC bound; only used to compute m when m is null
    r_max: float = 1.0  # largest reward; Q starts at r_max/(1−γ) unless q_init says otherwise
    m: int | None = None  # samples per attempted update; null = the PAC formula (paper: 15)
    q_init: float | None = None  # optimistic initial Q; null = r_max/(1−γ) as the original; r_max is the tight
    # bound for a goal MDP, whose only reward (≤ r_max) comes once, at the goal
    exploring_starts: bool = False  # start each training episode uniformly in a reachable state outside the sink

    def validate(self, where: str) -> None:
        check(self.total_steps > 0, f"{where}.total_steps", f"must be > 0, got {self.total_steps}")
        # γ = 1 would make the optimistic initial value r_max/(1−γ) infinite.
        check(0.0 < self.gamma < 1.0, f"{where}.gamma", f"must be in (0, 1), got {self.gamma}")
        check(self.epsilon1 > 0.0, f"{where}.epsilon1", f"must be > 0, got {self.epsilon1}")
        check(0.0 < self.delta < 1.0, f"{where}.delta", f"must be in (0, 1), got {self.delta}")
        check(self.r_max > 0.0, f"{where}.r_max", f"must be > 0, got {self.r_max}")
        check(self.m is None or self.m > 0, f"{where}.m", f"must be > 0, got {self.m}")
        check(self.q_init is None or self.q_init >= self.r_max, f"{where}.q_init",
              f"must be ≥ r_max to be optimistic, got {self.q_init}")


def pac_m(n_states: int, n_actions: int, gamma: float, epsilon1: float, delta: float) -> int:
    """The original's m = ⌈ln(3|S||A|(1 + |S||A|κ)/δ) / (2ε1²(1−γ)²)⌉, κ = 1/((1−γ)ε1)."""
    sa = n_states * n_actions
    kappa = 1.0 / ((1.0 - gamma) * epsilon1)
    return math.ceil(math.log(3.0 * sa * (1.0 + sa * kappa) / delta) / (2.0 * epsilon1 ** 2 * (1.0 - gamma) ** 2))


@numba.njit(cache=True)
def _train(next_state, cdf, reward, terminal, start_cdf, time_limit,
           q, u, l, attempt_time, learn, t_star, gamma, m, epsilon1,
           t0, n_steps, episode, returns, log_len, log_ret, n_logged, rng):
    """Advance training by up to ``n_steps`` env steps from global step ``t0``; the episode carries over between
    calls. Returns the steps taken: fewer than ``n_steps`` when ``log_len`` / ``log_ret`` are full.

    ``t_star`` = [t*]; ``episode`` = [state, steps in episode]; ``returns`` = [discounted true return, current
    discount] of the running episode; finished episodes are appended to ``log_len`` / ``log_ret``.
    """
    s, k = episode[0], episode[1]
    for step in range(t0, t0 + n_steps):
        if n_logged[0] == log_len.shape[0]:  # no room for an episode ending at this step
            episode[0], episode[1] = s, k
            return step - t0
        # The original counts t = 1, 2, …: a success at the first step must be later than the initial t(s,a) = 0.
        t = step + 1
        # The original leaves ties open; lowest-index tie-breaking would always pick action 0 on the all-equal
        # optimistic table, so every state would first exhaust action 0's m samples. Uniform ties from the run's
        # stream make the visiting order of untried actions random instead.
        a = argmax_random_ties(q[s], rng)
        o = sample_outcome(cdf[s, a], rng.random())
        s2, r, done = next_state[s, a, o], reward[s, a, o], terminal[s, a, o]
        k += 1
        truncated = (not done) and k >= time_limit

        if learn[s, a]:
            u[s, a] += r if done else r + gamma * np.max(q[s2])
            l[s, a] += 1
            if l[s, a] == m:  # attempted update
                if q[s, a] - u[s, a] / m >= 2.0 * epsilon1:
                    q[s, a] = u[s, a] / m + epsilon1
                    t_star[0] = t
                elif attempt_time[s, a] >= t_star[0]:  # no Q changed since this pair's previous attempt
                    learn[s, a] = False
                attempt_time[s, a] = t
                u[s, a] = 0.0
                l[s, a] = 0
        elif attempt_time[s, a] < t_star[0]:
            learn[s, a] = True

        returns[0] += returns[1] * r
        returns[1] *= gamma
        if done or truncated:
            i = n_logged[0]
            log_len[i], log_ret[i] = k, returns[0]
            n_logged[0] = i + 1
            returns[0], returns[1] = 0.0, 1.0
            s, k = sample_outcome(start_cdf, rng.random()), 0
        else:
            s = s2
    episode[0], episode[1] = s, k
    return n_steps


class DelayedQ(ChunkedTraining):
    """The learner state of one level: Q, U, l, t(s,a), LEARN, t*, the running episode and the episode log."""

    def __init__(self, cfg: DelayedQConfig, model: TabularModel, potential: np.ndarray | None,
                 shaping_gamma: float, return_invariant: bool, rng: np.random.Generator):
        if potential is not None:
            raise ValueError("delayed_q is an unshaped baseline: it takes no potential")
        self.cfg, self.model, self.rng = cfg, model, rng
        self.m = cfg.m if cfg.m is not None else pac_m(model.n_states, model.n_actions, cfg.gamma, cfg.epsilon1,
                                                       cfg.delta)
        shape = (model.n_states, model.n_actions)
        self.q = np.full(shape, cfg.r_max / (1.0 - cfg.gamma) if cfg.q_init is None else cfg.q_init)
        self.u = np.zeros(shape)
        self.l = np.zeros(shape, dtype=np.int64)
        self.attempt_time = np.zeros(shape, dtype=np.int64)  # t(s,a): time of the pair's last attempted update
        self.learn = np.ones(shape, dtype=np.bool_)
        self.t_star = np.zeros(1, dtype=np.int64)  # t*: time of the last successful update
        self.t = 0
        self.episode = np.array([sample_outcome(model.start_cdf, rng.random()), 0], dtype=np.int64)
        self.returns = np.array([0.0, 1.0])
        self.log = episode_log(("length", "return"))
        self.n_logged = np.zeros(1, dtype=np.int64)

    def train_chunk(self, n_steps: int) -> int:
        cfg, model = self.cfg, self.model
        return _train(model.next_state, model.cdf, model.reward, model.terminal, model.start_cdf,
                      model.time_limit, self.q, self.u, self.l, self.attempt_time, self.learn, self.t_star,
                      cfg.gamma, self.m, cfg.epsilon1, self.t, n_steps, self.episode, self.returns,
                      self.log["length"], self.log["return"], self.n_logged, self.rng)

    def output_q(self) -> np.ndarray:
        return self.q

    def tables(self) -> dict[str, np.ndarray]:
        return {"q": self.q}

    def episodes(self) -> dict[str, np.ndarray]:
        """Per training episode: length and discounted true return (the acting and the output learner are one)."""
        n = int(self.n_logged[0])
        ret = self.log["return"][:n]
        return {"length": self.log["length"][:n], "return_active": ret, "return_passive": ret}
