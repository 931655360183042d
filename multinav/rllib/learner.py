"""The TorchLearner that trains the active and the passive Q-nets on one replayed batch (Algorithm 1).

Both members of :class:`~multinav.rllib.module.ActivePassiveQModule` see the same rows; the active member's target
uses the shaped reward (column ``shaped_reward``), the passive member's the true reward (column ``rewards``). Per
member: double-Q target r + γ·(1 − terminated)·Q_target(s', argmax_a Q(s', a)) (timeouts are not terminal, so they
bootstrap), importance-weighted Huber loss, global-norm gradient clipping, Adam. The members' losses are summed: they
share no parameter, so the sum's gradient is each member's own gradient, and one (fused) Adam over stacked tensors
is exactly two Adams (Adam is elementwise). Clipping is computed per member, as two separate optimisers would.

The target nets are synced by the sampler (:meth:`ActivePassiveDQNLearner.sync_target_networks`) every
``target_update_interval`` env steps: the sampler knows the env steps, and with SGD steps once per episode a check
after each update call would sync at episode ends instead.
The |TD errors| of every minibatch, per member, are kept in :attr:`ActivePassiveDQNLearner.td_errors` for the
replay priorities (a local learner: no Ray round trip).
"""

from __future__ import annotations

import logging
from typing import Any

import torch

from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.metrics import (
    ALL_MODULES,
    NUM_ENV_STEPS_TRAINED,
    NUM_ENV_STEPS_TRAINED_LIFETIME,
    NUM_MODULE_STEPS_TRAINED,
    NUM_MODULE_STEPS_TRAINED_LIFETIME,
)

logger = logging.getLogger(__name__)

SHAPED_REWARDS = "shaped_rewards"
WEIGHTS = "weights"
TERMINATEDS = Columns.TERMINATEDS


def double_q_loss(q, q_next, q_target_next, actions, rewards, terminated, weights, gamma: float, delta: float):
    """Per-member importance-weighted Huber loss of the double-Q target, and the |TD errors|.

    ``q`` [M, n, A] online Q of s (with gradient), ``q_next`` / ``q_target_next`` [M, n, A] online / target Q of s',
    ``rewards`` [M, n] (each member its own reward), ``terminated``/``weights``/``actions`` [n]. Returns
    (loss [M], |δ| [M, n]).
    """
    members, n = q.shape[0], q.shape[1]
    best_next = q_next.argmax(dim=-1, keepdim=True)
    q_next_value = q_target_next.gather(-1, best_next).squeeze(-1)
    target = rewards + gamma * (1.0 - terminated) * q_next_value
    q_taken = q.gather(-1, actions.view(1, n, 1).expand(members, n, 1)).squeeze(-1)
    huber = torch.nn.functional.huber_loss(q_taken, target, reduction="none", delta=delta)
    return (weights * huber).mean(dim=1), (q_taken - target).detach().abs()


