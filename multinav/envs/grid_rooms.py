"""Grid rooms MDP (level 1): the agent moves between the cells of a rooms map.

## Description

The agent stands on a free cell (x, y) of a rooms map (see :mod:`multinav.envs.maps`; x = column, y = row, y grows
downward) and moves one cell at a time; a move into a wall leaves it in place. With probability ``fail_p`` the chosen
action is replaced by one drawn uniformly over all six actions, which may be the chosen one again (gym-sapientino's
``GridCommand`` with the reference's failure wrapper); both draws come from the env's ``np_random``. So the executed
action is the chosen one with probability ``1 − fail_p + fail_p/6`` and each other one with ``fail_p/6``; ``info``
reports it as ``executed_action`` (the task reads the chosen one).

## Action Space

``Discrete(6)``:

| Num | Name     | Effect           |
|-----|----------|------------------|
| 0   | LEFT     | x − 1            |
| 1   | UP       | y − 1            |
| 2   | RIGHT    | x + 1            |
| 3   | DOWN     | y + 1            |
| 4   | INTERACT | none (the task reads it as ``bip``) |
| 5   | NOOP     | none             |

## Observation

``MultiDiscrete([width, height])``: ``np.array([x, y])`` of the agent's cell.

## Rewards

Always 0: rewards come from the task automaton composed on top (:class:`multinav.envs.product.TaskProduct`).

## Termination

Never terminated by the dynamics; truncated after ``time_limit`` steps (a time limit: learners bootstrap).

## Registered ids

``multinav/GridRooms-v0`` (the dynamics alone) and ``multinav/Rooms4Grid-v0``, ``multinav/Rooms8Grid-v0``,
``multinav/OfficeGrid-v0`` (with the paper's tasks), see :mod:`multinav.envs.registration`.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from multinav.envs import rendering
from multinav.envs.common import check_env_arguments, executed_action, load_map
from multinav.envs.maps import RoomsMap
from multinav.envs.model import TabularModel

LEFT, UP, RIGHT, DOWN, INTERACT, NOOP = range(6)
ACTION_NAMES = ("LEFT", "UP", "RIGHT", "DOWN", "INTERACT", "NOOP")
#: Displacement (dx, dy) of each action.
MOVES = np.array([(-1, 0), (0, -1), (1, 0), (0, 1), (0, 0), (0, 0)], dtype=np.int64)


class GridRoomsEnv(gym.Env):
    """Cells of a rooms map (see the module docstring for the full specification)."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}
    interact_action = INTERACT

    def __init__(
        self,
        map: str | RoomsMap = "rooms8",
        start: Sequence[int] = (2, 3),
        fail_p: float = 0.04,
        time_limit: int = 70,
        render_mode: str | None = None,
    ):
        self.rooms_map = load_map(map)
        self.start = (int(start[0]), int(start[1]))
        self.rooms_map.validate_start(self.start)
        check_env_arguments(fail_p, time_limit, render_mode, self.metadata["render_modes"])
        self.fail_p, self.time_limit, self.render_mode = float(fail_p), int(time_limit), render_mode
        self.action_space = spaces.Discrete(6)
        self.observation_space = spaces.MultiDiscrete([self.rooms_map.width, self.rooms_map.height])
        self._cell = np.array(self.start, dtype=np.int64)
        self._steps = 0

    # ----------------------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._cell, self._steps = np.array(self.start, dtype=np.int64), 0
        return self._cell.copy(), {}

    def step(self, action):
        action = executed_action(self.np_random, int(action), self.fail_p, 6)
        target = self._cell + MOVES[action]
        if self.rooms_map.is_free((int(target[0]), int(target[1]))):
            self._cell = target
        self._steps += 1
        return self._cell.copy(), 0.0, False, self._steps >= self.time_limit, {"executed_action": action}

    def render(self) -> str | np.ndarray | None:
        """``ansi``: the map with ``@`` on the agent's cell; ``rgb_array``: the map with the agent's room in full
        colour and a disc on its cell."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='ansi' or 'rgb_array'")
            return None
        cell = (int(self._cell[0]), int(self._cell[1]))
        if self.render_mode == "rgb_array":
            image = rendering.map_image(self.rooms_map, highlight=self.rooms_map.letter(cell))
            rendering.draw_disc(image, *cell, 0.35)
            return image
        return self.rooms_map.render(agent=cell)

    # ----------------------------------------------------------------------------------------------- rooms API
    def room_letter(self, obs) -> str:
        return self.rooms_map.letter((int(obs[0]), int(obs[1])))

    def state_id(self, obs) -> int:
        return int(self.rooms_map.cell_index[int(obs[1]), int(obs[0])])

    def observation(self, state_id: int) -> np.ndarray:
        return np.array(self.rooms_map.free_cells[int(state_id)], dtype=np.int64)

    @cached_property
    def model(self) -> TabularModel:
        """Exact model over free-cell indices: P(·|s, a) = (1 − p)·δ(move(s, a)) + p/6·Σ_b δ(move(s, b)).

        Outcome k < 4 is the move of action k, outcome 4 staying in place; a blocked move's probability is merged
        into outcome 4, leaving a zero-probability outcome on the same cell.
        """
        cells = np.array(self.rooms_map.free_cells, dtype=np.int64)  # [S, 2]
        n_s, p = len(cells), self.fail_p
        index = self.rooms_map.cell_index  # walls are −1; maps are closed by walls, so neighbours are in range
        here = np.arange(n_s)
        targets = cells[:, None, :] + MOVES[None, :4, :]  # [S, 4, 2]
        dest = index[targets[..., 1], targets[..., 0]]
        dest = np.where(dest >= 0, dest, here[:, None])
        next_state = np.broadcast_to(np.concatenate([dest, here[:, None]], axis=1)[:, None, :], (n_s, 6, 5)).copy()
        # outcome_of[a]: the outcome column of action a (INTERACT and NOOP both stay).
        outcome_of = np.array([0, 1, 2, 3, 4, 4])
        chosen = (np.arange(5)[None, :] == outcome_of[:, None]).astype(float)  # [A, 5]
        per_action = (1 - p) * chosen + p / 6 * chosen.sum(axis=0)[None, :]
        prob = np.broadcast_to(per_action[None], (n_s, 6, 5)).copy()
        blocked = np.concatenate([dest == here[:, None], np.zeros((n_s, 1), dtype=bool)], axis=1)  # [S, 5]
        blocked = np.broadcast_to(blocked[:, None, :], prob.shape)
        prob[..., 4] += np.where(blocked, prob, 0.0).sum(axis=2)
        prob[blocked] = 0.0
        start = np.zeros(n_s)
        start[index[self.start[1], self.start[0]]] = 1.0
        return TabularModel(next_state, prob, np.zeros(prob.shape), np.zeros(prob.shape, dtype=bool), start,
                            self.time_limit)
