"""Fluent sets: the propositions that hold after a step of a rooms env, which a task automaton reads.

``rooms``: the colour name of the room the agent is in; ``office``: which office room or entrance it is in, whether
that room's door is closed or a person is inside (hidden state drawn per episode), and whether it interacted.
"""

from __future__ import annotations

import abc
from typing import Any, NamedTuple

import numpy as np

from multinav.envs.maps import COLOUR_NAMES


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


def make_fluents(name: str, letters: tuple[str, ...], params: dict) -> Fluents:
    """The fluent set ``name`` on a map with rooms ``letters`` (office: ``params`` are OfficeFluents' arguments;
    bad ones raise TypeError or ValueError)."""
    if name == "rooms":
        if params:
            raise ValueError("rooms fluents take no params")
        return RoomFluents(letters)
    return OfficeFluents(**params)
