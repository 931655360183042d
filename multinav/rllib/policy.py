"""A deep level's trained policies outside training: a checkpoint's module and greedy policy (no Ray), and the
greedy episodes ``multinav test`` runs with them, which reproduce the evaluation logged at the checkpoint's step
(see :mod:`multinav.rllib.seeds`)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from ray.rllib.core.rl_module.rl_module import RLModule

from multinav.config import ConfigError
from multinav.envs.factory import make_env
from multinav.levels import LevelConfig
from multinav.metrics import run_episodes
from multinav.rllib.checkpoints import MODULE_SUBDIR, latest_checkpoint
from multinav.rllib.module import OLD_LAYOUT, ActivePassiveQModule, OldCheckpointLayout
from multinav.rllib.seeds import SEED_EVAL, child_seed, evaluation_seeds, stored_eval_seed


def obs_batch(obs: dict) -> dict:
    """A single product observation as an RLlib batch of one row."""
    return {"obs": {"state": torch.as_tensor(np.asarray(obs["state"], dtype=np.float32)).view(1, -1),
                    "automaton": torch.tensor([int(obs["automaton"])])}}


def torch_setup() -> None:
    """Torch as the deep level runs it, in the thread that trains: one thread (the nets are tiny; threads cost more
    than they give) and denormal floats flushed to zero. Adam's moments of a unit whose gradient stays 0 (a dead
    ReLU, an automaton block no longer replayed) decay geometrically through the denormal range (below 1.2e-38),
    where x86 arithmetic is some 30x slower: in the Adam state of finished 700k-step office runs 17-22% of the
    floats were denormal, and one Adam step over it took 0.82 ms against 0.08 ms flushed (2 members, measured
    here); the benchmark's short runs never get there. A value that small is 0 for what the nets compute."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    torch.set_flush_denormal(True)


def load_module(checkpoint_dir: str | Path):
    """The stacked Q-module of a checkpoint, restored without Ray; a class that does not load is an error."""
    path = latest_checkpoint(checkpoint_dir) / MODULE_SUBDIR
    ctor_file = path / RLModule.CLASS_AND_CTOR_ARGS_FILE_NAME
    if not ctor_file.exists():
        raise FileNotFoundError(f"{path} is not an RLModule checkpoint (no {ctor_file.name})")
    try:
        with open(ctor_file, "rb") as f:
            cls = pickle.load(f)["class"]
    except (ImportError, AttributeError, pickle.UnpicklingError) as err:
        raise RuntimeError(f"cannot load the module class stored in {ctor_file}: {err!r}. The checkpoint needs "
                           "multinav's ActivePassiveQModule importable (same package version); refusing RLlib's "
                           "silent fallback to a bare RLModule.") from err
    if not (isinstance(cls, type) and issubclass(cls, ActivePassiveQModule)):
        raise RuntimeError(f"{path} holds a {cls!r}, not a multinav ActivePassiveQModule")
    try:
        module = cls.from_checkpoint(path)
    except OldCheckpointLayout:
        raise ConfigError("--load", f"{path}: {OLD_LAYOUT}") from None
    if not isinstance(module, ActivePassiveQModule):
        raise RuntimeError(f"restoring {path} gave a {type(module).__name__}, not an ActivePassiveQModule")
    module.eval()
    return module


def load_policy(checkpoint_dir: str | Path, member: str = "output") -> Callable[[Any], int]:
    """Greedy policy of a checkpoint's member (``output``: passive with shaping, the single one without;
    ``active``: the shaped learner that acted): ``policy(obs) -> action`` (no Ray)."""
    torch_setup()
    module = load_module(checkpoint_dir)
    if member == "passive" and module.members == 1:
        raise ConfigError("--member", "this checkpoint has one member (no shaping): there is no passive learner")
    forward = module.forward_exploration if member == "active" else module.forward_inference

    def policy(obs: Any) -> int:
        with torch.no_grad():
            return int(forward(obs_batch(obs))["actions"][0])

    policy.module = module
    return policy


def test_episodes(run_level_cfg: LevelConfig, checkpoint: str | Path, episodes: int | None = None,
                  seed: int | np.random.SeedSequence | None = None,
                  render: bool = False, member: str = "output") -> list[tuple[int, float, bool]]:
    """Greedy episodes of a checkpoint's ``member`` (see :func:`load_policy`) on the level's unshaped env:
    (length, return, success).

    The episodes are those of the evaluation stream at the checkpoint's step (see the module docstring), so they
    reproduce the evaluation logged at that step: ``seed=None`` takes the stream stored in the checkpoint; an
    ``int`` is a *run seed*, placed at the same position of the run's seed tree as the stored stream (the
    hierarchy's ``SeedSequence(run_seed).spawn(levels)[i]`` then child 4), so the run's own seed reproduces the log
    and another seed gives that run's episodes; a ``SeedSequence`` is taken as the level's seed
    (``LevelContext.seed``). With more episodes than ``evaluation.episodes`` the logged ones come first (a
    SeedSequence's state words are a stream); ``episodes=None`` means ``evaluation.episodes``.
    """

    ckpt = latest_checkpoint(checkpoint)
    meta = json.loads((ckpt / "meta.json").read_text())
    step = int(meta["step"])
    if episodes is None:
        episodes = int(meta["evaluation"]["episodes"])
    if seed is None:
        eval_seed = stored_eval_seed(meta)
    elif isinstance(seed, np.random.SeedSequence):
        eval_seed = child_seed(seed, SEED_EVAL)
    else:
        eval_seed = np.random.SeedSequence(int(seed), spawn_key=tuple(meta["eval_seed"]["spawn_key"]))
    env = make_env(run_level_cfg.env, run_level_cfg.task, f"levels.{run_level_cfg.name}",
                   render_mode="ansi" if render else None)
    policy = load_policy(ckpt, member)
    gamma = float(meta["algorithm"]["gamma"])
    return run_episodes(env, policy, evaluation_seeds(eval_seed, step, episodes), gamma, render=render)
