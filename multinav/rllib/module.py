"""The Q-network RLModule of the deep level: Dueling Q-nets stacked as an ensemble, one or two per seed.

Architecture of each member (the paper's "[64, 64, 64·|D|]" network with per-automaton-state blocks, appendix):

* dense layers ``hiddens`` (ReLU) on the 6-d robot state, shared by all automaton states;
* one ``block_units``-unit dense block per automaton state q (ReLU), selected by q;
* linear dueling heads on the selected block: Q(s, a) = V(s) + A(s, a) − mean_a A(s, a).

Only the selected block of each row is computed. A pass of the paper's net is one C++ call, its backward another
(:func:`multinav.rllib.per_state.dueling_q`): each member's rows go through its net, runs of equal automaton states
(the sampler sorts its minibatches) through their state's block. Training steps the paper's net in one C++ call per
SGD step (:class:`~multinav.rllib.per_state.WholeSGDStep`, from the learner), the same maths as the passes here. The reference network, and the paper's where the
kernels cannot be built, run torch's ops: :class:`Routing` groups the rows of every member into runs of one state, and
a per-state layer is one call over all (member, state) runs (:func:`~multinav.rllib.per_state.per_state_relu`, C++
or torch's grouped matmul). Computing all |D| blocks with one batched matmul and keeping one would throw away 90% of
the FLOPs of a pass (measured: docs/investigations.md §Only the selected blocks). The
implementations block their products differently: results differ at float rounding level (one update from the same
state agrees to 1e-5), so a run at a fixed seed is bitwise the run of the same code only.

No BatchNorm: the reference's Keras BN was (most likely) never in training mode, so it was a learnable per-channel
affine map after ReLU, which the next linear layer can absorb; and BN in an RL module brings the train/eval-mode
pitfalls of RLlib #61961. Initialisation as the reference's Keras layers: Glorot-uniform kernels, zero biases.

**Members** sit on the leading axis of every parameter, in *groups*: a group is one seed's members, ``ACTIVE`` (trained
on the shaped reward, acts: ``forward_exploration``) and ``PASSIVE`` (true reward, the output: ``forward_inference``,
evaluation, restored policies) with shaping (Algorithm 1; in a ``tandem`` control both on the true reward), or a
single one that acts and is the output (plain DQN). The members share nothing but the tensors' leading axis: every layer is one batched matmul over it, so a
step of many costs far less than many steps of one. A module for a batch of seeds (``model_config["seeds"]``) holds
one group per seed, each initialised from that seed's own generator exactly as the module of that seed alone
(``model_config["seed"]``), so group g is, weight for weight, the solo module of seed g; the rows of a group are that
seed's (an input with a leading group axis), or shared by all (no group axis).
"""

from __future__ import annotations

import copy
import logging
import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import TargetNetworkAPI
from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule

from multinav.rllib.per_state import MembersQ, dueling_q, per_state_relu


