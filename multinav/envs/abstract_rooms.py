"""Abstract rooms MDP (level 2): the agent moves between the rooms of a map through its doors.

## Description

The states are the rooms of a rooms map (see :mod:`multinav.envs.maps`), numbered in ASCII order of their letters
(upper case first, e.g. 8-rooms: B=0, G=1, b=2, g=3, o=4, p=5, r=6, y=7). Two rooms are connected if they share a
doorway in the map, plus ``add_edges`` and minus ``remove_edges`` (wrong abstractions, paper Fig. 4). Action j taken in
room i reaches room j with probability ``1 − fail_p`` if {i, j} is an edge and otherwise stays in i; every other
action (a non-adjacent room, the current room, interact) stays in i with probability 1.

## Action Space

``Discrete(n_rooms)``: action j is "go to room j". With ``interact_action=True`` (office task) one more action, index
``n_rooms``, is "interact": it does not move the agent; the task reads it as ``bip``.

## Observation

``Discrete(n_rooms)``: the id of the current room.

## Rewards

Always 0: rewards come from the task automaton composed on top (:class:`multinav.envs.product.TaskProduct`).

## Termination

Never terminated by the dynamics; truncated after ``time_limit`` steps (a time limit: learners bootstrap).

## Registered ids

``multinav/AbstractRooms-v0`` (the dynamics alone) and ``multinav/Rooms4Abstract-v0``, ``multinav/Rooms8Abstract-v0``,
``multinav/OfficeAbstract-v0`` (with the paper's tasks), see :mod:`multinav.envs.registration`.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from multinav.envs import rendering
from multinav.envs.common import check_env_arguments, load_map
from multinav.envs.maps import RoomsMap
from multinav.envs.model import TabularModel


class AbstractRoomsEnv(gym.Env):
    """Rooms and doors of a map (see the module docstring for the full specification)."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        map: str | RoomsMap = "rooms8",
        start: str = "g",
        fail_p: float = 0.1,
        time_limit: int = 30,
        add_edges: Sequence[Sequence[str]] = (),
        remove_edges: Sequence[Sequence[str]] = (),
        interact_action: bool = False,
        render_mode: str | None = None,
    ):
        rooms_map = load_map(map)
        self.rooms_map = rooms_map.with_edges(add_edges, remove_edges)
        self.rooms_map.validate_room(start)
        check_env_arguments(fail_p, time_limit, render_mode, self.metadata["render_modes"])
        self.start, self.fail_p, self.time_limit, self.render_mode = start, float(fail_p), int(time_limit), render_mode
        rooms = self.rooms_map.rooms
        self.n_rooms = len(rooms)
        self.interact_action: int | None = self.n_rooms if interact_action else None
        self.action_space = spaces.Discrete(self.n_rooms + (1 if interact_action else 0))
        self.observation_space = spaces.Discrete(self.n_rooms)
        # adjacent[i, j]: {i, j} is an edge of the abstraction.
        self.adjacent = np.zeros((self.n_rooms, self.n_rooms), dtype=bool)
        for edge in self.rooms_map.edges:
            i, j = (self.rooms_map.room_id(letter) for letter in edge)
            self.adjacent[i, j] = self.adjacent[j, i] = True
        self._room = self.rooms_map.room_id(start)
        self._steps = 0

    # ----------------------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._room, self._steps = self.rooms_map.room_id(self.start), 0
        return self._room, {}

    def step(self, action):
        action = int(action)
        if not 0 <= action < self.action_space.n:
            raise ValueError(f"action must be in 0..{self.action_space.n - 1}, got {action}")
        # Only a move along an edge can fail; any other action stays put without a random draw.
        if action < self.n_rooms and self.adjacent[self._room, action] and self.np_random.random() >= self.fail_p:
            self._room = action
        self._steps += 1
        return self._room, 0.0, False, self._steps >= self.time_limit, {}

    def render(self) -> str | np.ndarray | None:
        """``ansi``: the map and the room's doors as text; ``rgb_array``: the map with the current room in full
        colour and a disc on its cell nearest to the room's centre."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='ansi' or 'rgb_array'")
            return None
        letter = self.rooms_map.rooms[self._room]
        if self.render_mode == "rgb_array":
            image = rendering.map_image(self.rooms_map, highlight=letter)
            cells = np.array([c for c in self.rooms_map.free_cells if self.rooms_map.letter(c) == letter], float)
            x, y = cells[np.argmin(((cells - cells.mean(axis=0)) ** 2).sum(axis=1))]
            rendering.draw_disc(image, x, y, 0.35)
            return image
        doors = "".join(self.rooms_map.rooms[j] for j in np.flatnonzero(self.adjacent[self._room]))
        return f"{self.rooms_map.render()}\nroom {letter} (doors to {doors}), step {self._steps}/{self.time_limit}"

    # ----------------------------------------------------------------------------------------------- rooms API
    def room_letter(self, obs: int) -> str:
        return self.rooms_map.rooms[int(obs)]

    def state_id(self, obs: int) -> int:
        return int(obs)

    def observation(self, state_id: int) -> int:
        return int(state_id)

    @cached_property
    def model(self) -> TabularModel:
        """Exact model: outcome 0 is the move (or staying, if not an edge), outcome 1 the failure (stay)."""
        n, n_a = self.n_rooms, self.action_space.n
        here = np.broadcast_to(np.arange(n)[:, None], (n, n_a))
        target = np.broadcast_to(np.arange(n_a)[None, :], (n, n_a))
        moves = np.zeros((n, n_a), dtype=bool)
        moves[:, :n] = self.adjacent
        next_state = np.stack([np.where(moves, target, here), here], axis=2)
        prob = np.stack([np.where(moves, 1.0 - self.fail_p, 1.0), np.where(moves, self.fail_p, 0.0)], axis=2)
        start = np.zeros(n)
        start[self.rooms_map.room_id(self.start)] = 1.0
        return TabularModel(next_state.astype(np.int64), prob, np.zeros(prob.shape), np.zeros(prob.shape, dtype=bool),
                            start, self.time_limit)
