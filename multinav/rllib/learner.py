"""The TorchLearner that trains the active and the passive Q-nets on one replayed batch (Algorithm 1), for one seed
or for a batch of seeds in one stacked module.

Both members of a seed's group in :class:`~multinav.rllib.module.ActivePassiveQModule` see the same rows (that seed's
replay); the active member's target uses the shaped reward (column ``shaped_rewards``), the passive member's the true
reward (column ``rewards``). Per member: double-Q target r + γ·(1 − terminated)·Q_target(s', argmax_a Q(s', a))
(timeouts are not terminal unless ``timeout_terminal``, so they bootstrap), importance-weighted Huber loss,
global-norm gradient clipping, Adam. The members' losses are summed: they share no parameter, so the sum's gradient
is each member's own gradient; clipping is computed per member, as separate optimisers would, and
:class:`MemberAdam` is Adam per member (Adam is elementwise; each member keeps its own step count).

A batch of seeds: the columns are rows-first with one column per seed ([rows, seeds, ...], so minibatches are sliced
by row as RLlib does), and :meth:`ActivePassiveDQNLearner.update_groups` trains the members of some seeds only (a
seed whose update is due while the others' are not: ``update_on: episodes``, or a seed catching up after a resume).
Counters (SGD steps, skipped steps, target syncs) are per seed.

With the paper's network and the C++ kernels the same maths runs outside torch: an update call's SGD steps, in
order, in one call of :class:`~multinav.rllib.per_state.WholeSGDStep` (:meth:`ActivePassiveDQNLearner.
_uncompiled_update`); the torch path above runs for the reference network, or without a C++ compiler.

The target nets are synced by the sampler (:meth:`ActivePassiveDQNLearner.sync_target_networks`) every
``target_update_interval`` env steps: the sampler knows the env steps, and with SGD steps once per episode a check
after each update call would sync at episode ends instead.
The |TD errors| of every minibatch, per member, are kept in :attr:`ActivePassiveDQNLearner.td_errors` for the
replay priorities (a local learner: no Ray round trip).

**RLlib's private names still used** (``tests/test_algorithm.py::test_the_private_rllib_names_used_are_as_pinned``
fails if a Ray upgrade changes one), each because no public hook exists in RLlib 2.61:

* ``TorchLearner._uncompiled_update``: the only place between ``update`` and the optimiser where one call can run
  all of an update's SGD steps (the C++ whole step); the public ``compute_gradients`` / ``apply_gradients`` hooks
  run once per minibatch.
* ``Learner._create_iterator_if_necessary``: how ``update`` cuts a batch into minibatches; RLlib's iterator slices
  row by row (docs/rllib.md §Learner update call), and ``update`` takes no iterator of one's own.
* ``TorchLearner._compute_off_policyness`` and ``Learner._log_steps_trained_metrics``: per-minibatch metrics
  bookkeeping with no switch to turn off; here skipped (no ``weights_seq_no``) or summed once per call.
* ``update(..., _no_metrics_reduce=True)`` (from :meth:`multinav.rllib.level.DeepLevelTrainer.update`): the only
  way to skip the metrics reduce after every call; the trainer reduces once per evaluation instead.

**A torch name of the same kind** (pinned by
``tests/test_algorithm.py::test_the_private_torch_names_used_are_as_pinned``): torch wraps
``Optimizer.add_param_group`` / ``state_dict`` / ``load_state_dict`` in ``torch._disable_dynamo``, whose first call
imports ``torch._dynamo``: 2–4 s in every process that builds a learner (each deep trial, each ``test``), for a
compiler nothing here uses. :class:`MemberAdam` calls the functions it wraps (their ``__wrapped__``, which
``functools.wraps`` sets), the same code without the import.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from torch.optim.adam import adam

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

from multinav.rllib.module import NEXT_OBS, OldCheckpointLayout, _groups_first, _split_obs
from multinav.rllib.per_state import WholeSGDStep

logger = logging.getLogger(__name__)

SHAPED_REWARDS = "shaped_rewards"
WEIGHTS = "weights"
TERMINATEDS = Columns.TERMINATEDS
COUNTERS = ("num_target_updates", "num_sgd_steps", "num_skipped_steps")


def double_q_loss(q, q_next, q_target_next, actions, rewards, terminated, weights, gamma: float, delta: float):
    """Per-member importance-weighted Huber loss of the double-Q target, and the |TD errors|.

    ``q`` [M, n, A] online Q of s (with gradient), ``q_next`` / ``q_target_next`` [M, n, A] online / target Q of s',
    ``rewards``, ``actions``, ``terminated``, ``weights`` [M, n] (each member its rows' values). Returns
    (loss [M], |δ| [M, n]).
    """
    best_next = q_next.argmax(dim=-1, keepdim=True)
    q_next_value = q_target_next.gather(-1, best_next).squeeze(-1)
    target = rewards + gamma * (1.0 - terminated) * q_next_value
    q_taken = q.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    huber = torch.nn.functional.huber_loss(q_taken, target, reduction="none", delta=delta)
    return (weights * huber).mean(dim=1), (q_taken - target).detach().abs()


def clip_per_member_(grads: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """In place: clip each member's global gradient norm (leading axis) to ``max_norm``; returns the norms [M]."""
    members = grads[0].shape[0]
    norm = torch.stack([torch.linalg.vector_norm(g.reshape(members, -1), dim=1) for g in grads]).norm(dim=0)
    scale = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    if bool((scale < 1.0).any()):  # a scale of 1 leaves a gradient exactly as it is: skip the pass then
        torch._foreach_mul_(grads, [scale.view((members,) + (1,) * (g.dim() - 1)) for g in grads])
    return norm


def _by_group(column: torch.Tensor) -> torch.Tensor:
    """A batch column [n] (one seed) or rows-first [n, g] as [g, n]."""
    return column.unsqueeze(0) if column.dim() == 1 else column.t()


class MemberAdam(torch.optim.Optimizer):
    """Adam over parameters stacked on a leading member axis, each member stepped as a tensor of its own.

    A member's update is the same floating-point computation whether the member is alone, one of a batch of seeds,
    or stepped while the others are not. Torch's fused Adam kernel splits a tensor by position into a vectorised part
    and a scalar tail, which can round differently (1 ulp, in about 1 of 500 tensors of random tests here), so a
    member whose slice could fall in another member's tail is stepped on its own slices (views), with its own step
    count. A parameter whose slice per member is a multiple of 64 floats (of every vector width) has its members in
    whole vectors either way: with one thread, every member stepped and one step count for all, it is stepped as one
    tensor, bitwise the same, with less bookkeeping (10 stacked members of the paper's net: 0.48 against 0.54 ms per
    step). State per parameter: ``step`` [members] and Adam's ``exp_avg``/``exp_avg_sq``, so a member's slice is the
    state torch's Adam has for that member trained alone.
    """

    def __init__(self, params, members: int, lr: float, eps: float, fused: bool, betas=(0.9, 0.999)):
        super().__init__(params, {"lr": lr, "betas": betas, "eps": eps, "weight_decay": 0.0, "amsgrad": False,
                                  "maximize": False, "foreach": None, "capturable": False, "differentiable": False,
                                  "fused": fused, "decoupled_weight_decay": False})
        self.members = members
        self._views: dict[int, tuple] = {}  # per parameter: its members' views of (param, exp_avg, exp_avg_sq, step)
        self._same_step = True  # every member of every parameter has the same step count

    # Without torch._disable_dynamo's import of torch._dynamo (see the module docstring).
    add_param_group = torch.optim.Optimizer.add_param_group.__wrapped__
    state_dict = torch.optim.Optimizer.state_dict.__wrapped__

    def _member_views(self, p: torch.Tensor) -> tuple:
        views = self._views.get(id(p))
        if views is None:
            state = self.state[p]
            if not state:
                state["step"] = torch.zeros(self.members, dtype=torch.float32)
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            views = self._views[id(p)] = tuple(t.unbind(0) for t in (p, state["exp_avg"], state["exp_avg_sq"],
                                                                      state["step"]))
        return views

    def load_state_dict(self, state_dict: dict) -> None:
        torch.optim.Optimizer.load_state_dict.__wrapped__(self, state_dict)
        self._views = {}
        for p, state in self.state.items():
            if ("step" in state and state["step"].dim() == 0) or any(
                    key in state and state[key].shape != p.shape for key in ("exp_avg", "exp_avg_sq")):
                raise OldCheckpointLayout
        steps = [state["step"] for state in self.state.values() if "step" in state]
        self._same_step = not steps or bool((torch.cat(steps) == steps[0][0]).all())

    def zero_grad(self, set_to_none: bool = True) -> None:
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self, closure=None, members: list[int] | None = None):
        """One Adam step of ``members`` (default all) on the parameters that have gradients."""
        chosen = range(self.members) if members is None else members
        if members is not None and len(members) < self.members:
            self._same_step = False
        whole_ok = members is None and self._same_step and torch.get_num_threads() == 1
        for group in self.param_groups:
            slices: list[list[torch.Tensor]] = [[], [], [], [], []]  # params, grads, exp_avgs, exp_avg_sqs, steps
            counts = []
            for p in group["params"]:
                if p.grad is None:
                    continue
                params, exp_avgs, exp_avg_sqs, steps = self._member_views(p)  # (makes the state on first use)
                state = self.state[p]
                if whole_ok and group["fused"] and (p.numel() // self.members) % 64 == 0:
                    for out, tensor in zip(slices, (p, p.grad, state["exp_avg"], state["exp_avg_sq"],
                                                    state["step"][:1])):
                        out.append(tensor)
                else:
                    grads = p.grad.unbind(0)
                    for out, views in zip(slices, (params, grads, exp_avgs, exp_avg_sqs, steps)):
                        out.extend(views if members is None else [views[m] for m in chosen])
                counts.append(state["step"])
            if not slices[0]:
                continue
            beta1, beta2 = group["betas"]
            if group["fused"]:  # what torch.optim.adam's fused path does, without its per-call grouping by device
                if members is None:  # the counts, one tensor per parameter rather than one per member
                    torch._foreach_add_(counts, 1)
                else:
                    index = torch.tensor(list(chosen))
                    for count in counts:
                        count.index_add_(0, index, torch.ones(len(index)))
                torch._fused_adam_(*slices[:4], [], slices[4], lr=group["lr"], beta1=beta1, beta2=beta2,
                                   weight_decay=0.0, eps=group["eps"], amsgrad=False, maximize=False,
                                   grad_scale=None, found_inf=None)
            else:
                adam(*slices[:4], [], slices[4], foreach=False, fused=False, amsgrad=False, beta1=beta1,
                     beta2=beta2, lr=group["lr"], weight_decay=0.0, eps=group["eps"], maximize=False)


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
    ``fused_adam``, ``reward_columns`` (per member of a seed: ``"shaped_rewards"`` or ``"rewards"``).
    """

    def build(self) -> None:
        super().build()
        hp = self.config.learner_config_dict
        self.gamma = float(hp["gamma"])
        self.grad_clip = float(hp["grad_clip"])
        self.huber_delta = float(hp["huber_delta"])
        self.reward_columns = list(hp["reward_columns"])
        self.td_errors: list[torch.Tensor] = []
        self._rows_trained, self._env_steps_trained = {}, 0
        (module_id, module), = self.module.items()
        self.module_id, self.qmodule = module_id, module.unwrapped()
        self.qmodule.make_target_networks()
        if len(self.reward_columns) != self.qmodule.members:
            raise ValueError(f"reward_columns {self.reward_columns} do not match the module's "
                             f"{self.qmodule.members} member(s) per seed")
        groups = self.qmodule.groups
        self.num_target_updates, self.num_sgd_steps, self.num_skipped_steps = ([0] * groups for _ in COUNTERS)
        self._members_ok: list[bool] = []
        self._whole_step: WholeSGDStep | None | bool = None  # False: no kernels (the autograd path)
        self._rows_per_step: int | None = None  # rows of an SGD step in a whole-step batch (None: all its rows)

    # --------------------------------------------------------------------------------------------- optimiser
    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        hp = self.config.learner_config_dict
        module = self.module[module_id]
        params = self.get_parameters(module)
        optimizer = MemberAdam(params, module.unwrapped().qnet.members, lr=float(hp["lr"]), eps=float(hp["adam_eps"]),
                               fused=bool(hp.get("fused_adam", True)))
        # Constant step size: no RLlib lr scheduler (the paper's lr is fixed).
        self.register_optimizer(module_id=module_id, optimizer=optimizer, params=params)

    # --------------------------------------------------------------------------------------------- update
    def update_groups(self, groups: list[int] | None, **update_kwargs):
        """``Learner.update`` of the members of ``groups`` (seed indices; None: all) on a rows-first batch with one
        column per seed of ``groups``."""
        self.qmodule.train_groups = groups
        try:
            return self.update(**update_kwargs)
        finally:
            self.qmodule.train_groups = None

    def _trained_groups(self) -> list[int]:
        groups = self.qmodule.train_groups
        return list(range(self.qmodule.groups)) if groups is None else list(groups)

    def _uncompiled_update(self, batch: dict, **kwargs):
        """SGD steps on a minibatch. The paper's net with the C++ kernels: every SGD step of the update call in one
        call (:class:`~multinav.rllib.per_state.WholeSGDStep`: the maths of the loss, clipping and Adam below, member
        after member while its weights are in cache; our iterator hands over the call's minibatches as one batch,
        ``_rows_per_step`` rows to a step), several times faster than the autograd path (docs/investigations.md
        §The learner's update path); otherwise TorchLearner's forward, loss, backward and step."""
        step = self._whole_step_for_update()
        if step is not None and list(batch) == [self.module_id]:
            return {}, {self.module_id: self._whole_sgd_steps(step, batch[self.module_id])}, {}
        return super()._uncompiled_update(batch, **kwargs)

    def _whole_step_for_update(self) -> WholeSGDStep | None:
        """The whole-step call for the current tensors (made on first use, again if Adam's state was replaced, as
        on a restore), or None: the autograd path (the reference network, no kernels)."""
        if self._whole_step is False:
            return None
        optimizer = self.get_optimizer(self.module_id)
        step = self._whole_step
        if step is None or step.tensors[2][0] is not optimizer.state[step.tensors[0][0]].get("exp_avg"):
            step = self._whole_step = self._make_whole_step(optimizer) or False
        return step or None

    def _whole_sgd_steps(self, step: WholeSGDStep, columns) -> torch.Tensor:
        members = self.qmodule.members
        groups = self._trained_groups()
        state, automaton = _groups_first(*_split_obs(columns[Columns.OBS]))
        next_state, next_automaton = _groups_first(*_split_obs(columns[NEXT_OBS]))
        if state.dim() == 2:  # one seed: a batch of one group
            state, automaton, next_state, next_automaton = (t.unsqueeze(0) for t in (state, automaton, next_state,
                                                                                      next_automaton))
        rewards = torch.stack([_by_group(columns[c]) for c in self.reward_columns], dim=1)  # [g, members, n]
        optimizer = self.get_optimizer(self.module_id)
        hp = optimizer.param_groups[0]
        td_abs, losses, norms, stepped = step(
            [g * members + j for g in groups for j in range(members)], members, state, automaton, next_state,
            next_automaton, _by_group(columns[Columns.ACTIONS]), rewards.reshape(-1, rewards.shape[-1]),
            _by_group(columns[TERMINATEDS]), _by_group(columns[WEIGHTS]),
            rows_per_step=self._rows_per_step or state.shape[1], gamma=self.gamma, huber_delta=self.huber_delta,
            grad_clip=self.grad_clip, lr=hp["lr"], betas=hp["betas"], eps=hp["eps"])
        self.td_errors.append(td_abs)
        self.last_losses, self._last_grad_norm = losses[-1], norms[-1]
        for finite in stepped:
            if self._count_sgd_step(groups, finite) != groups:
                optimizer._same_step = False  # (MemberAdam's own record: members stepped apart)
        return losses[-1].sum()

    def _make_whole_step(self, optimizer) -> WholeSGDStep | None:
        online, target = self.qmodule.qnet.whole_step_parameters(), self.qmodule.target_qnet.whole_step_parameters()
        for p in online:
            optimizer._member_views(p)  # Adam's state, made on first use
        adam = [optimizer.state[p] for p in online]
        return WholeSGDStep.build(self.qmodule.qnet.network, online, target,
                                  *([s[k] for s in adam] for k in ("exp_avg", "exp_avg_sq", "step")))

    def _count_sgd_step(self, groups: list[int], finite: list[bool]) -> list[int]:
        """Count an SGD step of ``groups``; a seed whose gradient is not finite (``finite``) skips it. Returns the
        seeds stepped."""
        stepped = []
        for g, ok in zip(groups, finite):
            self.num_sgd_steps[g] += 1
            if ok:
                stepped.append(g)
            else:
                self.num_skipped_steps[g] += 1
                logger.warning("non-finite gradient: skipping this SGD step of seed index %d (%d so far)", g,
                               self.num_skipped_steps[g])
        return stepped

    # --------------------------------------------------------------------------------------------- loss
    def compute_loss_for_module(self, *, module_id, config, batch: dict[str, Any], fwd_out: dict[str, Any]):
        members = self.qmodule.members
        rewards = torch.stack([_by_group(batch[column]) for column in self.reward_columns], dim=1)  # [g, members, n]
        per_member = lambda column: _by_group(column).repeat_interleave(members, dim=0)  # noqa: E731
        loss_per_member, td_abs = double_q_loss(
            fwd_out["q"], fwd_out["q_next"], fwd_out["q_target_next"], per_member(batch[Columns.ACTIONS].long()),
            rewards.reshape(-1, rewards.shape[-1]), per_member(batch[TERMINATEDS].float()),
            per_member(batch[WEIGHTS]), self.gamma, self.huber_delta)
        self.td_errors.append(td_abs)
        self.last_losses = loss_per_member.detach()
        return loss_per_member.sum()

    # --------------------------------------------------------------------------------------------- gradients
    def postprocess_gradients(self, gradients_dict):
        """Global-norm clipping per member (the leading axis of every parameter); flags non-finite gradients."""
        grads = [g for g in gradients_dict.values() if g is not None]
        if not grads:
            return gradients_dict
        norm = clip_per_member_(grads, self.grad_clip)
        self._members_ok = torch.isfinite(norm).tolist()
        self._last_grad_norm = norm
        return gradients_dict

    def apply_gradients(self, gradients_dict) -> None:
        """Step the members of the trained seeds, except a seed with a non-finite gradient (its step is skipped
        and counted, as a lone seed's whole step would be)."""
        members = self.qmodule.members
        groups = self._trained_groups()
        ok = self._members_ok
        stepped = self._count_sgd_step(groups, [all(ok[g * members:(g + 1) * members]) for g in groups])
        if not stepped:
            return
        chosen = None if len(stepped) == self.qmodule.groups else [g * members + j for g in stepped
                                                                      for j in range(members)]
        self.get_optimizer(self.module_id).step(members=chosen)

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
                # The whole-step call takes all of them at once, minibatch after minibatch (_uncompiled_update).
                whole = module_id == self.module_id and self._whole_step_for_update() is not None
                self._rows_per_step = minibatch_size if whole else None
                return _InOrderMinibatches(module_id, dict(columns), rows, rows if whole else minibatch_size)
        self._rows_per_step = None  # RLlib's minibatches: one SGD step each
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

    def sync_target_networks(self, groups: list[int] | None = None) -> None:
        """Copy the online nets of ``groups`` (default all) into their target nets."""
        members = self.qmodule.group_members(groups)
        with torch.no_grad():
            for main, target in self.qmodule.get_target_network_pairs():
                if members is None:
                    torch._foreach_copy_(list(target.parameters()), list(main.parameters()))
                else:
                    for t, p in zip(target.parameters(), main.parameters()):
                        t.index_copy_(0, members, p.index_select(0, members))
        for g in (range(self.qmodule.groups) if groups is None else groups):
            self.num_target_updates[g] += 1

    def pop_td_errors(self) -> torch.Tensor:
        """|TD errors| [members, rows] of the minibatches since the last call, in row order."""
        td = torch.cat(self.td_errors, dim=1)
        self.td_errors = []
        return td

    # --------------------------------------------------------------------------------------------- state
    def get_state(self, *args, **kwargs):
        state = super().get_state(*args, **kwargs)
        state["multinav_counters"] = {name: list(getattr(self, name)) for name in COUNTERS}
        return state

    def set_state(self, state) -> None:
        super().set_state(state)
        counters = state.get("multinav_counters")
        if counters:  # a list per seed (a scalar: a checkpoint of one seed before batches)
            for name in COUNTERS:
                value = counters[name]
                setattr(self, name, [int(v) for v in value] if isinstance(value, (list, tuple)) else [int(value)])

    def group_state(self, group: int) -> dict:
        """The learner state of one seed of the batch, as the learner of that seed alone has it (its members'
        slices of the module, target and Adam state; its counters): what its checkpoint holds."""
        state = self.get_state(not_components="metrics_logger")
        members = self.qmodule.members
        part = slice(group * members, (group + 1) * members)

        def cut(tree):
            return {k: cut(v) if isinstance(v, dict) else v[part] for k, v in tree.items()}

        state["rl_module"] = {mid: cut(module) for mid, module in state["rl_module"].items()}
        for optimizer in state["optimizer"].values():
            optimizer["state"]["state"] = {i: cut(s) for i, s in optimizer["state"]["state"].items()}
        state["multinav_counters"] = {name: [values[group]] for name, values in state["multinav_counters"].items()}
        return state

    def set_group_states(self, states: dict[int, dict]) -> None:
        """Load the states of some seeds (each as :meth:`group_state` gives it) into their slices of the batch."""
        full = self.get_state(not_components="metrics_logger")
        members = self.qmodule.members
        for group, state in states.items():
            part = slice(group * members, (group + 1) * members)

            def paste(into, tree):
                for k, v in tree.items():
                    if isinstance(v, dict):
                        paste(into[k], v)
                    elif np.shape(v) != into[k][part].shape:
                        raise OldCheckpointLayout
                    else:
                        into[k][part] = v

            for mid, module in state["rl_module"].items():
                paste(full["rl_module"][mid], module)
            for name, optimizer in state["optimizer"].items():
                into = full["optimizer"][name]["state"]["state"]
                for i, s in optimizer["state"]["state"].items():
                    s = dict(s)
                    if np.ndim(s["step"]) == 0:
                        raise OldCheckpointLayout
                    paste(into.setdefault(i, {k: np.zeros((self.qmodule.qnet.members,) + np.shape(v)[1:],
                                                          dtype=np.asarray(v).dtype) for k, v in s.items()}), s)
            counters = state.get("multinav_counters") or {}
            for name in COUNTERS:
                value = counters.get(name, 0)
                full["multinav_counters"][name][group] = int(value[0] if isinstance(value, (list, tuple)) else value)
        self.set_state(full)