class _RLlibOwnDeprecation(logging.Filter):
    """Drops the DeprecationWarning that RLlib's own ``RLModule.__init__`` logs on every module it builds (it makes
    the ``RLModuleConfig`` it deprecates): it is about RLlib's code, not ours, and `test`/`analyze` printed it."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "RLModule(config=[RLModuleConfig object])" not in record.getMessage()


logging.getLogger("ray._common.deprecation").addFilter(_RLlibOwnDeprecation())

ACTIVE, PASSIVE = 0, 1
STATE, AUTOMATON = "state", "automaton"
NEXT_OBS = Columns.NEXT_OBS
#: Which members of a stacked net a pass uses: all (None), a contiguous range (views), or indices (copies).
Members = slice | torch.Tensor | None


def _glorot(shape: tuple[int, ...], fan_in: int, fan_out: int, gen: torch.Generator) -> torch.Tensor:
    bound = math.sqrt(6.0 / (fan_in + fan_out))
    return (torch.rand(shape, generator=gen) * 2 - 1) * bound


def _stack_groups(seeds: list[int], draw) -> list[nn.Parameter]:
    """Parameters of one group per seed, each drawn by ``draw(generator)`` from that seed alone, concatenated on the
    member axis (so group g of a batch equals the net of seed g alone)."""
    parts = [draw(torch.Generator().manual_seed(int(seed))) for seed in seeds]
    return [nn.Parameter(torch.cat(tensors)) for tensors in zip(*parts)]


#: Why a checkpoint in the layout before batched seeds is refused (per-state kernels as [members, in, |D|·units],
#: one Adam step count per tensor): no committed result needs it, and reading it was code kept for nothing else.
OLD_LAYOUT = ("the checkpoint was written by an older multinav (its layout before batched seeds), which this version "
              "no longer reads: retrain the level")


class OldCheckpointLayout(ValueError):
    """A checkpoint in the layout before batched seeds (:data:`OLD_LAYOUT`), which this version refuses."""

    def __init__(self):
        super().__init__(OLD_LAYOUT)


class Routing:
    """The rows of every member in runs of one automaton state, so a layer with one kernel per automaton state is one
    call over the runs (:func:`~multinav.rllib.per_state.per_state_relu`), computing only the kernel each row
    selects.

    A member's runs are taken in the order its rows come when that gives no more of them than sorting could (|D|),
    and its rows are sorted by automaton state otherwise; the choice is per member, so a member's groups (and their
    float rounding) are the same alone or in a batch. The sampler sorts each minibatch by the automaton state of s
    (:meth:`multinav.rllib.level.DeepLevelTrainer._by_automaton_state`), so training passes on s run in input order,
    and those on s' nearly so (a transition rarely moves the automaton: one or two more runs per move); an acting
    pass has one row per member. Either way every row meets its own state's kernel.

    ``automaton`` [m, B]; inputs are put in routing order (:meth:`sort`), the layers run on them, outputs are put
    back in input order (:meth:`unsort`); both are the identity when the runs are taken as the rows come."""

    def __init__(self, automaton: torch.Tensor, n_automaton: int):
        # In numpy: a dozen ops on a few hundred integers, ~1 µs each against ~5-10 µs for torch's (measured here:
        # the routings of a training step, s and s', took 0.45 ms in torch of the 10-member step's ~5 ms).
        m, b = automaton.shape
        self.shape = (m, b)
        states = automaton.numpy().astype(np.int64, copy=False)
        key = (np.arange(m).reshape(m, 1) * n_automaton + states).reshape(-1)
        starts = self._run_starts(key)
        self.order: torch.Tensor | None = None
        resort = np.bincount(starts // b, minlength=m) > n_automaton  # per member
        if resort.any():
            order = np.where(resort.reshape(m, 1), states.argsort(axis=1, kind="stable"), np.arange(b))
            key = np.take_along_axis(key.reshape(m, b), order, axis=1).reshape(-1)
            starts = self._run_starts(key)
            self.order = torch.from_numpy(order)
        # Only the (member, state) runs that have rows: a run costs its rows, and an empty group in torch's grouped
        # matmul (the fallback of per_state_relu) costs far more (measured here, 10 members, 30 of 100 groups with
        # rows, forward and backward: 3.7 ms with all groups, 0.83 ms with the 30).
        self.key, self.groups = torch.from_numpy(key), torch.from_numpy(key[starts])
        self.offsets = torch.from_numpy(np.append(starts[1:], m * b).astype(np.int32))
        self.inverse: torch.Tensor | None = None

    @staticmethod
    def _run_starts(key: np.ndarray) -> np.ndarray:
        change = np.ones(key.shape, dtype=bool)
        np.not_equal(key[1:], key[:-1], out=change[1:])
        return np.flatnonzero(change)

    def sort(self, x: torch.Tensor) -> torch.Tensor:
        if self.order is None:
            return x
        return x.gather(1, self.order.unsqueeze(-1).expand(*self.shape, x.shape[-1]))

    def unsort(self, x: torch.Tensor) -> torch.Tensor:
        if self.order is None:
            return x
        if self.inverse is None:
            self.inverse = self.order.argsort(dim=1)
        return x.gather(1, self.inverse.unsqueeze(-1).expand(*self.shape, x.shape[-1]))

    def per_state_relu(self, x: torch.Tensor, kernel: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """relu(row @ kernel + bias) of its state for rows in routing order [m, B, in], kernels [m, |D|, in, out],
        biases [m, |D|, out] → [m, B, out] (:func:`multinav.rllib.per_state.per_state_relu`)."""
        m, b = self.shape
        return per_state_relu(x.reshape(m * b, x.shape[-1]), kernel.reshape(-1, *kernel.shape[2:]),
                              bias.reshape(-1, bias.shape[-1]), self.groups, self.offsets, self.key
                              ).view(m, b, kernel.shape[-1])

    def per_state_rows(self, table: torch.Tensor) -> torch.Tensor:
        """Each row's entry (routing order) of a per-state table [m, |D|, k] → [m, B, k]."""
        return table.reshape(-1, table.shape[-1]).index_select(0, self.key).view(*self.shape, table.shape[-1])


