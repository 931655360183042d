"""Deterministic finite automata over named atoms: the task automata of every level (compiled from a formula by
:mod:`multinav.envs.logic`, or hand-coded for the paper's tasks in :mod:`multinav.envs.tasks`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property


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
