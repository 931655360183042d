"""The random streams of a deep level, all children of the level's ``SeedSequence`` (the hierarchy's
``SeedSequence(run_seed).spawn(levels)[i]``): network initialisation, env, exploration, replay sampling, evaluation.

**Evaluation seeds**: the episodes of the evaluation at step s are reset with the seeds ``SeedSequence(E.entropy,
spawn_key=E.spawn_key + (s,)).generate_state(episodes)``, where E is the evaluation stream. They depend only on the
level seed and s, so a checkpoint taken at step s (which stores E) reproduces its logged evaluation exactly, and
evaluating never changes training.
"""

from __future__ import annotations

import numpy as np

#: Children of the level's SeedSequence, one per random stream.
SEED_INIT, SEED_ENV, SEED_EXPLORE, SEED_REPLAY, SEED_EVAL = range(5)


def child_seed(seed: np.random.SeedSequence, *keys: int) -> np.random.SeedSequence:
    """The child of ``seed`` at ``keys`` (== ``seed.spawn`` order for a fresh sequence), without mutating ``seed``."""
    return np.random.SeedSequence(seed.entropy, spawn_key=tuple(seed.spawn_key) + tuple(keys))


def evaluation_seeds(eval_seed: np.random.SeedSequence, step: int, episodes: int) -> list[int]:
    """Reset seeds of the evaluation episodes at training step ``step``."""
    return [int(s) for s in child_seed(eval_seed, step).generate_state(episodes)]


def stored_eval_seed(meta: dict) -> np.random.SeedSequence:
    """The evaluation stream a checkpoint's ``meta.json`` holds (see the module docstring)."""
    return np.random.SeedSequence(meta["eval_seed"]["entropy"], spawn_key=tuple(meta["eval_seed"]["spawn_key"]))