class _StackedNet(nn.Module):
    """What the stacked Q-nets share: groups of ``group`` members, member selection, input rows per member."""

    def _setup_groups(self, members: int, seed: int | list[int], n_automaton: int) -> list[int]:
        seeds = [seed] if isinstance(seed, int) else [int(s) for s in seed]
        self.group, self.groups, self.members, self.n_automaton = members, len(seeds), members * len(seeds), n_automaton
        return seeds

    def forward(self, state: torch.Tensor, automaton: torch.Tensor, members: Members = None) -> torch.Tensor:
        """Q-values [m, B, n_actions] of the selected members (default all) for states [B, state_dim] (or one batch
        per group, [g, B, state_dim]) in automaton states [B] (or [g, B])."""
        x, q = self._rows(state, automaton, members)
        route = Routing(q, self.n_automaton)
        return self.q_routed(route.sort(x), route, members)

    def _take(self, members: Members) -> list[torch.Tensor]:
        """The parameters of the selected members, in the order of :meth:`_parameter_list`."""
        params = self.__dict__.get("_parameters_in_order")
        if params is None:  # the parameters are updated in place, never replaced: listed once
            params = self.__dict__["_parameters_in_order"] = self._parameter_list()
        if members is None:
            return params
        if isinstance(members, slice):
            return [p[members] for p in params]
        return [p.index_select(0, members) for p in params]

    def _batches(self, state: torch.Tensor, automaton: torch.Tensor, members: Members):
        """The input as batches [b, B, d] and [b, B] and how many consecutive selected members share each batch:
        rows shared by all ([B, d]: one batch) or one batch per group of the selected members ([g, B, d])."""
        if members is None:
            m = self.members
        elif isinstance(members, slice):
            m = len(range(*members.indices(self.members)))
        else:
            m = members.numel()
        if state.dim() == 2:
            return state.unsqueeze(0), automaton.unsqueeze(0), m
        if state.shape[0] * self.group != m:
            raise ValueError(f"{state.shape[0]} batches of rows for {m} members in groups of {self.group}")
        return state, automaton, self.group

    def _rows(self, state: torch.Tensor, automaton: torch.Tensor, members: Members):
        """[m, B, d] states and [m, B] automaton states of the selected members (:meth:`_batches`, repeated)."""
        x, q, share = self._batches(state, automaton, members)
        if share > 1:
            return x.repeat_interleave(share, dim=0), q.repeat_interleave(share, dim=0)
        return x, q

    def members_call(self) -> MembersQ | None:
        """The C++ call that computes some members' Q-values and greedy actions from the parameters in place
        (:class:`~multinav.rllib.per_state.MembersQ`; made once: the parameters are updated in place, never
        replaced), or None without the kernels."""
        if "_members_q" not in self.__dict__:
            self.__dict__["_members_q"] = MembersQ.build(self.network, self.whole_step_parameters())
        return self.__dict__["_members_q"]

    def member_index(self, members: Members) -> torch.Tensor:
        """The selected members as indices into the stack."""
        if members is None:
            return torch.arange(self.members)
        if isinstance(members, slice):
            return torch.arange(*members.indices(self.members))
        return members.long()

    def __getstate__(self):
        # A copy (the target net is a deepcopy) must not keep a call that points into this net's parameters.
        state = dict(super().__getstate__())
        state.pop("_members_q", None)
        return state

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "block_w"
        if key in state_dict and len(state_dict[key].shape) == 3:
            raise OldCheckpointLayout
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