def clip_per_member_(grads: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """In place: clip each member's global gradient norm (leading axis) to ``max_norm``; returns the norms [M]."""
    members = grads[0].shape[0]
    norm = torch.stack([torch.linalg.vector_norm(g.reshape(members, -1), dim=1) for g in grads]).norm(dim=0)
    scale = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    torch._foreach_mul_(grads, [scale.view((members,) + (1,) * (g.dim() - 1)) for g in grads])
    return norm


class _InOrderMinibatches:
    """Consecutive minibatches of one module's tensor batch, in row order (MiniBatchCyclicIterator with one epoch
    and no shuffle yields the same rows; this skips its per-row SampleBatch slicing and concatenation)."""

    def __init__(self, module_id, columns: dict, rows: int, minibatch_size: int):
        self.module_id, self.columns, self.rows, self.size = module_id, columns, rows, minibatch_size

    def __iter__(self):
        for start in range(0, self.rows, self.size):
            stop = start + self.size
            part = {k: ({kk: vv[start:stop] for kk, vv in v.items()} if isinstance(v, dict) else v[start:stop])
                    for k, v in self.columns.items()}
            yield MultiAgentBatch({self.module_id: SampleBatch(part)}, env_steps=self.size)


class ActivePassiveDQNLearner(TorchLearner):
    """Learner of :class:`ActivePassiveQModule`; hyper-parameters come from ``config.learner_config_dict``.

    ``learner_config_dict`` keys: ``gamma``, ``lr``, ``adam_eps``, ``grad_clip``, ``huber_delta``,
    ``fused_adam``, ``reward_columns`` (per member: ``"shaped_rewards"`` or
    ``"rewards"``).
    """

    def build(self) -> None:
        super().build()
        hp = self.config.learner_config_dict
        self.gamma = float(hp["gamma"])
        self.grad_clip = float(hp["grad_clip"])
        self.huber_delta = float(hp["huber_delta"])
        self.reward_columns = list(hp["reward_columns"])
        self.num_target_updates = 0
        self.num_sgd_steps = 0
        self.num_skipped_steps = 0
        self.td_errors: list[torch.Tensor] = []
        self._step_ok = True
        self._rows_trained, self._env_steps_trained = {}, 0
        for module in self.module._rl_modules.values():
            module.unwrapped().make_target_networks()
            if len(self.reward_columns) != module.unwrapped().members:
                raise ValueError(f"reward_columns {self.reward_columns} do not match the module's "
                                 f"{module.unwrapped().members} member(s)")

    # --------------------------------------------------------------------------------------------- optimiser
    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        hp = self.config.learner_config_dict
        params = self.get_parameters(self._module[module_id])
        optimizer = torch.optim.Adam(params, lr=float(hp["lr"]), eps=float(hp["adam_eps"]),
                                     fused=bool(hp.get("fused_adam", True)))
        # Constant step size: no RLlib lr scheduler (the paper's lr is fixed).
        self.register_optimizer(module_id=module_id, optimizer=optimizer, params=params)

    # --------------------------------------------------------------------------------------------- loss
    def compute_loss_for_module(self, *, module_id, config, batch: dict[str, Any], fwd_out: dict[str, Any]):
        rewards = torch.stack([batch[column] for column in self.reward_columns])  # [members, n]
        loss_per_member, td_abs = double_q_loss(
            fwd_out["q"], fwd_out["q_next"], fwd_out["q_target_next"], batch[Columns.ACTIONS].long(), rewards,
            batch[TERMINATEDS].float(), batch[WEIGHTS], self.gamma, self.huber_delta)
        self.td_errors.append(td_abs)
        self._last_losses = loss_per_member.detach()
        return loss_per_member.sum()

    # --------------------------------------------------------------------------------------------- gradients
    def postprocess_gradients(self, gradients_dict):
        """Global-norm clipping per member (the leading axis of every parameter); flags non-finite gradients."""
        grads = [g for g in gradients_dict.values() if g is not None]
        if not grads:
            return gradients_dict
        norm = clip_per_member_(grads, self.grad_clip)
        self._step_ok = bool(torch.isfinite(norm).all())
        self._last_grad_norm = norm
        return gradients_dict

    def apply_gradients(self, gradients_dict) -> None:
        """Step every optimiser, unless a gradient is non-finite (then skip the step and count it)."""
        self.num_sgd_steps += 1
        if not self._step_ok:
            self.num_skipped_steps += 1
            logger.warning("non-finite gradient: skipping this SGD step (%d so far)", self.num_skipped_steps)
            return
        for optimizer in self._named_optimizers.values():
            optimizer.step()

    # --------------------------------------------------------------------------------------------- batching
    def _create_iterator_if_necessary(self, *, training_data, num_total_minibatches=0, num_epochs=1,
                                      minibatch_size=None, shuffle_batch_per_epoch=False, **kwargs):
        """Fast path for our sampler's ready batches (one module, torch tensors, K whole minibatches, one epoch,
        no shuffle): the same minibatches in the same order as RLlib's iterator; anything else goes to RLlib."""
        batch = training_data.batch
        if (isinstance(batch, MultiAgentBatch) and len(batch.policy_batches) == 1 and num_epochs == 1
                and not shuffle_batch_per_epoch and not num_total_minibatches and minibatch_size
                and self.config.num_learners <= 1):
            (module_id, columns), = batch.policy_batches.items()
            rows = len(columns[Columns.ACTIONS])
            if module_id in self.module and rows and rows % minibatch_size == 0 and all(
                    isinstance(v, (torch.Tensor, dict)) for v in columns.values()):
                return _InOrderMinibatches(module_id, dict(columns), rows, minibatch_size)
        return super()._create_iterator_if_necessary(
            training_data=training_data, num_total_minibatches=num_total_minibatches, num_epochs=num_epochs,
            minibatch_size=minibatch_size, shuffle_batch_per_epoch=shuffle_batch_per_epoch, **kwargs)

    def _compute_off_policyness(self, batch) -> None:
        """RLlib logs (learner weights version − sampler weights version) per minibatch, only for batches carrying
        a ``weights_seq_no`` column; ours never do (the sampler acts with the learner's own module), so skip the
        per-minibatch empty ``log_dict``."""
        if any("weights_seq_no" in module_batch for module_batch in batch.values()):
            super()._compute_off_policyness(batch)

    def _log_steps_trained_metrics(self, batch) -> None:
        """Count trained rows per minibatch; logged once per update call (see after_gradient_based_update)."""
        for module_id, module_batch in batch.policy_batches.items():
            self._rows_trained[module_id] = self._rows_trained.get(module_id, 0) + len(module_batch)
        self._env_steps_trained += batch.env_steps()

    def _flush_trained_metrics(self) -> None:
        total = 0
        for module_id, rows in self._rows_trained.items():
            self.metrics.log_value((module_id, NUM_MODULE_STEPS_TRAINED), rows, reduce="sum")
            self.metrics.log_value((module_id, NUM_MODULE_STEPS_TRAINED_LIFETIME), rows, reduce="lifetime_sum")
            total += rows
        self.metrics.log_value((ALL_MODULES, NUM_MODULE_STEPS_TRAINED), total, reduce="sum")
        self.metrics.log_value((ALL_MODULES, NUM_MODULE_STEPS_TRAINED_LIFETIME), total, reduce="lifetime_sum")
        self.metrics.log_value((ALL_MODULES, NUM_ENV_STEPS_TRAINED), self._env_steps_trained, reduce="sum")
        self.metrics.log_value((ALL_MODULES, NUM_ENV_STEPS_TRAINED_LIFETIME), self._env_steps_trained,
                               reduce="lifetime_sum")
        self._rows_trained, self._env_steps_trained = {}, 0

    # --------------------------------------------------------------------------------------------- target nets
    def after_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().after_gradient_based_update(timesteps=timesteps)
        self._flush_trained_metrics()

    def sync_target_networks(self) -> None:
        with torch.no_grad():
            for module in self.module._rl_modules.values():
                for main, target in module.unwrapped().get_target_network_pairs():
                    torch._foreach_copy_(list(target.parameters()), list(main.parameters()))
        self.num_target_updates += 1

    def pop_td_errors(self) -> torch.Tensor:
        """|TD errors| [members, rows] of the minibatches since the last call, in row order."""
        td = torch.cat(self.td_errors, dim=1)
        self.td_errors = []
        return td

    # --------------------------------------------------------------------------------------------- state
    def get_state(self, *args, **kwargs):
        state = super().get_state(*args, **kwargs)
        state["multinav_counters"] = {
            "num_target_updates": self.num_target_updates,
            "num_sgd_steps": self.num_sgd_steps, "num_skipped_steps": self.num_skipped_steps}
        return state

    def set_state(self, state) -> None:
        super().set_state(state)
        counters = state.get("multinav_counters")
        if counters:
            self.num_target_updates = counters["num_target_updates"]
            self.num_sgd_steps = counters["num_sgd_steps"]
            self.num_skipped_steps = counters["num_skipped_steps"]
