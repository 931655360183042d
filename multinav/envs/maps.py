"""Rooms maps as data: ASCII grids where ``#`` is a wall and every other character is a room letter.

A map is the single source of the geometry shared by every level of a hierarchy: the grid and continuous levels move
on its cells, and the abstract level's states are its rooms, with an edge between two rooms wherever two of their
cells are 4-adjacent (a doorway). Bundled maps are addressable by name (``rooms4``, ``rooms8``, ``office``,
``office19``); a config may also give a path to a text file or the map inline (a string with newlines).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from multinav.errors import read_utf8

WALL = "#"

#: Colour names of the room letters (the fluents of the reach tasks), as in gym-sapientino.
COLOUR_NAMES = {
    "r": "red", "g": "green", "b": "blue", "y": "yellow", "p": "pink", "o": "orange",
    "B": "brown", "G": "gray", "P": "purple",
}


class MapError(ValueError):
    """A map that cannot be used: the message names the problem."""


def bundled_maps() -> list[str]:
    """Names of the maps shipped with the package."""
    folder = resources.files("multinav.envs") / "maps"
    return sorted(p.name[: -len(".txt")] for p in folder.iterdir() if p.name.endswith(".txt"))


def read_map_text(spec: str) -> str:
    """Resolve a map given by bundled name, path to a text file, or inline text."""
    if "\n" in spec:
        return spec
    if spec in bundled_maps():
        return (resources.files("multinav.envs") / "maps" / f"{spec}.txt").read_text()
    path = Path(spec)
    if path.is_file():
        try:
            return read_utf8(path)
        except ValueError as err:
            raise MapError(f"map file {spec}: {err}") from None
    raise MapError(f"map {spec!r} is neither a bundled map ({', '.join(bundled_maps())}) nor a file")


@dataclass(frozen=True)
class RoomsMap:
    """A validated rooms map.

    Coordinates are (x, y) = (column, row), 0-based, y growing downward. Free cells are indexed in row-major order;
    rooms are indexed in ASCII order of their letters (upper case first), as the reference implementation does.
    """

    rows: tuple[str, ...]
    name: str = "inline"
    added_edges: frozenset[frozenset[str]] = field(default=frozenset())
    removed_edges: frozenset[frozenset[str]] = field(default=frozenset())

    @classmethod
    def load(cls, spec: str) -> "RoomsMap":
        """Load a map by bundled name, file path or inline text, and validate its shape."""
        text = read_map_text(spec)
        rows = tuple(line.rstrip("\r") for line in text.strip("\n").split("\n"))
        name = spec if "\n" not in spec else "inline"
        rooms_map = cls(rows=rows, name=Path(name).stem if "\n" not in spec else name)
        rooms_map.validate_shape()
        return rooms_map

    # ---------------------------------------------------------------- validation
    def validate_shape(self) -> None:
        """Rectangular, closed by walls, only walls and letters, every room reachable from every other."""
        if not self.rows or not self.rows[0]:
            raise MapError("map is empty")
        width = len(self.rows[0])
        for y, row in enumerate(self.rows):
            if len(row) != width:
                raise MapError(f"map is not rectangular: row {y} has {len(row)} cells, row 0 has {width}")
            for x, ch in enumerate(row):
                if ch != WALL and not ch.isalpha():
                    raise MapError(f"cell ({x}, {y}) is {ch!r}: only '#' and room letters are allowed")
        border = [self.rows[0], self.rows[-1], "".join(r[0] for r in self.rows), "".join(r[-1] for r in self.rows)]
        if any(set(side) != {WALL} for side in border):
            raise MapError("map is not closed by walls on its border")
        if not self.free_cells:
            raise MapError("map has no free cell")
        reached = self._reachable_from(self.free_cells[0])
        unreached = sorted({self.letter(c) for c in self.free_cells if c not in reached})
        if unreached:
            raise MapError(f"rooms {unreached} are not reachable from room {self.letter(self.free_cells[0])!r}")

    def validate_start(self, start: tuple[int, int]) -> None:
        x, y = start
        if not (0 <= x < self.width and 0 <= y < self.height) or self.rows[y][x] == WALL:
            raise MapError(f"start {list(start)} is not a free cell of map {self.name!r}")

    def validate_room(self, letter: str) -> None:
        if letter not in self.rooms:
            raise MapError(f"room {letter!r} is not in map {self.name!r} (rooms: {''.join(self.rooms)})")

    # ---------------------------------------------------------------- geometry
    @property
    def width(self) -> int:
        return len(self.rows[0])

    @property
    def height(self) -> int:
        return len(self.rows)

    def letter(self, cell: tuple[int, int]) -> str:
        x, y = cell
        return self.rows[y][x]

    def is_free(self, cell: tuple[int, int]) -> bool:
        x, y = cell
        return 0 <= x < self.width and 0 <= y < self.height and self.rows[y][x] != WALL

    @cached_property
    def free_cells(self) -> tuple[tuple[int, int], ...]:
        return tuple((x, y) for y, row in enumerate(self.rows) for x, ch in enumerate(row) if ch != WALL)

    @cached_property
    def cell_index(self) -> np.ndarray:
        """[height, width] array: index of each free cell, −1 on walls."""
        index = np.full((self.height, self.width), -1, dtype=np.int64)
        for i, (x, y) in enumerate(self.free_cells):
            index[y, x] = i
        return index

    @cached_property
    def rooms(self) -> tuple[str, ...]:
        return tuple(sorted({self.letter(c) for c in self.free_cells}))

    def room_id(self, letter: str) -> int:
        return self.rooms.index(letter)

    def _reachable_from(self, start: tuple[int, int]) -> set[tuple[int, int]]:
        seen, queue = {start}, deque([start])
        while queue:
            x, y = queue.popleft()
            for nxt in ((x - 1, y), (x, y - 1), (x + 1, y), (x, y + 1)):
                if self.is_free(nxt) and nxt not in seen:
                    seen.add(nxt)
                    queue.append(nxt)
        return seen

    @cached_property
    def doorways(self) -> dict[frozenset[str], tuple[tuple[tuple[int, int], tuple[int, int]], ...]]:
        """Pairs of rooms that touch, with the 4-adjacent cell pairs through which they touch."""
        found: dict[frozenset[str], list] = {}
        for x, y in self.free_cells:
            for nxt in ((x + 1, y), (x, y + 1)):
                if self.is_free(nxt) and self.letter(nxt) != self.letter((x, y)):
                    found.setdefault(frozenset((self.letter((x, y)), self.letter(nxt))), []).append(((x, y), nxt))
        return {pair: tuple(cells) for pair, cells in found.items()}

    # ---------------------------------------------------------------- abstraction edges
    def with_edges(self, add: list[list[str]] = (), remove: list[list[str]] = ()) -> "RoomsMap":
        """The same map whose abstract edges gain ``add`` and lose ``remove`` (pairs of room letters)."""
        added, removed = set(self.added_edges), set(self.removed_edges)
        for kind, pairs, target in (("add", add, added), ("remove", remove, removed)):
            for pair in pairs:
                if len(pair) != 2 or pair[0] == pair[1]:
                    raise MapError(f"{kind}_edges: {list(pair)} is not a pair of two different rooms")
                for letter in pair:
                    self.validate_room(letter)
                target.add(frozenset(pair))
        missing = [sorted(p) for p in removed if p not in self.doorways and p not in added]
        if missing:
            raise MapError(f"remove_edges: {missing} are not edges of map {self.name!r}")
        return RoomsMap(self.rows, self.name, frozenset(added), frozenset(removed))

    @cached_property
    def edges(self) -> frozenset[frozenset[str]]:
        """Undirected edges of the abstract rooms MDP: doorways, plus added, minus removed edges."""
        return frozenset((set(self.doorways) | self.added_edges) - self.removed_edges)

    def render(self, agent: tuple[int, int] | None = None) -> str:
        """The map as text, with ``@`` on the agent's cell."""
        rows = [list(r) for r in self.rows]
        if agent is not None:
            rows[agent[1]][agent[0]] = "@"
        return "\n".join("".join(r) for r in rows)