class StackedDuelingQNet(_StackedNet):
    """Independent Dueling Q-nets with per-automaton-state blocks, stored as stacked weights: ``members`` per group,
    one group per initialisation seed (``seed``: an int, or a list for a batch of seeds)."""

    network = "paper"

    def __init__(self, members: int, state_dim: int, n_automaton: int, n_actions: int, hiddens: list[int],
                 block_units: int, seed: int | list[int]):
        super().__init__()
        seeds = self._setup_groups(members, seed, n_automaton)
        self.n_actions, self.block_units = n_actions, block_units

        def draw(gen: torch.Generator) -> list[torch.Tensor]:
            m, tensors, fan_in = members, [], state_dim
            for width in hiddens:
                tensors += [_glorot((m, fan_in, width), fan_in, width, gen), torch.zeros(m, 1, width)]
                fan_in = width
            # Blocks [members, |D|, in, units]; dueling heads fused: column 0 is V, columns 1.. are A (both linear,
            # Glorot per head as two Keras layers).
            tensors.append(torch.stack([_glorot((m, fan_in, block_units), fan_in, block_units, gen)
                                        for _ in range(n_automaton)], dim=1))
            tensors.append(torch.zeros(m, n_automaton, block_units))
            tensors.append(torch.cat([_glorot((m, block_units, 1), block_units, 1, gen),
                                      _glorot((m, block_units, n_actions), block_units, n_actions, gen)], dim=2))
            tensors.append(torch.zeros(m, 1, 1 + n_actions))
            return tensors

        params, n = _stack_groups(seeds, draw), len(hiddens)
        self.block_w, self.block_b, self.head_w, self.head_b = params[2 * n:]
        self.weights = nn.ParameterList(params[0:2 * n:2])
        self.biases = nn.ParameterList(params[1:2 * n:2])

    def _parameter_list(self) -> list[torch.Tensor]:
        return [self.block_w, self.block_b, self.head_w, self.head_b, *self.weights, *self.biases]

    def whole_step_parameters(self) -> list[torch.Tensor]:
        """The parameters in the order of the C++ whole SGD step (:class:`per_state.WholeSGDStep`): the hidden
        layers' weights and biases first, then block_w, block_b, head_w, head_b."""
        params = self._take(None)
        return params[4:] + params[:4]

    def forward(self, state: torch.Tensor, automaton: torch.Tensor, members: Members = None) -> torch.Tensor:
        block_w, block_b, head_w, head_b, *layers = self._take(members)  # one C++ call a pass, if they are built
        n = len(layers) // 2
        x, states, share = self._batches(state, automaton, members)  # the C++ pass reads each member's batch
        q = dueling_q(x, states, layers[:n], layers[n:], block_w, block_b, head_w, head_b, share)
        return super().forward(state, automaton, members) if q is None else q

    def q_routed(self, h: torch.Tensor, route: Routing, members: Members = None) -> torch.Tensor:
        """Q-values in input row order of rows in the routing order of :meth:`route`."""
        block_w, block_b, head_w, head_b, *layers = self._take(members)
        n = len(layers) // 2
        for w, bias in zip(layers[:n], layers[n:]):
            h = torch.baddbmm(bias, h, w).relu_()  # in place: baddbmm's backward does not read its output
        z = route.per_state_relu(h, block_w, block_b)
        out = torch.baddbmm(head_b, z, head_w)
        value, adv = out[..., :1], out[..., 1:]
        return route.unsort(value + adv - adv.mean(dim=-1, keepdim=True))


