"""Task automata and their product with a rooms MDP.

A task is a deterministic finite automaton (DFA) over fluents, the propositions that hold after a step, given by a
fluent set: ``rooms`` (the colour name of the room the agent is in) or ``office`` (which office room or entrance,
whether its door is closed or a person is inside, and whether the agent interacted). A task is usually an LTLf or
LDLf formula compiled to its minimal DFA (:func:`make_task`, :mod:`multinav.envs.logic`). :class:`TaskProduct`
composes any rooms env of multinav with a task; it is the only source of reward (+1 when the automaton enters an
accepting state, which ends the episode) and the same automaton, with the same state numbering, is used at every
level of a hierarchy, so potentials can be looked up by automaton state.

Tasks of the paper, hand-coded (docs/reference.md §Automata) and recognised in their formulas (same page,
§Formulas):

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
    """A complete DFA over the interpretations of its atoms, stepped by table lookup.

    ``delta[q][k]`` is the successor of state q under interpretation k, where bit j of k is ``atoms[j]``; fluents
    that are not atoms do not matter. ``sink`` is the failure sink (rejecting, loops on everything), if any.
    """

    atoms: tuple[str, ...]
    delta: tuple[tuple[int, ...], ...]
    initial: int
    accepting: frozenset[int]
    sink: int | None
    state_names: tuple[str, ...]

    @property
    def n_states(self) -> int:
        return len(self.delta)

    @cached_property
    def _bits(self) -> dict[str, int]:
        return {atom: 1 << j for j, atom in enumerate(self.atoms)}

    def interpretation(self, fluents: frozenset[str]) -> int:
        """The index k of a set of true fluents."""
        bits = self._bits
        return sum(bits[f] for f in fluents if f in bits)

    def step(self, q: int, fluents: frozenset[str]) -> int:
        return self.delta[q][self.interpretation(fluents)]

    @classmethod
    def from_table(cls, table: dict[str, list[tuple[str, str]]], initial: str, accepting: set[str],
                   sink: str | None) -> "DFA":
        """Build from ``{state: [(guard text, next state), ...]}``: the first guard that holds wins, none → ``sink``.

        States are numbered in the table's order; atoms are the fluents the guards name, sorted (as a compiled
        formula's). An interpretation that no guard takes, without a sink, is a ValueError.
        """
        names = tuple(table)
        index = {name: i for i, name in enumerate(names)}
        guards = {name: [(Guard.parse(g), index[nxt]) for g, nxt in table[name]] for name in names}
        atoms = tuple(sorted({f for edges in guards.values() for g, _ in edges for f in g.true | g.false}))
        delta = []
        for name in names:
            row = []
            for k in range(1 << len(atoms)):
                fluents = frozenset(a for j, a in enumerate(atoms) if k >> j & 1)
                nxt = next((t for g, t in guards[name] if g.holds(fluents)), None if sink is None else index[sink])
                if nxt is None:
                    raise ValueError(f"no edge of state {name} matches {sorted(fluents)} and there is no sink")
                row.append(nxt)
            delta.append(tuple(row))
        return cls(atoms, tuple(delta), index[initial], frozenset(index[a] for a in accepting),
                   None if sink is None else index[sink], names)

    def isomorphism(self, other: "DFA") -> tuple[int, ...] | None:
        """The bijection ``m`` (``m[q]`` = other's state) with m(initial) = other's initial, m(δ(q, k)) = δ'(m(q), k)
        and the same accepting states, if there is one. Between minimal DFAs it exists iff their languages agree."""
        if self.atoms != other.atoms or self.n_states != other.n_states:
            return None
        m = {self.initial: other.initial}
        queue = [self.initial]
        for q in queue:
            if (q in self.accepting) != (m[q] in other.accepting):
                return None
            for t, u in zip(self.delta[q], other.delta[m[q]]):
                if t not in m:
                    m[t] = u
                    queue.append(t)
                elif m[t] != u:
                    return None
        if len(m) != self.n_states or len(set(m.values())) != self.n_states:
            return None
        return tuple(m[q] for q in range(self.n_states))


# ====================================================================================================== fluents
class Fluents(abc.ABC):
    """A fluent set: what the atoms of a task mean, i.e. the propositions true after a step, possibly depending on
    hidden variables drawn once per episode."""

    name: str  # as in the config's task.fluents
    propositions: tuple[str, ...]  # every fluent it can produce (the atoms a formula may use)
    rooms: tuple[str, ...]  # room letters it refers to (they must exist in the map)
    interacts: bool  # it reads the interact action (an abstract level then gets its extra interact action)

    @abc.abstractmethod
    def sample_hidden(self, rng: np.random.Generator) -> Any:
        """Hidden variables of one episode (drawn at reset)."""

    @abc.abstractmethod
    def hidden_outcomes(self) -> list[tuple[Any, float]]:
        """The distribution of :meth:`sample_hidden` as (value, probability) pairs; values are tuples of variables
        (a NamedTuple names them) or None."""

    @abc.abstractmethod
    def fluents(self, letter: str, interacted: bool, hidden: Any) -> frozenset[str]:
        """Fluents true after a step that ends in room ``letter`` (``interacted``: the chosen action was interact)."""

    def rooms_read(self, atoms: tuple[str, ...]) -> tuple[str, ...]:
        """The room letters that an automaton over ``atoms`` refers to."""
        return self.rooms


class RoomFluents(Fluents):
    """``rooms``: after each step, exactly the colour name of the room the agent is in (no hidden variables)."""

    name = "rooms"
    interacts = False

    def __init__(self, letters: tuple[str, ...]):
        self.rooms = tuple(letters)
        self.propositions = tuple(COLOUR_NAMES.get(letter, letter) for letter in self.rooms)

    def sample_hidden(self, rng: np.random.Generator) -> None:
        return None

    def hidden_outcomes(self) -> list[tuple[None, float]]:
        return [(None, 1.0)]

    def fluents(self, letter: str, interacted: bool, hidden: None) -> frozenset[str]:
        return frozenset({COLOUR_NAMES.get(letter, letter)})

    def letter_of(self, proposition: str) -> str:
        return self.rooms[self.propositions.index(proposition)]

    def rooms_read(self, atoms: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(self.letter_of(a) for a in atoms if a in self.propositions)


class OfficeHidden(NamedTuple):
    """What the agent does not observe in the office task, drawn once per episode."""

    door1_closed: bool
    door2_closed: bool
    person1: bool
    person2: bool


class OfficeFluents(Fluents):
    """``office``: two rooms, each a pair (entrance letter, inside letter), with a door and maybe a person.

    ``out_i`` on the entrance of room i (plus ``closed`` if door i is closed this episode), ``in_i`` inside room i
    (plus ``person`` if a person is in room i), ``bip`` iff the chosen action is the env's interact action. Doors are
    not physical: a closed door only changes what the agent perceives on the entrance.
    """

    name = "office"
    propositions = ("out1", "in1", "out2", "in2", "closed", "person", "bip")
    interacts = True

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


# ====================================================================================================== tasks
class Task:
    """A task automaton over the propositions of a fluent set (see :func:`make_task` for tasks as formulas)."""

    def __init__(self, dfa: DFA, fluent_set: Fluents):
        self.dfa, self.fluent_set = dfa, fluent_set
        self.rooms = fluent_set.rooms_read(dfa.atoms)  # room letters the task refers to (they must exist in the map)

    def sample_hidden(self, rng: np.random.Generator) -> Any:
        return self.fluent_set.sample_hidden(rng)

    def hidden_outcomes(self) -> list[tuple[Any, float]]:
        return self.fluent_set.hidden_outcomes()

    def fluents(self, letter: str, interacted: bool, hidden: Any) -> frozenset[str]:
        return self.fluent_set.fluents(letter, interacted, hidden)

    def fluent_outcomes(self, letter: str, interacted: bool) -> list[tuple[frozenset[str], float]]:
        """Distribution of :meth:`fluents` with the hidden variables marginalised (zero-probability sets dropped).

        The exact product model uses it as if the hidden variables were drawn afresh at every step. That gives the
        same episode distribution as drawing them once per episode only if the automaton reads each hidden variable
        at most once per episode: :meth:`exact_model_problem` checks it.
        """
        dist: dict[frozenset[str], float] = {}
        for hidden, p in self.hidden_outcomes():
            if p > 0:
                f = self.fluents(letter, interacted, hidden)
                dist[f] = dist.get(f, 0.0) + p
        return sorted(dist.items(), key=lambda item: sorted(item[0]))

    def exact_model_problem(self, letters: tuple[str, ...]) -> str | None:
        """Why per-step marginalisation of the hidden variables would be wrong on rooms ``letters``, or None.

        A step *reads* hidden variable i if the automaton's successor depends on it (other variables fixed). If,
        from a state reached by such a step, the automaton can reach (before accepting) a state with another step
        that reads i, an episode may read i twice: the true episode sees the same value twice, the marginalised
        model two independent draws. Reachability ignores the dynamics, so the check is conservative.
        """
        outcomes = [(h, p) for h, p in self.hidden_outcomes() if p > 0]
        if len(outcomes) < 2:
            return None
        dfa, n_vars = self.dfa, len(outcomes[0][0])
        names = getattr(outcomes[0][0], "_fields", [f"hidden[{i}]" for i in range(n_vars)])
        live = [q for q in range(dfa.n_states) if q not in dfa.accepting]  # an episode ends on acceptance
        graph: dict[int, set[int]] = {q: set() for q in range(dfa.n_states)}
        reads: list[list[tuple[int, str, set[int]]]] = [[] for _ in range(n_vars)]
        for q in live:
            for letter in letters:
                for interacted in (False, True):
                    succ = {h: dfa.step(q, self.fluents(letter, interacted, h)) for h, _ in outcomes}
                    graph[q] |= set(succ.values())
                    for i in range(n_vars):
                        by_others: dict[tuple, set[int]] = {}
                        for h, t in succ.items():
                            by_others.setdefault(h[:i] + h[i + 1:], set()).add(t)
                        if any(len(ts) > 1 for ts in by_others.values()):
                            reads[i].append((q, letter, set(succ.values())))
        reachable = {dfa.initial}
        stack = [dfa.initial]
        while stack:
            for t in graph[stack.pop()] - reachable:
                reachable.add(t)
                stack.append(t)
        for i, steps in enumerate(reads):
            reading = {q for q, _, _ in steps}
            for q, letter, targets in steps:
                if q not in reachable:
                    continue
                seen, stack = set(targets), list(targets)
                while stack:
                    u = stack.pop()
                    if u in reading:
                        return (f"the automaton may read hidden variable {names[i]} twice in an episode (in state "
                                f"{dfa.state_names[q]} on room {letter!r}, then again in state "
                                f"{dfa.state_names[u]}), so its exact model cannot draw it afresh at each step")
                    for t in graph[u] - seen:
                        seen.add(t)
                        stack.append(t)
        return None


#: The reference's formulas (docs/reference.md §Formulas, verbatim): the office task, and reach with ``{goal}`` a
#: colour name.
REACH_FORMULA = "<(!{goal})*; {goal}>end"
OFFICE_FORMULA = ("<!out1*; (out1 & closed + (out1 & !closed; !in1*; ((in1 & !person; !bip) + (in1 & person; bip))))>"
                  "<!out2*; (out2 & closed + (out2 & !closed; !in2*; ((in2 & !person; !bip) + (in2 & person; bip))))>"
                  "end")


def reach_formula(goal: str) -> str:
    """The reference's reach formula of a room letter: ``<(!gray)*; gray>end`` for ``G``."""
    return REACH_FORMULA.format(goal=COLOUR_NAMES.get(goal, goal))


class ReachTask(Task):
    """Reach the room ``goal``: ``<(!goal)*; goal>end`` over the colour names of the rooms (no hidden variables).

    The hand-coded automaton (docs/reference.md §Reach automaton: q0 = 0, qA = 1, qS = 2) is the numbering of every
    task whose formula it recognises (:func:`make_task`).
    """

    def __init__(self, goal: str):
        self.goal = goal
        self.goal_fluent = COLOUR_NAMES.get(goal, goal)
        dfa = DFA.from_table({
            "q0": [(f"!{self.goal_fluent}", "q0"), (self.goal_fluent, "qA")],
            "qA": [("true", "qS")],
            "qS": [("true", "qS")],
        }, initial="q0", accepting={"qA"}, sink="qS")
        super().__init__(dfa, RoomFluents((goal,)))


class OfficeTask(Task):
    """The office task of the paper (Fig. 5): rooms 1 then 2, each skipped if its door is closed, else entered, and
    the agent must interact (talk) on the step right after entering iff a person is inside (:class:`OfficeFluents`).

    The hand-coded automaton (docs/reference.md §Office automaton: q0..q7 = 0..7, qA = 8, qS = 9) is the numbering of
    every task whose formula it recognises (:func:`make_task`): deep checkpoints index network blocks by it. Every
    hidden variable is read at most once per episode: ``closed`` matters only on the edges out of q0 (door 1) and q4
    (door 2), and ``person`` only out of q1 (person 1) and q5 (person 2); each of these states is left for good the
    first time its guard reads the variable, and no other edge reads it.
    """

    def __init__(self, room1: tuple[str, str] = ("r", "g"), room2: tuple[str, str] = ("b", "y"),
                 p_closed: float = 0.5, p_person: float = 0.5):
        fluent_set = OfficeFluents(room1, room2, p_closed, p_person)
        self.room1, self.room2 = fluent_set.room1, fluent_set.room2
        self.p_closed, self.p_person = fluent_set.p_closed, fluent_set.p_person
        dfa = DFA.from_table({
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
        super().__init__(dfa, fluent_set)


def make_fluents(name: str, letters: tuple[str, ...], params: dict) -> Fluents:
    """The fluent set ``name`` on a map with rooms ``letters`` (office: ``params`` are OfficeFluents' arguments;
    bad ones raise TypeError or ValueError)."""
    if name == "rooms":
        if params:
            raise ValueError("rooms fluents take no params")
        return RoomFluents(letters)
    return OfficeFluents(**params)


def make_task(logic: str, formula: str, fluent_set: Fluents, where: str) -> Task:
    """The task of a formula over a fluent set; bad input is a ConfigError at ``where`` (the formula's place).

    The formula is compiled (:func:`multinav.envs.logic.compile_formula`, canonical numbering). If its automaton is
    isomorphic to a paper task's hand-coded one (office; reach of the formula's single room), that task is returned:
    the same language, with the numbering that checkpoints and value tables of the paper's tasks are indexed by.
    """
    from multinav.config import ConfigError
    from multinav.envs.logic import FormulaError, compile_formula

    try:
        dfa = compile_formula(formula, logic)
    except FormulaError as err:
        raise ConfigError(where, str(err)) from None
    for atom in dfa.atoms:
        if atom not in fluent_set.propositions:
            raise ConfigError(where, f"atom {atom!r} is not a fluent of {fluent_set.name} (its "
                                                  f"fluents: {', '.join(fluent_set.propositions)})")
    if isinstance(fluent_set, OfficeFluents):
        paper: Task | None = OfficeTask(fluent_set.room1, fluent_set.room2, fluent_set.p_closed, fluent_set.p_person)
    elif isinstance(fluent_set, RoomFluents) and len(dfa.atoms) == 1:
        paper = ReachTask(fluent_set.letter_of(dfa.atoms[0]))
    else:
        paper = None
    if paper is not None and dfa.isomorphism(paper.dfa) is not None:
        return paper
    return Task(dfa, fluent_set)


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
