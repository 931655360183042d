"""Algorithm 1's outer loop: the levels of one run, trained top down, each shaped by the value of the one above.

An experiment YAML lists its levels most abstract first. Within a run, a level whose ``shaping.from`` names an upper
level gets Φ = V̂*_{upper} ∘ φ in memory; ``shaping.from`` may also be the directory of a finished run, whose bottom
level is then loaded from disk (after checking it finished). A level that finished in an earlier, interrupted
attempt of the same run is loaded instead of retrained.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from multinav.config import check
from multinav.envs.factory import make_env
from multinav.envs.maps import read_map_text
from multinav.evaluation import atomic_write_text, save_arrays
from multinav.experiment import ExperimentConfig
from multinav.integrity import level_checksums, read_level_record, run_remedy
from multinav.levels import LevelConfig, LevelContext, algorithm_runner
from multinav.mappings import make_mapping, make_potential
from multinav.run_record import load_run

# ====================================================================================================== one run
@dataclass
class TrainedLevel:
    """A finished level, as the level below needs it: its product env (for state ids) and V̂* by state id."""

    kind: str
    env: Any
    value: np.ndarray
    steps: int
    step_offset: int  # training steps of the levels it depends on (its own total_step shift)

    visits: np.ndarray | None = None  # training steps from each state (tabular learners that sample transitions)

    @property
    def cumulative_steps(self) -> int:
        """The shift of a level shaped by this one: every step spent on the levels above it."""
        return self.step_offset + self.steps


def level_dirs(run_dir: Path, name: str) -> tuple[Path, Path]:
    return run_dir / "logs" / name, run_dir / "models" / name


def load_finished_level(run_dir: Path, level: LevelConfig) -> TrainedLevel | None:
    """A level that finished in an earlier attempt: ``models/<level>/level.json`` is written last."""

    _, models = level_dirs(run_dir, level.name)
    info = read_level_record(models, run_remedy(run_dir))
    if info is None:
        return None
    value = np.load(models / "value.npy") if info["value"] else None
    visits = np.load(models / "visits.npy") if "visits.npy" in info["checksums"] else None
    return TrainedLevel(level.env.kind, make_env(level.env, level.task, f"levels.{level.name}"), value, info["steps"],
                        info["step_offset"], visits)


def load_run_level(path: str, where: str) -> TrainedLevel:
    """The bottom level of a finished run directory, for ``shaping.from: <run dir>``."""
    run_dir = Path(path)
    check((run_dir / "run.yaml").is_file(), where, f"{path} has no run.yaml: not a run directory")
    exp = load_run(run_dir / "run.yaml")
    level = exp.levels[-1]
    trained = load_finished_level(run_dir, level)
    check(trained is not None and trained.value is not None, where,
          f"level {level.name!r} of {path} has not finished")
    return trained


def check_levels(exp: ExperimentConfig) -> None:
    """Build every level's env and mapping once, so a bad map, start, goal or mapping fails before any output."""

    envs = {}
    for level in exp.levels:
        where = f"levels.{level.name}"
        envs[level.name] = env = make_env(level.env, level.task, where)
        if level.shaping is not None:
            src = level.shaping.source
            upper = (level_kind(exp, src), envs[src]) if src in envs else None
            upper_map = next((lv.env.map for lv in exp.levels if lv.name == src), None)
            if upper is None:
                trained = load_run_level(src, f"{where}.shaping.from")
                upper = (trained.kind, trained.env)
                upper_map = load_run(Path(src) / "run.yaml").levels[-1].env.map
            check(level.shaping.different_map or read_map_text(upper_map) == read_map_text(level.env.map),
                  f"{where}.env.map", f"differs from the map of the level shaping it ({src}); set "
                  f"shaping.different_map: true if the mapping between the two maps is intended")
            make_mapping(level.env.kind, env, upper[0], upper[1], f"{where}.shaping")
            fill = level.shaping.fill_unvisited
            if fill is not None:
                make_mapping(upper[0], upper[1], level_kind(exp, fill), envs[fill], f"{where}.shaping.fill_unvisited")