class StackedReferenceQNet(_StackedNet):
    """Stacked copies of the reference's RLlib 1.13 graph (docs/reference.md §Network), for ablations; groups as
    :class:`StackedDuelingQNet`.

    Per member: dense ``hiddens`` (ReLU, then a learnable per-unit affine map: the reference's Keras BatchNorm, which
    most likely never left inference mode); a ``block_units``-unit block per automaton state (ReLU, then an affine map
    with one scale and shift per automaton state: that BN normalised the block axis); a 256-unit block output layer
    per automaton state with ReLU (RLlib set ``num_outputs`` to the default ``fcnet_hiddens[-1]`` = 256); selection of
    the block of the automaton state; dueling heads with a 256-unit ReLU hidden layer each (RLlib's default
    ``hiddens`` [256]). Only the selected block and block output layer of each row are computed (:class:`Routing`).
    """

    HEAD_UNITS = 256
    network = "reference"

    def __init__(self, members: int, state_dim: int, n_automaton: int, n_actions: int, hiddens: list[int],
                 block_units: int, seed: int | list[int]):
        super().__init__()
        seeds = self._setup_groups(members, seed, n_automaton)
        m, d, out = members, n_automaton, self.HEAD_UNITS
        self.block_units = block_units

        def draw(gen: torch.Generator) -> list[torch.Tensor]:
            def dense(fan_in: int, fan_out: int) -> list[torch.Tensor]:
                return [_glorot((m, fan_in, fan_out), fan_in, fan_out, gen), torch.zeros(m, 1, fan_out)]

            tensors, fan_in = [], state_dim
            for width in hiddens:
                tensors += [*dense(fan_in, width), torch.ones(m, 1, width), torch.zeros(m, 1, width)]
                fan_in = width
            tensors += [torch.stack([_glorot((m, fan_in, block_units), fan_in, block_units, gen) for _ in range(d)],
                                    dim=1),
                        torch.zeros(m, d, block_units), torch.ones(m, d, 1), torch.zeros(m, d, 1),
                        # Block output layer: [members, |D|, units, 256], one Dense per automaton state.
                        torch.stack([_glorot((m, block_units, out), block_units, out, gen) for _ in range(d)], dim=1),
                        torch.zeros(m, d, out)]
            return tensors + dense(out, out) + dense(out, out) + dense(out, 1) + dense(out, n_actions)

        params, n = _stack_groups(seeds, draw), 4 * len(hiddens)
        (self.block_w, self.block_b, self.block_scale, self.block_shift, self.out_w, self.out_b,
         self.value_hidden_w, self.value_hidden_b, self.adv_hidden_w, self.adv_hidden_b,
         self.value_w, self.value_b, self.adv_w, self.adv_b) = params[n:]
        self.weights, self.biases = nn.ParameterList(params[0:n:4]), nn.ParameterList(params[1:n:4])
        self.scales, self.shifts = nn.ParameterList(params[2:n:4]), nn.ParameterList(params[3:n:4])

    def _parameter_list(self) -> list[torch.Tensor]:
        return [self.block_w, self.block_b, self.block_scale, self.block_shift, self.out_w, self.out_b,
                self.value_hidden_w, self.value_hidden_b, self.adv_hidden_w, self.adv_hidden_b, self.value_w,
                self.value_b, self.adv_w, self.adv_b, *self.weights, *self.biases, *self.scales, *self.shifts]

    def whole_step_parameters(self) -> list[torch.Tensor]:
        """The parameters in the order of the C++ kernels (``ReferenceNet`` of per_state.cpp): the hidden layers'
        weights, biases, scales and shifts, then block_w ... adv_b as :meth:`_parameter_list` has them."""
        params = self._take(None)
        return params[14:] + params[:14]

    def forward(self, state: torch.Tensor, automaton: torch.Tensor, members: Members = None) -> torch.Tensor:
        """A pass without gradient (acting, evaluation, the s' passes of the autograd path) is one C++ call over
        the selected members (:meth:`members_call`); with gradient, or without the kernels, torch's ops."""
        call = None if torch.is_grad_enabled() and self.block_w.requires_grad else self.members_call()
        if call is None:
            return super().forward(state, automaton, members)
        x, states, share = self._batches(state, automaton, members)
        return call(self.member_index(members), x, states, share)[0]

    def q_routed(self, h: torch.Tensor, route: Routing, members: Members = None) -> torch.Tensor:
        """Q-values in input row order of rows in the routing order of :meth:`route`."""
        (block_w, block_b, block_scale, block_shift, out_w, out_b, value_hidden_w, value_hidden_b, adv_hidden_w,
         adv_hidden_b, value_w, value_b, adv_w, adv_b, *layers) = self._take(members)
        n = len(layers) // 4
        for w, bias, scale, shift in zip(layers[:n], layers[n:2 * n], layers[2 * n:3 * n], layers[3 * n:]):
            h = torch.relu(torch.baddbmm(bias, h, w)) * scale + shift
        z = route.per_state_relu(h, block_w, block_b)
        z = z * route.per_state_rows(block_scale) + route.per_state_rows(block_shift)
        z = route.per_state_relu(z, out_w, out_b)
        value = torch.baddbmm(value_b, torch.relu(torch.baddbmm(value_hidden_b, z, value_hidden_w)), value_w)
        adv = torch.baddbmm(adv_b, torch.relu(torch.baddbmm(adv_hidden_b, z, adv_hidden_w)), adv_w)
        return route.unsort(value + adv - adv.mean(dim=-1, keepdim=True))


