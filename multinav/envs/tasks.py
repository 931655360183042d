"""Task automata and their product with a rooms MDP.

A task is a deterministic finite automaton (DFA) over fluents, the propositions that hold after a step: which room
the agent is in, and (office task) whether a door is closed, whether a person is in a room, and whether the agent
interacted. :class:`TaskProduct` composes any rooms env of multinav with a task; it is the only source of reward
(+1 when the automaton enters an accepting state, which ends the episode) and the same automaton, with the same
state numbering, is used at every level of a hierarchy, so potentials can be looked up by automaton state.

Tasks of the paper:

* :class:`ReachTask`: reach a room, ``<(!goal)*; goal>end`` (4-rooms: yellow; 8-rooms: gray).
* :class:`OfficeTask`: visit the two office rooms in order; at each, a closed door means "skip this room", and an open
  one means "enter, then interact (talk) on the next step if and only if a person is inside" (paper Fig. 5).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from multinav.envs.maps import COLOUR_NAMES
from multinav.envs.model import TabularModel


# ====================================================================================================== automata
@dataclass(frozen=True)
class Guard:
    """A conjunction of literals: every fluent of ``true`` holds and none of ``false`` does (empty: always true)."""

    true: frozenset[str] = frozenset()
    false: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, text: str) -> "Guard":
        """``"out1 & !closed"`` → Guard({out1}, {closed}); ``"true"`` → the empty conjunction."""
        literals = [lit.strip() for lit in text.split("&")] if text.strip() != "true" else []
        return cls(frozenset(lit for lit in literals if not lit.startswith("!")),
                   frozenset(lit[1:] for lit in literals if lit.startswith("!")))

    def holds(self, fluents: frozenset[str]) -> bool:
        return self.true <= fluents and self.false.isdisjoint(fluents)


@dataclass(frozen=True)
class DFA:
    """A complete DFA given by ordered guarded edges per state: the first guard that holds wins, none → ``sink``."""

    state_names: tuple[str, ...]
    initial: int
    accepting: frozenset[int]
    sink: int | None
    edges: tuple[tuple[tuple[Guard, int], ...], ...]

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def step(self, q: int, fluents: frozenset[str]) -> int:
        for guard, nxt in self.edges[q]:
            if guard.holds(fluents):
                return nxt
        if self.sink is None:
            raise ValueError(f"no edge of state {self.state_names[q]} matches {sorted(fluents)} and there is no sink")
        return self.sink

    @classmethod
    def from_table(cls, table: dict[str, list[tuple[str, str]]], initial: str, accepting: set[str],
                   sink: str | None) -> "DFA":
        """Build from ``{state: [(guard text, next state), ...]}``; states are numbered in the table's order."""
        names = tuple(table)
        index = {name: i for i, name in enumerate(names)}
        edges = tuple(tuple((Guard.parse(g), index[nxt]) for g, nxt in table[name]) for name in names)
        return cls(names, index[initial], frozenset(index[a] for a in accepting),
                   None if sink is None else index[sink], edges)


# ====================================================================================================== tasks
class Task(abc.ABC):
    """A task automaton with the fluents it reads, possibly depending on hidden variables drawn per episode."""

    dfa: DFA
    rooms: tuple[str, ...]  # room letters the task refers to (they must exist in the map)

    @abc.abstractmethod
    def sample_hidden(self, rng: np.random.Generator) -> Any:
        """Hidden variables of one episode (drawn at reset)."""

    @abc.abstractmethod
    def hidden_outcomes(self) -> list[tuple[Any, float]]:
        """The distribution of :meth:`sample_hidden` as (value, probability) pairs."""

    @abc.abstractmethod
    def fluents(self, letter: str, interacted: bool, hidden: Any) -> frozenset[str]:
        """Fluents true after a step that ends in room ``letter`` (``interacted``: the chosen action was interact)."""

    def fluent_outcomes(self, letter: str, interacted: bool) -> list[tuple[frozenset[str], float]]:
        """Distribution of :meth:`fluents` with the hidden variables marginalised (zero-probability sets dropped).

        The exact product model uses it as if the hidden variables were drawn afresh at every step. That gives the
        same episode distribution as drawing them once per episode only if the automaton reads each hidden variable
        at most once per episode, which holds for both tasks here (see :class:`OfficeTask`).
        """
        dist: dict[frozenset[str], float] = {}
        for hidden, p in self.hidden_outcomes():
            if p > 0:
                f = self.fluents(letter, interacted, hidden)
                dist[f] = dist.get(f, 0.0) + p
        return sorted(dist.items(), key=lambda item: sorted(item[0]))


