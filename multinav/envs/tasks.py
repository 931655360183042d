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

from typing import Any

import numpy as np

from multinav.envs.automaton import DFA
from multinav.envs.fluents import Fluents, OfficeFluents, RoomFluents
from multinav.envs.logic import FormulaError, compile_formula
from multinav.envs.maps import COLOUR_NAMES
from multinav.errors import ConfigError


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


def make_task(logic: str, formula: str, fluent_set: Fluents, where: str) -> Task:
    """The task of a formula over a fluent set; bad input is a ConfigError at ``where`` (the formula's place).

    The formula is compiled (:func:`multinav.envs.logic.compile_formula`, canonical numbering). If its automaton is
    isomorphic to a paper task's hand-coded one (office; reach of the formula's single room), that task is returned:
    the same language, with the numbering that checkpoints and value tables of the paper's tasks are indexed by.
    """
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