#: ``model_config["network"]`` → the stacked Q-net class.
NETWORKS = {"paper": StackedDuelingQNet, "reference": StackedReferenceQNet}


def _split_obs(obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
    if isinstance(obs, dict):
        return obs[STATE], obs[AUTOMATON]
    raise TypeError(f"expected a dict observation with {STATE!r} and {AUTOMATON!r}, got {type(obs)}")


def _groups_first(state: torch.Tensor, automaton: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A training batch's rows: [n, d] (one group) as they are, rows-first [n, g, d] (one column per seed, as the
    learner's minibatches are sliced by row) as [g, n, d]."""
    if state.dim() == 3:
        return state.transpose(0, 1), automaton.t()
    return state, automaton


class ActivePassiveQModule(TorchRLModule, TargetNetworkAPI):
    """RLModule holding the active and the passive Q-nets (or one, without shaping) of one seed or of a batch of
    seeds, and their target nets.

    ``model_config``: ``members`` (per seed: 1 or 2), ``hiddens``, ``block_units``, ``network`` (``paper`` or
    ``reference``, see :data:`NETWORKS`), ``seed`` (initialisation; a batch of seeds: ``seeds``, one per group). The
    observation space is the product env's ``Dict(state=Box(d), automaton=Discrete(|Q|))``.

    * ``forward_exploration``: greedy actions and Q-values of each group's acting member (ε is applied by the
      sampler);
    * ``forward_inference``: greedy actions of each group's output member (passive if there is one);
    * ``forward_train``: online Q of obs (with gradient), online and target Q of next obs (without), every member of
      the groups in :attr:`train_groups` (None: all), for the Learner's double-Q loss.

    With one group and observations without a group axis, outputs have none either (RLlib's usual shapes).
    """

    def setup(self):
        cfg = dict(self.model_config or {})
        obs_space, act_space = self.observation_space, self.action_space
        if not (isinstance(obs_space, gym.spaces.Dict) and STATE in obs_space.spaces and AUTOMATON in obs_space.spaces):
            raise ValueError(f"ActivePassiveQModule needs a Dict(state, automaton) observation space, got {obs_space}")
        if not isinstance(act_space, gym.spaces.Discrete):
            raise ValueError(f"ActivePassiveQModule needs a Discrete action space, got {act_space}")
        self.members = int(cfg.get("members", 2))
        if self.members not in (1, 2):
            raise ValueError(f"members must be 1 or 2, got {self.members}")
        seeds = [int(s) for s in cfg["seeds"]] if cfg.get("seeds") is not None else [int(cfg.get("seed", 0))]
        self.groups = len(seeds)
        self.acting_member = ACTIVE
        self.output_member = PASSIVE if self.members == 2 else ACTIVE
        self.qnet = NETWORKS[cfg.get("network", "paper")](
            members=self.members, state_dim=int(obs_space[STATE].shape[0]), n_automaton=int(obs_space[AUTOMATON].n),
            n_actions=int(act_space.n), hiddens=list(cfg.get("hiddens", [64, 64])),
            block_units=int(cfg.get("block_units", 64)), seed=seeds if cfg.get("seeds") is not None else seeds[0])
        self.target_qnet: StackedDuelingQNet | None = None
        self.train_groups: list[int] | None = None  # set by the learner around an update of some seeds only

    def group_members(self, groups: list[int] | None) -> torch.Tensor | None:
        """Member indices of ``groups`` (None: every group, a pass over the whole stack)."""
        if groups is None or list(groups) == list(range(self.groups)):
            return None
        return torch.tensor([g * self.members + j for g in groups for j in range(self.members)])

    # ------------------------------------------------------------------------------------------- TargetNetworkAPI
    def make_target_networks(self) -> None:
        if self.target_qnet is None:
            self.target_qnet = copy.deepcopy(self.qnet)
            self.target_qnet.requires_grad_(False)

    def get_target_network_pairs(self):
        return [(self.qnet, self.target_qnet)]

    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        state, automaton = _groups_first(*_split_obs(batch[Columns.OBS]))
        with torch.no_grad():
            return {"q_target": self.target_qnet(state, automaton, self.group_members(self.train_groups))}

    # ------------------------------------------------------------------------------------------- forwards
    def q_values(self, obs: Any, group: int | None = None) -> torch.Tensor:
        """Q-values [members, B, A] of every member (default) or of one group's members."""
        state, automaton = _split_obs(obs)
        members = None if group is None else slice(group * self.members, (group + 1) * self.members)
        return self.qnet(state, automaton, members)

    def _greedy(self, obs: Any, member: int) -> dict[str, Any]:
        with torch.no_grad():
            q = self.q_values(obs)
            q = q.view(self.groups, self.members, *q.shape[1:])[:, member]
        if self.groups == 1 and _split_obs(obs)[0].dim() == 2:
            q = q[0]
        return {Columns.ACTIONS: q.argmax(dim=-1), "q_values": q}

    def _forward_inference(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._greedy(batch[Columns.OBS], self.output_member)

    def _forward_exploration(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._greedy(batch[Columns.OBS], self.acting_member)

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        state, automaton = _groups_first(*_split_obs(batch[Columns.OBS]))
        next_state, next_automaton = _groups_first(*_split_obs(batch[NEXT_OBS]))
        members = self.group_members(self.train_groups)
        q = self.qnet(state, automaton, members)
        with torch.no_grad():  # double Q: the online net picks a*, the target net values it
            q_next = self.qnet(next_state, next_automaton, members)
            q_target_next = self.target_qnet(next_state, next_automaton, members)
        return {"q": q, "q_next": q_next, "q_target_next": q_target_next}

    # The module has no mode-dependent layer (no BatchNorm, no dropout): RLlib's eval()/train() around every pass,
    # two walks over every submodule, would only cost time (86 µs a lockstep of 5 seeds, a third of acting).
    def forward_exploration(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._forward_exploration(batch, **kwargs)

    def forward_inference(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._forward_inference(batch, **kwargs)

    def train(self, mode: bool = True):
        """The walk over every submodule is done only when the mode changes (see above)."""
        if self.training != mode:
            super().train(mode)
        return self