class ReachTask(Task):
    """Reach the room ``goal``: ``<(!goal)*; goal>end`` over the colour names of the rooms (no hidden variables)."""

    def __init__(self, goal: str):
        self.goal = goal
        self.rooms = (goal,)
        self.goal_fluent = COLOUR_NAMES.get(goal, goal)
        self.dfa = DFA.from_table({
            "q0": [(f"!{self.goal_fluent}", "q0"), (self.goal_fluent, "qA")],
            "qA": [("true", "qS")],
            "qS": [("true", "qS")],
        }, initial="q0", accepting={"qA"}, sink="qS")

    def sample_hidden(self, rng: np.random.Generator) -> None:
        return None

    def hidden_outcomes(self) -> list[tuple[None, float]]:
        return [(None, 1.0)]

    def fluents(self, letter: str, interacted: bool, hidden: None) -> frozenset[str]:
        return frozenset({COLOUR_NAMES.get(letter, letter)})


class OfficeHidden(NamedTuple):
    """What the agent does not observe in the office task, drawn once per episode."""

    door1_closed: bool
    door2_closed: bool
    person1: bool
    person2: bool


class OfficeTask(Task):
    """The office task of the paper (Fig. 5): rooms 1 then 2, each skipped if its door is closed, else entered, and
    the agent must interact (talk) on the step right after entering iff a person is inside.

    Each room is a pair (entrance letter, inside letter). Fluents: ``out_i`` on the entrance of room i (plus
    ``closed`` if door i is closed this episode), ``in_i`` inside room i (plus ``person`` if a person is in room i),
    ``bip`` iff the chosen action is the env's interact action. Doors are not physical: a closed door only changes
    what the agent perceives on the entrance.

    Every hidden variable is read by the automaton at most once per episode: ``closed`` matters only on the edges
    out of q0 (door 1) and q4 (door 2), and ``person`` only out of q1 (person 1) and q5 (person 2); each of these
    states is left for good the first time its guard reads the variable, and no other edge reads it. So the exact
    model may marginalise the hidden variables step by step (:meth:`Task.fluent_outcomes`).
    """

    def __init__(self, room1: tuple[str, str] = ("r", "g"), room2: tuple[str, str] = ("b", "y"),
                 p_closed: float = 0.5, p_person: float = 0.5):
        for name, p in (("p_closed", p_closed), ("p_person", p_person)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        letters = (*room1, *room2)
        if len(letters) != 4 or len(set(letters)) != 4:
            raise ValueError(f"room1 and room2 must be two (entrance, inside) pairs of 4 distinct letters, got "
                             f"{list(room1)}, {list(room2)}")
        self.room1, self.room2 = tuple(room1), tuple(room2)
        self.p_closed, self.p_person = float(p_closed), float(p_person)
        self.rooms = letters
        # States and numbering of facts §2.2: q0..q7 = 0..7, qA = 8, qS = 9.
        self.dfa = DFA.from_table({
            "q0": [("!out1", "q0"), ("out1 & closed", "q4"), ("out1 & !closed", "q1")],
            "q1": [("!in1", "q1"), ("in1 & person", "q2"), ("in1 & !person", "q3")],
            "q2": [("bip", "q4"), ("!bip", "qS")],
            "q3": [("!bip", "q4"), ("bip", "qS")],
            "q4": [("!out2", "q4"), ("out2 & closed", "qA"), ("out2 & !closed", "q5")],
            "q5": [("!in2", "q5"), ("in2 & person", "q6"), ("in2 & !person", "q7")],
            "q6": [("bip", "qA"), ("!bip", "qS")],
            "q7": [("!bip", "qA"), ("bip", "qS")],
            "qA": [("true", "qS")],
            "qS": [("true", "qS")],
        }, initial="q0", accepting={"qA"}, sink="qS")

    def sample_hidden(self, rng: np.random.Generator) -> OfficeHidden:
        u = rng.random(4)
        return OfficeHidden(bool(u[0] < self.p_closed), bool(u[1] < self.p_closed),
                            bool(u[2] < self.p_person), bool(u[3] < self.p_person))

    def hidden_outcomes(self) -> list[tuple[OfficeHidden, float]]:
        def bern(p: float) -> list[tuple[bool, float]]:
            return [(True, p), (False, 1.0 - p)]
        return [(OfficeHidden(d1, d2, h1, h2), pd1 * pd2 * ph1 * ph2)
                for d1, pd1 in bern(self.p_closed) for d2, pd2 in bern(self.p_closed)
                for h1, ph1 in bern(self.p_person) for h2, ph2 in bern(self.p_person)]

    def fluents(self, letter: str, interacted: bool, hidden: OfficeHidden) -> frozenset[str]:
        (out1, in1), (out2, in2) = self.room1, self.room2
        true = {"bip"} if interacted else set()
        if letter == out1:
            true |= {"out1", "closed"} if hidden.door1_closed else {"out1"}
        elif letter == in1:
            true |= {"in1", "person"} if hidden.person1 else {"in1"}
        elif letter == out2:
            true |= {"out2", "closed"} if hidden.door2_closed else {"out2"}
        elif letter == in2:
            true |= {"in2", "person"} if hidden.person2 else {"in2"}
        return frozenset(true)


# ====================================================================================================== product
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
