"""Config of the deep level's learner (importable without Ray or torch, so configs load anywhere)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

from multinav.config import check, physical_memory


@dataclass
class DQNConfig:
    """Dueling Double DQN with prioritised replay; with shaping, the active/passive pair of Algorithm 1 (without
    shaping, with ``tandem``, the same pair on the true reward).

    Defaults are the paper's (appendix, Fig. 6) and the reference's RLlib 1.13 settings (docs/reference.md §DQN),
    except where a field's comment says otherwise.
    """

    kind: ClassVar[str] = "dqn"
    total_steps: int = 700_000  # training env steps of this level (paper: 840k baseline, 700k shaped)
    gamma: float = 0.99  # discount γ0
    learning_rate: float = 5e-4  # Adam step size
    adam_eps: float = 1e-8  # Adam ε (RLlib 1.13 default)
    batch_size: int = 64  # rows per SGD step (minibatch)
    update_on: Literal["steps", "episodes"] = "steps"  # SGD every rollout_fragment_length steps, or per episode
    updates_per_step: int = 4  # update_on steps: K SGD steps of batch_size per env step (paper: "4 optimizations per step")
    rollout_fragment_length: int = 4  # update_on steps: env steps between learner calls (RLlib 1.13 default)
    updates_per_episode: int = 16  # update_on episodes: SGD steps after each training episode (reference: 16)
    buffer_size: int = 80_000  # replay capacity in transitions
    learning_starts: int = 1000  # env steps before the first SGD step
    target_update_interval: int = 1000  # env steps between hard target-network syncs
    epsilon: float = 0.85  # ε of the acting (active) learner at step 0
    epsilon_end: float = 0.05  # ε reached at epsilon_decay_steps, constant afterwards
    epsilon_decay_steps: int | None = None  # linear decay horizon; null = total_steps
    prioritized_replay: bool = True  # proportional prioritised replay (Schaul et al. 2016); false = uniform
    priority_alpha: float = 0.6  # priority exponent α
    priority_beta: float = 0.4  # importance-sampling exponent β (constant, as RLlib 1.13)
    priority_eps: float = 1e-6  # added to |TD error| before the exponent
    priority_from: Literal["active", "passive", "max"] = "passive"  # whose |TD error| sets the priorities (two learners)
    grad_clip: float = 40.0  # global gradient-norm clip, per learner
    huber_delta: float = 1.0  # Huber loss threshold
    hiddens: list[int] = field(default_factory=lambda: [64, 64])  # shared dense layers on the 6-d state (ReLU)
    block_units: int = 64  # units of the per-automaton-state block selected by the automaton state (ReLU)
    passive: bool = True  # with shaping: train a passive learner on the true reward and output it (Algorithm 1)
    # Without shaping: a passive learner beside the acting one, both on the true reward, the passive one the
    # output. A control for Algorithm 1's pair: the passive learner's difficulty without shaping's behaviour (the
    # "tandem" setting of Ostrovski et al. 2021, where a passive DQN trained on an active one's replay falls behind).
    tandem: bool = False
    network: Literal["paper", "reference"] = "paper"  # the paper's, or the reference's (docs/reference.md §Network)
    timeout_terminal: bool = False  # treat time-limit truncations as terminal (no bootstrap), as RLlib 1.13 did
    checkpoint_interval: int = 20_000  # env steps between checkpoints (and one at the end)
    fused_adam: bool = True  # torch's fused CPU Adam kernel (same maths, ≈2× faster step)

    def validate(self, where: str) -> None:
        positive = ("total_steps", "batch_size", "updates_per_step", "rollout_fragment_length", "updates_per_episode",
                    "buffer_size",
                    "target_update_interval", "block_units", "checkpoint_interval")
        for name in positive:
            value = getattr(self, name)
            check(value > 0, f"{where}.{name}", f"must be > 0, got {value}")
        check(0.0 < self.gamma <= 1.0, f"{where}.gamma", f"must be in (0, 1], got {self.gamma}")
        for name in ("learning_rate", "adam_eps", "grad_clip", "huber_delta", "priority_eps"):
            value = getattr(self, name)
            check(value > 0, f"{where}.{name}", f"must be > 0, got {value}")
        check(self.learning_starts >= 0, f"{where}.learning_starts", f"must be >= 0, got {self.learning_starts}")
        check(self.buffer_size >= self.batch_size, f"{where}.buffer_size",
              f"must be >= batch_size ({self.batch_size}), got {self.buffer_size}")
        # The replay buffer is allocated whole at the start: refuse one this machine cannot hold, before it runs.
        # A row: the columns of the 6-d continuous state, plus ≤ 4 float64 nodes per row in each of the 2 priority trees.
        import numpy as np

        from multinav.rllib.replay import COLUMNS  # numba: only once a deep level is read

        row = sum(np.dtype(dtype).itemsize * (6 if shape == "d" else 1) for dtype, shape in COLUMNS.values()) + 64
        need, have = self.buffer_size * row, physical_memory()
        check(need <= have, f"{where}.buffer_size", f"{self.buffer_size} transitions need {need / 2**30:,.1f} GiB of "
              f"replay memory, this machine has {have / 2**30:,.1f} GiB")
        for name in ("epsilon", "epsilon_end"):
            value = getattr(self, name)
            check(0.0 <= value <= 1.0, f"{where}.{name}", f"must be in [0, 1], got {value}")
        check(self.epsilon_decay_steps is None or self.epsilon_decay_steps > 0, f"{where}.epsilon_decay_steps",
              f"must be > 0, got {self.epsilon_decay_steps}")
        check(0.0 <= self.priority_alpha <= 1.0, f"{where}.priority_alpha", f"must be in [0, 1], got {self.priority_alpha}")
        check(0.0 <= self.priority_beta <= 1.0, f"{where}.priority_beta", f"must be in [0, 1], got {self.priority_beta}")
        check(len(self.hiddens) >= 1 and all(h > 0 for h in self.hiddens), f"{where}.hiddens",
              f"must be a non-empty list of positive sizes, got {self.hiddens}")
        # Without the C++ kernels the per-automaton-state layers are torch's grouped matmuls
        # (multinav.rllib.per_state), whose rows must be multiples of 16 bytes (4 float32).
        check(self.hiddens[-1] % 4 == 0, f"{where}.hiddens", f"the last size must be a multiple of 4, got {self.hiddens}")
        check(self.block_units % 4 == 0, f"{where}.block_units", f"must be a multiple of 4, got {self.block_units}")

    def members(self, shaped: bool) -> int:
        """Learners per seed: 2 (active, passive) with shaping and ``passive``, or without shaping and ``tandem``."""
        return 2 if (self.passive if shaped else self.tandem) else 1

    @property
    def decay_steps(self) -> int:
        return self.epsilon_decay_steps or self.total_steps

    def epsilon_at(self, step: int) -> float:
        """Linear ε schedule of the acting learner."""
        frac = min(step / self.decay_steps, 1.0)
        return self.epsilon + (self.epsilon_end - self.epsilon) * frac
