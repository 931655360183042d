"""``multinav test``: greedy episodes of a saved level on its gymnasium env, optionally rendered."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multinav.config import ConfigError, check, to_dict
from multinav.envs.factory import make_env
from multinav.experiment import load_experiment
from multinav.integrity import LEVEL_RECORD, difference, read_json, read_level_record, run_remedy
from multinav.run_record import load_run, read_run_record, run_identity
from multinav.levels import is_deep
from multinav.metrics import run_episodes
from multinav.rllib.checkpoints import CHECKPOINT_PREFIX, latest_checkpoint, list_checkpoints, recorded_config_change


def infer_level(load: Path) -> str | None:
    """The level name in ``.../models/<level>/...``."""
    parts = load.resolve().parts
    return parts[parts.index("models") + 1] if "models" in parts[:-1] else None


def is_run_dir(path: Path) -> bool:
    """A run's directory (``<out>/<experiment>/seed<S>``): its record and its models."""
    return (path / "run.yaml").is_file() and (path / "models").is_dir()


def run_dir_of(load: Path) -> Path | None:
    """The run directory a ``--load`` path is in (``<run>/models/<level>/...``, or the run directory itself)."""
    if is_run_dir(load):
        return load
    parts = load.resolve().parts
    if "models" not in parts[:-1]:
        return None
    run = Path(*parts[:parts.index("models")])
    return run if (run / "run.yaml").is_file() else None


def check_trained_by(exp, name: str, run: Path, params: str) -> None:
    """The tested level was trained by ``params``' config of it (its env, task, algorithm; maps by content): a
    table or network of another config would be evaluated on an MDP it was not trained for, without a word."""
    record = read_run_record(run / "run.yaml")
    trained = {level["name"]: level for level in run_identity(record)["levels"]}
    check(name in trained, "--load", f"{run} has no level named {name!r} (levels: {', '.join(trained)})")
    given = {level["name"]: level for level in run_identity(to_dict(exp))["levels"]}[name]
    change = difference(trained[name], given, f"levels.{name}", then="in the run", now=f"in {params}")
    check(change is None, "--load", f"level {name!r} of {run} was trained by another config ({change}): give "
          f"the run's own {run / 'run.yaml'} as --params")


def load_table(load: Path) -> np.ndarray:
    """A Q-table file, or the output table (passive, else the only one) of a level's models directory."""
    if load.is_dir():
        candidates = [load / "passive.npy", load / "q.npy"]
        load = next((c for c in candidates if c.exists()), None)
        check(load is not None, "--load", "the directory holds no passive.npy or q.npy table")
    if (load.parent / LEVEL_RECORD).is_file():  # a finished level's table: checked against its checksum first
        read_level_record(load.parent, run_remedy(load.parent.parent.parent))
    try:
        table = np.load(load)
    except (OSError, ValueError) as err:
        raise ConfigError("--load", f"cannot read a table from {load}: {err}") from None
    check(table.ndim == 2, "--load", f"{load} is not a Q-table (shape {table.shape})")
    return table


def test_level(params: str, load: str, episodes: int | None, render: bool, level_name: str | None,
               member: str = "output") -> int:

    # A run's record is checked as one (a truncated run.yaml is named, not read as a config missing a field).
    exp = load_run(params) if Path(params).name == "run.yaml" else load_experiment(params)
    path = Path(load)
    check(path.exists(), "--load", f"no such file or directory: {load}")
    levels = {level.name: level for level in exp.levels}
    # A run directory stands for its output, the bottom level (levels are listed most abstract first).
    name = level_name or (exp.levels[-1].name if is_run_dir(path) else infer_level(path))
    check(name is not None, "--level", "cannot infer the level from the --load path: give --level")
    check(name in levels, "--level", f"no level named {name!r} in {params} (levels: {', '.join(levels)})")
    level = levels[name]
    if is_run_dir(path):
        path = path / "models" / name
        check(path.exists(), "--load", f"{load} holds no models of level {name!r}")
    run = run_dir_of(path)
    if run is not None:
        check_trained_by(exp, name, run, params)
    seed = exp.run_seeds[0]
    if episodes is None:  # a rendered deep episode prints up to time_limit frames: one is what a reader can follow
        episodes = 1 if render and is_deep(level) else 10

    if is_deep(level):
        from multinav.rllib.policy import test_episodes  # torch and Ray: only for a deep level

        check(path.is_dir() and ((path / "meta.json").is_file() or bool(list_checkpoints(path))), "--load",
              f"level {name!r} is a deep level: --load takes one of its checkpoints ({CHECKPOINT_PREFIX}<step>/) "
              f"or its models directory, got {load}")
        if run is None:  # a checkpoint outside its run: its own record of the config it was trained by
            meta = read_json(latest_checkpoint(path) / "meta.json", "use another checkpoint")
            change = recorded_config_change(level, meta, then="in the checkpoint", now=f"in {params}")
            check(change is None, "--load", f"{load} was trained by another config ({change}): give the config "
                  "of the run that made it as --params")
        outcomes = test_episodes(level, path, episodes, seed, render, member)
    else:
        check(member == "output", "--member", "only a deep level has members to choose from; for a table, "
              "--load its active.npy or passive.npy")
        env = make_env(level.env, level.task, f"levels.{name}", render_mode="ansi" if render else None)
        table = load_table(path)
        check(table.shape == (env.model.n_states, env.model.n_actions), "--load",
              f"table shape {table.shape} does not match level {name!r} "
              f"({env.model.n_states} states × {env.model.n_actions} actions)")
        greedy = table.argmax(axis=1)
        outcomes = run_episodes(env, lambda obs: int(greedy[env.state_id(obs)]), [seed + e for e in range(episodes)],
                                level.algorithm.gamma, render=render)
    lengths = [o[0] for o in outcomes]
    print(f"{name}: {episodes} greedy episode{'s' if episodes != 1 else ''}: length mean {np.mean(lengths):.2f} "
          f"± {np.std(lengths):.2f}, "
          f"success {np.mean([o[2] for o in outcomes]):.2f}, return mean {np.mean([o[1] for o in outcomes]):.4f}")
    return 0
