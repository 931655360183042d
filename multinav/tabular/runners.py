"""The runners of the tabular levels (``multinav.levels.ALGORITHMS``): each checks what its learner refuses, then
trains the level through :func:`multinav.tabular.common.run_tabular_level`."""

from __future__ import annotations

from multinav.config import ConfigError, check
from multinav.levels import LevelContext, LevelResult
from multinav.tabular.common import run_tabular_level
from multinav.tabular.delayed_q import DelayedQ
from multinav.tabular.q_learning import QLearning
from multinav.tabular.value_iteration import ValueIteration


def run_q_learning(ctx: LevelContext) -> LevelResult:
    return run_tabular_level(ctx, QLearning)


def run_value_iteration(ctx: LevelContext) -> LevelResult:
    # Shaping changes how a learner explores, never the exact optimum of the true model: refuse it, not ignore it.
    check(ctx.level.shaping is None, f"levels.{ctx.level.name}.shaping", "value_iteration takes no shaping")
    return run_tabular_level(ctx, ValueIteration)


def run_delayed_q(ctx: LevelContext) -> LevelResult:
    where = f"levels.{ctx.level.name}"
    if ctx.level.shaping is not None or ctx.potential is not None:
        raise ConfigError(f"{where}.shaping", "delayed_q is an unshaped baseline: remove shaping")

    def learner(cfg, model, *args):
        # Optimism needs Q ≤ r_max/(1−γ) for every policy, i.e. no reward above r_max.
        check(float(model.reward.max()) <= cfg.r_max, f"{where}.algorithm.r_max",
              f"must be ≥ the level's largest reward {float(model.reward.max())}, got {cfg.r_max}")
        return DelayedQ(cfg, model, *args)

    return run_tabular_level(ctx, learner)
