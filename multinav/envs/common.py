"""What the rooms envs share: how they take their map and check their common arguments."""

from __future__ import annotations

from multinav.envs.maps import RoomsMap


def load_map(map: str | RoomsMap) -> RoomsMap:
    """A RoomsMap as given, or loaded by bundled name, path or inline text."""
    return map if isinstance(map, RoomsMap) else RoomsMap.load(map)


def check_env_arguments(fail_p: float, time_limit: int, render_mode: str | None, render_modes: list[str]) -> None:
    """The arguments every rooms env takes: failure probability, time limit, render mode."""
    if not 0.0 <= fail_p < 1.0:
        raise ValueError(f"fail_p must be in [0, 1), got {fail_p}")
    if time_limit <= 0:
        raise ValueError(f"time_limit must be > 0, got {time_limit}")
    check_render_mode(render_mode, render_modes)


def check_render_mode(render_mode: str | None, render_modes: list[str]) -> None:
    """gymnasium's convention: an unknown render mode is a ValueError naming the argument."""
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be one of {render_modes}, got {render_mode!r}")


def executed_action(rng, action: int, fail_p: float, n_actions: int) -> int:
    """Failure semantics of the grid and continuous levels (docs/reference.md §Failures): with probability ``fail_p``
    the chosen action is replaced by a uniform draw over all ``n_actions``, which may be the chosen one again."""
    if not 0 <= action < n_actions:
        raise ValueError(f"action must be in 0..{n_actions - 1}, got {action}")
    if fail_p > 0 and rng.random() < fail_p:
        return int(rng.integers(n_actions))
    return action
