"""The mappings φ_i: S_i → S_{i+1} between the levels of the rooms hierarchy.

Every mapping keeps the automaton state (all levels share one task automaton, so its state ids line up):

* grid → abstract (φ1): the room of the agent's cell;
* continuous → grid (φ0): the rounded cell (half to even, as the continuous env rounds for collisions);
* continuous → abstract: the room of the rounded cell (the reference's ``abst2const-shaping`` variant).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from multinav.config import ConfigError


def _cell(obs: Any) -> tuple[int, int]:
    state = obs["state"]
    return int(np.rint(state[0])), int(np.rint(state[1]))


def make_mapping(lower_kind: str, lower_env: Any, upper_kind: str, upper_env: Any, where: str) -> Callable[[Any], Any]:
    """φ from observations of ``lower_env`` to observations of ``upper_env`` (both product envs)."""
    lower_map, upper_map = lower_env.rooms_map, upper_env.rooms_map
    if lower_env.task.dfa.n_states != upper_env.task.dfa.n_states:
        raise ConfigError(where, "the two levels have different task automata")
    missing = sorted(set(lower_map.rooms) - set(upper_map.rooms))
    if missing:
        raise ConfigError(where, f"rooms {missing} of this level are not states of the upper level")
    room_of_letter = {letter: upper_map.room_id(letter) for letter in lower_map.rooms}

    if (lower_kind, upper_kind) == ("grid_rooms", "abstract_rooms"):
        def grid_to_abstract(obs):
            x, y, q = (int(v) for v in obs)
            return np.array([room_of_letter[lower_map.letter((x, y))], q], dtype=np.int64)
        return grid_to_abstract

    if (lower_kind, upper_kind) == ("continuous_rooms", "abstract_rooms"):
        def continuous_to_abstract(obs):
            return np.array([room_of_letter[lower_map.letter(_cell(obs))], int(obs["automaton"])], dtype=np.int64)
        return continuous_to_abstract

    if (lower_kind, upper_kind) == ("continuous_rooms", "grid_rooms"):
        if lower_map.rows != upper_map.rows:
            raise ConfigError(where, "continuous → grid shaping needs the same map on both levels")

        def continuous_to_grid(obs):
            x, y = _cell(obs)
            return np.array([x, y, int(obs["automaton"])], dtype=np.int64)
        return continuous_to_grid

    raise ConfigError(where, f"no mapping from {lower_kind} to {upper_kind}")


def make_potential(mapping: Callable[[Any], Any], upper_env: Any, upper_value: np.ndarray) -> Callable[[Any], float]:
    """Φ = V̂*_{i+1} ∘ φ_i, with V̂* given by state id of the upper level's product model."""
    def potential(obs: Any) -> float:
        return float(upper_value[upper_env.state_id(mapping(obs))])
    return potential
