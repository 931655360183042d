"""Throughput of the deep level's learner against a plain torch floor (``python -m multinav bench dqn``).

**Ours**: the real training loop of :mod:`multinav.rllib.level` on the office task at level 0 with two learners
(active on a shaped reward, passive on the true one), the paper's replay ratio (``updates_per_step`` 4) and
prioritised replay: env stepping, ε-greedy acting, replay, RLlib ``Learner.update`` with K minibatches per call.

**Floor**: a plain torch loop doing the same SGD updates on the same two stacked networks, with nothing else: the
same :class:`~multinav.rllib.module.StackedDuelingQNet` (two members) and target copy, the same double-Q Huber loss
and per-member clipping (:func:`~multinav.rllib.learner.double_q_loss`, :func:`~multinav.rllib.learner.clip_per_member_`),
the same fused Adam, minibatches of 64 pre-built tensors (no env, no replay, no RLlib).

The machine is shared and noisy (±15% run to run), so the two are interleaved in rounds and the ratio is computed
from the totals of one run.
"""

from __future__ import annotations

import copy
import tempfile
import time
from pathlib import Path

import numpy as np


def _office_level(total_steps: int, updates_per_step: int):
    from multinav.config import EnvConfig, EvaluationConfig, ShapingConfig, TaskConfig
    from multinav.levels import LevelConfig
    from multinav.rllib.config import DQNConfig

    cfg = DQNConfig(total_steps=total_steps, updates_per_step=updates_per_step, learning_starts=1000,
                    checkpoint_interval=10**9)
    return LevelConfig(name="continuous",
                       env=EnvConfig(kind="continuous_rooms", map="office", start=[16, 6], fail_p=0.03,
                                     time_limit=200),
                       task=TaskConfig(kind="office"), algorithm=cfg,
                       shaping=ShapingConfig(source="grid"), evaluation=EvaluationConfig(interval=10**9, episodes=1))


def bench_dqn(env_steps: int = 1500, seed: int = 0, updates_per_step: int = 4, rounds: int = 3,
              verbose: bool = True) -> dict:
    """Measure env steps/s and SGD updates/s of the active+passive learner and the plain-torch floor's updates/s."""
    from multinav.rllib.level import _torch_threads

    _torch_threads()
    import torch

    from multinav.envs.registration import make_env
    from multinav.levels import LevelContext
    from multinav.rllib.learner import clip_per_member_, double_q_loss
    from multinav.rllib.level import DeepLevelTrainer
    from multinav.rllib.module import StackedDuelingQNet

    level = _office_level(10**9, updates_per_step)
    cfg = level.algorithm
    tmp = Path(tempfile.mkdtemp(prefix="multinav-bench-"))
    ctx = LevelContext(level, np.random.SeedSequence(seed), tmp / "logs", tmp / "models",
                       lambda: make_env(level.env, level.task, "bench"),
                       potential=lambda obs: 0.01 * float(obs["automaton"]), step_offset=0, report=lambda row: None)
    trainer = DeepLevelTrainer(ctx)
    trainer.train_until(cfg.learning_starts)  # fill the buffer (no updates yet)
    trainer.train_until(cfg.learning_starts + 200)  # warm up the update path

    # The floor's networks: same class, same initial weights, same optimiser settings.
    net = copy.deepcopy(trainer.module.qnet)
    target = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps, fused=cfg.fused_adam)
    params = list(net.parameters())
    rng = np.random.default_rng(seed)
    rows = trainer.replay.gather(rng.integers(0, len(trainer.replay), size=64 * 256))
    t = torch.from_numpy
    pool = {k: t(v) for k, v in rows.items()}
    pool["weights"] = torch.ones(len(rows["action"]))

    def floor(n_updates: int) -> None:
        for i in range(n_updates):
            sl = slice((i % 256) * 64, (i % 256 + 1) * 64)
            s, q_ = pool["state"][sl], pool["automaton"][sl]
            s2, q2 = pool["next_state"][sl], pool["next_automaton"][sl]
            q = net(s, q_)
            with torch.no_grad():
                q_next, q_target_next = net(s2, q2), target(s2, q2)
            rewards = torch.stack([pool["shaped_reward"][sl], pool["reward"][sl]])
            loss, _ = double_q_loss(q, q_next, q_target_next, pool["action"][sl], rewards, pool["terminated"][sl],
                                    pool["weights"][sl], cfg.gamma, cfg.huber_delta)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            clip_per_member_([p.grad for p in params], cfg.grad_clip)
            opt.step()
            if i % 1000 == 999:
                target.load_state_dict(net.state_dict())

    ours_time = floor_time = 0.0
    ours_steps = ours_updates = floor_updates = 0
    per_round = max(env_steps // rounds, cfg.rollout_fragment_length)
    for _ in range(rounds):
        sgd0, step0 = trainer.learner.num_sgd_steps, trainer.step
        start = time.perf_counter()
        trainer.train_until(trainer.step + per_round)
        ours_time += time.perf_counter() - start
        n_updates = trainer.learner.num_sgd_steps - sgd0
        ours_steps += trainer.step - step0
        ours_updates += n_updates
        start = time.perf_counter()
        floor(n_updates)
        floor_time += time.perf_counter() - start
        floor_updates += n_updates

    result = {
        "env_steps_per_s": ours_steps / ours_time,
        "updates_per_s": ours_updates / ours_time,
        "floor_updates_per_s": floor_updates / floor_time,
        "ratio": (ours_updates / ours_time) / (floor_updates / floor_time),
        "env_steps": ours_steps, "updates": ours_updates, "updates_per_step": updates_per_step,
        "members": trainer.members, "rounds": rounds,
    }
    if verbose:
        print(f"active+passive DQN (RLlib Learner, office task, {updates_per_step} updates/step): "
              f"{result['env_steps_per_s']:.1f} env steps/s, {result['updates_per_s']:.1f} SGD updates/s")
        print(f"plain torch floor (same two nets, same updates):        "
              f"{result['floor_updates_per_s']:.1f} SGD updates/s")
        print(f"ratio: {100 * result['ratio']:.0f}% of the floor")
    return result


if __name__ == "__main__":  # pragma: no cover
    bench_dqn()
