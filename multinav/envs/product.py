"""The product of a rooms env with a task automaton (:class:`TaskProduct`), and its exact model."""

from __future__ import annotations

from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from multinav.envs.model import TabularModel
from multinav.envs.tasks import Task


class TaskProduct(gym.Wrapper):
    """The product of a rooms env with a task automaton.

    ## Description

    After each step of the inner env the automaton reads the fluents of the new observation's room and of the
    chosen action (``task.fluents(env.room_letter(obs), action == env.interact_action, hidden)``). On reset the
    automaton is set to its initial state without reading the initial observation, and the task's hidden variables
    are drawn from the inner env's ``np_random``.

    ## Action Space

    The inner env's.

    ## Observation

    The inner observation extended with the automaton state q: inner ``Discrete(n)`` → ``MultiDiscrete([n, |Q|])``
    (``[obs, q]``); inner ``MultiDiscrete(nvec)`` → ``MultiDiscrete([*nvec, |Q|])``; inner ``Box`` →
    ``Dict(state=Box, automaton=Discrete(|Q|))``. ``info`` carries ``automaton_state`` and ``fluents``.

    ## Rewards

    The inner reward (0 for the rooms envs) plus 1.0 when the automaton enters an accepting state.

    ## Termination

    Terminated when the automaton enters an accepting state. Entering the failure sink does not end the episode.
    Truncation comes from the inner env's time limit (False when terminated).

    ## Registered ids

    The composed ids of :mod:`multinav.envs.registration` (``multinav/Rooms8Grid-v0``, ...).
    """

    def __init__(self, env: gym.Env, task: Task):
        super().__init__(env)
        self.task = task
        n_q = task.dfa.n_states
        inner = env.observation_space
        if isinstance(inner, spaces.Discrete) and inner.start == 0:
            self.observation_space = spaces.MultiDiscrete([inner.n, n_q])
        elif isinstance(inner, spaces.MultiDiscrete) and inner.nvec.ndim == 1 and not inner.start.any():
            self.observation_space = spaces.MultiDiscrete([*inner.nvec, n_q])
        elif isinstance(inner, spaces.Box):
            self.observation_space = spaces.Dict({"state": inner, "automaton": spaces.Discrete(n_q)})
        else:
            raise TypeError(f"TaskProduct does not support observation space {inner}")
        self.automaton_state = task.dfa.initial
        self.hidden: Any = None  # this episode's hidden variables of the task

    # ------------------------------------------------------------------------------------- delegated rooms API
    @property
    def rooms_map(self):
        return self.env.unwrapped.rooms_map

    @property
    def interact_action(self) -> int | None:
        return self.env.unwrapped.interact_action

    def room_letter(self, obs: Any) -> str:
        return self.env.unwrapped.room_letter(self._split(obs)[0])

    # ------------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.hidden = self.task.sample_hidden(self.env.unwrapped.np_random)
        self.automaton_state = self.task.dfa.initial
        return self._compose(obs, self.automaton_state), {**info, "automaton_state": self.automaton_state,
                                                          "fluents": frozenset()}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        interacted = self.interact_action is not None and int(action) == self.interact_action
        fluents = self.task.fluents(self.env.unwrapped.room_letter(obs), interacted, self.hidden)
        dfa = self.task.dfa
        entered = self.automaton_state not in dfa.accepting
        self.automaton_state = dfa.step(self.automaton_state, fluents)
        if entered and self.automaton_state in dfa.accepting:
            reward, terminated = reward + 1.0, True
        info = {**info, "automaton_state": self.automaton_state, "fluents": fluents}
        return (self._compose(obs, self.automaton_state), float(reward), bool(terminated),
                bool(truncated and not terminated), info)

    def render(self):
        text = self.env.render()
        if isinstance(text, str):
            return f"{text}\nautomaton: {self.task.dfa.state_names[self.automaton_state]}"
        return text

    # ------------------------------------------------------------------------------------- observations
    def _compose(self, obs: Any, q: int) -> Any:
        if isinstance(self.observation_space, spaces.Dict):
            return {"state": obs, "automaton": int(q)}
        return np.append(np.asarray(obs, dtype=np.int64), np.int64(q))

    def _split(self, obs: Any) -> tuple[Any, int]:
        """(inner observation, automaton state) of a product observation."""
        if isinstance(obs, dict):
            return obs["state"], int(obs["automaton"])
        obs = np.asarray(obs)
        inner = int(obs[0]) if isinstance(self.env.observation_space, spaces.Discrete) else obs[:-1]
        return inner, int(obs[-1])

    def state_id(self, obs: Any) -> int:
        """Id of a product observation in :attr:`model`: ``inner_id * |Q| + q``."""
        inner, q = self._split(obs)
        return self.env.unwrapped.state_id(inner) * self.task.dfa.n_states + q

    def observation(self, state_id: int) -> Any:
        """The product observation of a model state id."""
        inner_id, q = divmod(int(state_id), self.task.dfa.n_states)
        return self._compose(self.env.unwrapped.observation(inner_id), q)

    # ------------------------------------------------------------------------------------- exact model
    @cached_property
    def model(self) -> TabularModel:
        """Exact product model over ids ``inner_id * |Q| + q`` (hidden variables marginalised).

        Out of an accepting product state every action is an absorbing, terminal self-loop with reward 0 (the
        episode has ended there). Start: the inner start distribution with the automaton's initial state.
        """
        base = self.env.unwrapped
        inner: TabularModel = base.model
        dfa, task = self.task.dfa, self.task
        n_s, n_a, _ = inner.next_state.shape
        n_q = dfa.n_states

        # Automaton outcome table per (room letter, interacted, q): distinct next states with probabilities.
        letters = sorted({base.room_letter(base.observation(s)) for s in range(n_s)})
        problem = task.exact_model_problem(tuple(letters))
        if problem is not None:
            raise ValueError(f"no exact model of this product: {problem}")
        letter_of = np.array([letters.index(base.room_letter(base.observation(s))) for s in range(n_s)])
        table: dict[tuple[int, int, int], dict[int, float]] = {}
        for li, letter in enumerate(letters):
            for b in (0, 1):
                outcomes = task.fluent_outcomes(letter, bool(b))
                for q in range(n_q):
                    dist = table.setdefault((li, b, q), {})
                    for fluents, p in outcomes:
                        q2 = dfa.step(q, fluents)
                        dist[q2] = dist.get(q2, 0.0) + p
        width = max(len(d) for d in table.values())
        next_q = np.zeros((len(letters), 2, n_q, width), dtype=np.int64)
        prob_q = np.zeros((len(letters), 2, n_q, width))
        for (li, b, q), dist in table.items():
            items = sorted(dist.items())
            # Padding repeats the first outcome with probability 0.
            items += [(items[0][0], 0.0)] * (width - len(items))
            next_q[li, b, q], prob_q[li, b, q] = zip(*items)

        interacted = np.zeros(n_a, dtype=np.int64)
        if self.interact_action is not None:
            interacted[self.interact_action] = 1
        ns = inner.next_state  # [S, A, K]
        li, bi = letter_of[ns], np.broadcast_to(interacted[None, :, None], ns.shape)
        # [S, A, K, Q, M] → [S, Q, A, K, M] → [S·Q, A, K·M]
        nq = next_q[li, bi].transpose(0, 3, 1, 2, 4)
        pq = prob_q[li, bi].transpose(0, 3, 1, 2, 4)

        def expand(x: np.ndarray) -> np.ndarray:
            return x[:, None, :, :, None]

        shape = (n_s * n_q, n_a, -1)
        accept = np.isin(nq, list(dfa.accepting))
        next_state = (expand(ns) * n_q + nq).reshape(shape)
        prob = (expand(inner.prob) * pq).reshape(shape)
        reward = (expand(inner.reward) + accept).reshape(shape)
        terminal = (expand(inner.terminal) | accept).reshape(shape)

        for qa in dfa.accepting:
            rows = np.arange(n_s) * n_q + qa
            next_state[rows] = rows[:, None, None]
            prob[rows], reward[rows], terminal[rows] = 0.0, 0.0, True
            prob[rows, :, 0] = 1.0
        start = np.zeros(n_s * n_q)
        start[np.arange(n_s) * n_q + dfa.initial] = inner.start
        return TabularModel(next_state, prob, reward, terminal, start, inner.time_limit)
