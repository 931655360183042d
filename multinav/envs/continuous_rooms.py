"""Continuous rooms MDP (level 0): a unicycle robot driving on a rooms map.

## Description

A point robot with a heading and a speed moves on the cells of a rooms map (``#`` walls, one letter per room; see
:mod:`multinav.envs.maps`). Cell (i, j) has its centre at the coordinates (x, y) = (i, j); a position belongs to the
cell ``(rint(x), rint(y))`` (numpy rounding, half to even), so a cell covers [c − 0.5, c + 0.5]. These are the dynamics
of gym-sapientino's ``ContinuousCommand`` robot used by the paper's office experiment (Fig. 6).

Every step first applies the action to the heading θ (degrees) or the speed v, then **always** moves the robot by
v along the *new* heading: x += v·cos θ, y −= v·sin θ (θ = 90° points up the map, i.e. to decreasing rows; turning
left is counter-clockwise on screen). There is no friction: NOOP coasts. If the cell of the candidate position is a
wall (or outside the map), the robot keeps its position and stops (v = 0); the new heading is kept. The step length
is at most ``max_velocity`` < 1, so the robot cannot tunnel through a wall.

The episode starts at the centre of the ``start`` cell with θ = 90° and v = 0. With probability ``fail_p`` the
chosen action is replaced by one drawn uniformly over all six actions (from the env's ``np_random``).

## Action Space

``Discrete(6)``:

| Num | Name       | Effect before moving                      |
|-----|------------|-------------------------------------------|
| 0   | LEFT       | θ ← θ + ``angular_speed``                 |
| 1   | ACCELERATE | v ← v + ``acceleration``                  |
| 2   | RIGHT      | θ ← θ − ``angular_speed``                 |
| 3   | DECELERATE | v ← v − ``acceleration``                  |
| 4   | INTERACT   | none (the task reads it as ``bip``)       |
| 5   | NOOP       | none                                      |

θ is wrapped to [0, 360); a speed within float tolerance of 0 is snapped to 0, then v is clipped to
[``min_velocity``, ``max_velocity``].

## Observation

``Box(6, float32)``: ``[x, y, cos θ, sin θ, v·cos θ, v·sin θ]``, positions in cell units (not normalised). The
position is stored in float32, so the observation is the exact state and rounding it gives the env's own cell.

## Rewards

Always 0: rewards come from the task automaton composed on top (:class:`multinav.envs.product.TaskProduct`).

## Termination

Never terminated by the dynamics; truncated after ``time_limit`` steps (a time limit: learners bootstrap).

## Registered ids

``multinav/ContinuousRooms-v0`` (the dynamics alone) and ``multinav/OfficeContinuous-v0`` (office map, office task),
see :mod:`multinav.envs.registration`.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from multinav.envs import rendering
from multinav.envs.common import check_env_arguments, executed_action, load_map
from multinav.envs.maps import RoomsMap

LEFT, ACCELERATE, RIGHT, DECELERATE, INTERACT, NOOP = range(6)
ACTION_NAMES = ("LEFT", "ACCELERATE", "RIGHT", "DECELERATE", "INTERACT", "NOOP")


def cell_of(obs: Any, width: int, height: int) -> tuple[int, int]:
    """Cell of an observation (the 6-vector): position rounded half to even, clipped to the map."""
    x, y = int(np.rint(obs[0])), int(np.rint(obs[1]))
    return min(max(x, 0), width - 1), min(max(y, 0), height - 1)


class ContinuousRoomsEnv(gym.Env):
    """Unicycle robot on a rooms map (see the module docstring for the full specification)."""

    metadata = {"render_modes": ["ansi", "human", "rgb_array"], "render_fps": 10}
    interact_action = INTERACT

    def __init__(
        self,
        map: str | RoomsMap = "office",
        start: tuple[int, int] | list[int] = (16, 6),
        fail_p: float = 0.03,
        time_limit: int = 200,
        angular_speed: float = 40.0,
        acceleration: float = 0.2,
        max_velocity: float = 0.6,
        min_velocity: float = 0.0,
        render_mode: str | None = None,
    ):
        self.rooms_map = load_map(map)
        if start is None:
            start = self.rooms_map.free_cells[0]
        self.start = (int(start[0]), int(start[1]))
        self.rooms_map.validate_start(self.start)
        check_env_arguments(fail_p, time_limit, render_mode, self.metadata["render_modes"])
        if not 0.0 <= min_velocity <= max_velocity < 1.0:
            raise ValueError(f"need 0 <= min_velocity <= max_velocity < 1 (no tunnelling), got "
                             f"{min_velocity}, {max_velocity}")
        self.fail_p, self.time_limit = float(fail_p), int(time_limit)
        self.angular_speed, self.acceleration = float(angular_speed), float(acceleration)
        self.max_velocity, self.min_velocity = float(max_velocity), float(min_velocity)
        self.render_mode = render_mode

        w, h, vmax = self.rooms_map.width, self.rooms_map.height, self.max_velocity
        self.observation_space = spaces.Box(
            low=np.array([0, 0, -1, -1, -vmax, -vmax], dtype=np.float32),
            high=np.array([w - 1, h - 1, 1, 1, vmax, vmax], dtype=np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Discrete(6)
        # Free-cell mask [height, width] for the collision test.
        self._free = np.array([[ch != "#" for ch in row] for row in self.rooms_map.rows], dtype=bool)
        self._x = self._y = np.float32(0)
        self._theta, self._v, self._steps = 90.0, 0.0, 0
        self._last_action: int | None = None

    # ----------------------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._x, self._y = np.float32(self.start[0]), np.float32(self.start[1])
        self._theta, self._v, self._steps = 90.0, 0.0, 0
        self._last_action = None
        return self._obs(), {}

    def step(self, action):
        action = executed_action(self.np_random, int(action), self.fail_p, 6)
        self._last_action = action
        theta, v = self._theta, self._v
        if action == LEFT:
            theta += self.angular_speed
        elif action == RIGHT:
            theta -= self.angular_speed
        elif action == ACCELERATE:
            v += self.acceleration
        elif action == DECELERATE:
            v -= self.acceleration
        if theta < 0:
            theta += 360.0
        elif theta >= 360:
            theta %= 360.0
        if math.isclose(v, 0.0, abs_tol=1e-9):
            v = 0.0
        v = min(max(v, self.min_velocity), self.max_velocity)
        rad = math.radians(theta)
        # The position lives in float32, like the observation, so the env and every reader round the same number.
        nx = np.float32(float(self._x) + v * math.cos(rad))
        ny = np.float32(float(self._y) - v * math.sin(rad))
        cx, cy = int(np.rint(nx)), int(np.rint(ny))
        if 0 <= cx < self.rooms_map.width and 0 <= cy < self.rooms_map.height and self._free[cy, cx]:
            self._x, self._y = nx, ny
        else:
            v = 0.0
        self._theta, self._v = theta, v
        self._steps += 1
        truncated = self._steps >= self.time_limit
        if self.render_mode == "human":
            self.render()
        return self._obs(), 0.0, False, truncated, {"executed_action": action}

    def render(self) -> str | np.ndarray | None:
        """``ansi`` (``human`` prints it): the map with ``@`` on the robot's cell and its pose; ``rgb_array``: the
        map with the robot's room in full colour, the robot as a disc at its position and a segment along θ."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='ansi' or 'rgb_array'")
            return None
        if self.render_mode == "rgb_array":
            x, y, rad = float(self._x), float(self._y), math.radians(self._theta)
            image = rendering.map_image(self.rooms_map, highlight=self.rooms_map.letter(self.cell(self._obs())))
            rendering.draw_disc(image, x, y, 0.3)
            rendering.draw_segment(image, x, y, x + 0.7 * math.cos(rad), y - 0.7 * math.sin(rad), 0.12)
            return image
        text = self.rooms_map.render(agent=self.cell(self._obs()))
        text = f"{text}\nx={float(self._x):.2f} y={float(self._y):.2f} θ={self._theta:.0f}° v={self._v:.2f}\n"
        if self.render_mode == "human":
            print(text)
            return None
        return text

    # ----------------------------------------------------------------------------------------------- helpers
    def _obs(self) -> np.ndarray:
        rad = math.radians(self._theta)
        c, s = math.cos(rad), math.sin(rad)
        return np.array([self._x, self._y, c, s, self._v * c, self._v * s], dtype=np.float32)

    def cell(self, obs: Any) -> tuple[int, int]:
        """Cell (x, y) of an observation of this env: the position rounded half to even."""
        return cell_of(obs, self.rooms_map.width, self.rooms_map.height)

    def room_letter(self, obs: Any) -> str:
        """Room letter of the observation's cell (what the task's fluents read)."""
        return self.rooms_map.letter(self.cell(obs))

    def set_pose(self, x: float, y: float, theta: float, v: float) -> np.ndarray:
        """Place the robot (tests, debugging); returns the observation. The position must be on a free cell."""
        x32, y32 = np.float32(x), np.float32(y)
        if not self.rooms_map.is_free((int(np.rint(x32)), int(np.rint(y32)))):
            raise ValueError(f"({x}, {y}) is not on a free cell")
        self._x, self._y, self._theta = x32, y32, float(theta) % 360.0
        self._v = min(max(float(v), self.min_velocity), self.max_velocity)
        return self._obs()

    @property
    def pose(self) -> tuple[float, float, float, float]:
        """(x, y, θ in degrees, v) of the robot."""
        return float(self._x), float(self._y), self._theta, self._v