def level_kind(exp: ExperimentConfig, name: str) -> str:
    return next(level.env.kind for level in exp.levels if level.name == name)


def run_hierarchy(exp: ExperimentConfig, seed: int, report: Callable[[dict], None] = lambda row: None) -> dict:
    """Train every level of one run top down; returns a summary per level."""

    run_dir = exp.run_dir(seed)
    level_seeds = np.random.SeedSequence(seed).spawn(len(exp.levels))
    trained: dict[str, TrainedLevel] = {}
    summary = {}
    for level, level_seed in zip(exp.levels, level_seeds):
        where = f"levels.{level.name}"
        start = time.time()
        done = load_finished_level(run_dir, level)
        if done is None:
            env_factory = lambda level=level, where=where: make_env(level.env, level.task, where)
            potential, offset = None, 0
            if level.shaping is not None:
                src = level.shaping.source
                upper = trained[src] if src in trained else load_run_level(src, f"{where}.shaping.from")
                offset = upper.cumulative_steps  # the paper's shifted curves: the steps spent above count
                if level.shaping.value == "exact":
                    upper = _exact_upper(upper, exp, src)
                if level.shaping.fill_unvisited is not None:
                    upper = filled_upper(upper, trained[level.shaping.fill_unvisited], f"{where}.shaping")
                mapping = make_mapping(level.env.kind, env_factory(), upper.kind, upper.env, f"{where}.shaping")
                potential = make_potential(mapping, upper.env, upper.value)
            logs, models = level_dirs(run_dir, level.name)
            ctx = LevelContext(level, level_seed, logs, models, env_factory, potential, offset, report)
            result = algorithm_runner(level.algorithm.kind)(ctx)
            if result.value_table is not None:
                save_arrays(models, {"value": result.value_table})
            atomic_write_text(models / "level.json", json.dumps(
                {"steps": result.steps, "step_offset": offset, "value": result.value_table is not None,
                 "seconds": round(time.time() - start, 3), "checksums": level_checksums(models)}))
            done = load_finished_level(run_dir, level)
        trained[level.name] = done
        summary[level.name] = {"steps": done.steps, "step_offset": done.step_offset}
    return summary


def _exact_upper(upper: TrainedLevel, exp: ExperimentConfig, source: str) -> TrainedLevel:
    """Replace an upper level's learned V̂* by the exact V* of its known model (for analysis)."""
    from multinav.tabular.value_iteration import value_iteration  # numba: only for an exact potential

    gamma = next(level.algorithm.gamma for level in exp.levels if level.name == source)
    v_star, _ = value_iteration(upper.env.model, gamma)
    return TrainedLevel(upper.kind, upper.env, v_star, upper.steps, upper.step_offset)


def filled_upper(upper: TrainedLevel, fill: TrainedLevel, where: str) -> TrainedLevel:
    """``shaping.fill_unvisited``: ``upper`` with V̂* replaced, at each state its learner never visited, by the
    ``fill`` level's V̂* at that state's image (e.g. the abstract level's V̂*(room, q) for a grid cell). A learner
    values only the states it visited: elsewhere its V̂* is 0, a cliff that shaping turns into a penalty for
    entering those states."""
    check(upper.visits is not None, f"{where}.fill_unvisited",
          "the level the potential comes from has no visit record (only Q-learning levels keep one)")
    check(upper.visits.shape == upper.value.shape, f"{where}.fill_unvisited",
          f"the visit record has shape {upper.visits.shape}, the value table {upper.value.shape}")
    mapping = make_mapping(upper.kind, upper.env, fill.kind, fill.env, f"{where}.fill_unvisited")
    filled = upper.value.copy()
    for s in np.flatnonzero(upper.visits == 0):
        filled[s] = fill.value[fill.env.state_id(mapping(upper.env.observation(s)))]
    return TrainedLevel(upper.kind, upper.env, filled, upper.steps, upper.step_offset, upper.visits)
