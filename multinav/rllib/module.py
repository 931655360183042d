"""The Q-network RLModule of the deep level: one or two Dueling Q-nets stacked as an ensemble.

Architecture of each member (the paper's "[64, 64, 64·|D|]" network with per-automaton-state blocks, appendix):

* dense layers ``hiddens`` (ReLU) on the 6-d robot state, shared by all automaton states;
* one ``block_units``-unit dense block per automaton state q (ReLU), selected by q: computed for all blocks with a
  single batched matmul and then gathered, not looped in Python;
* linear dueling heads on the selected block: Q(s, a) = V(s) + A(s, a) − mean_a A(s, a).

No BatchNorm: the reference's Keras BN was (most likely) never in training mode, so it was a learnable per-channel
affine map after ReLU, which the next linear layer can absorb; and BN in an RL module brings the train/eval-mode
pitfalls of RLlib #61961. Initialisation as the reference's Keras layers: Glorot-uniform kernels, zero biases.

With two members (Algorithm 1), member ``ACTIVE`` is trained on the shaped reward and acts (``forward_exploration``),
member ``PASSIVE`` on the true reward and is the output (``forward_inference``, evaluation, restored policies). The
members share nothing but the tensors' leading axis: every layer is one ``baddbmm`` over the member axis, so a step
of both costs barely more than a step of one (rllib-notes: ≈1.8× faster than two modules). With one member (no
shaping: plain DQN) the same member acts and is the output.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import torch
from torch import nn

from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import TargetNetworkAPI
from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule

ACTIVE, PASSIVE = 0, 1
STATE, AUTOMATON = "state", "automaton"
NEXT_OBS = Columns.NEXT_OBS


def _glorot(shape: tuple[int, int, int], fan_in: int, fan_out: int, gen: torch.Generator) -> torch.Tensor:
    bound = math.sqrt(6.0 / (fan_in + fan_out))
    return (torch.rand(shape, generator=gen) * 2 - 1) * bound


class StackedDuelingQNet(nn.Module):
    """``members`` independent Dueling Q-nets with per-automaton-state blocks, stored as stacked weights."""

    def __init__(self, members: int, state_dim: int, n_automaton: int, n_actions: int, hiddens: list[int],
                 block_units: int, seed: int):
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.members, self.n_automaton, self.n_actions, self.block_units = members, n_automaton, n_actions, block_units
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        fan_in = state_dim
        for width in hiddens:
            self.weights.append(nn.Parameter(_glorot((members, fan_in, width), fan_in, width, gen)))
            self.biases.append(nn.Parameter(torch.zeros(members, 1, width)))
            fan_in = width
        # Blocks: kernel [members, in, |D|·units] so all blocks are one bmm; bias [members, |D|, units].
        self.block_w = nn.Parameter(torch.cat(
            [_glorot((members, fan_in, block_units), fan_in, block_units, gen) for _ in range(n_automaton)], dim=2))
        self.block_b = nn.Parameter(torch.zeros(members, n_automaton, block_units))
        # Dueling heads fused: column 0 is V, columns 1.. are A (both linear; Glorot per head as two Keras layers).
        self.head_w = nn.Parameter(torch.cat([_glorot((members, block_units, 1), block_units, 1, gen),
                                              _glorot((members, block_units, n_actions), block_units, n_actions, gen)],
                                             dim=2))
        self.head_b = nn.Parameter(torch.zeros(members, 1, 1 + n_actions))

    def forward(self, state: torch.Tensor, automaton: torch.Tensor) -> torch.Tensor:
        """Q-values [members, B, n_actions] of states [B, state_dim] in automaton states [B]."""
        m, b = self.members, state.shape[0]
        h = state.unsqueeze(0).expand(m, b, state.shape[1])
        for w, bias in zip(self.weights, self.biases):
            h = torch.relu(torch.baddbmm(bias, h, w))
        q = automaton.long()
        blocks = torch.bmm(h, self.block_w).view(m, b, self.n_automaton, self.block_units)
        index = q.view(1, b, 1, 1).expand(m, b, 1, self.block_units)
        z = torch.relu(blocks.gather(2, index).squeeze(2) + self.block_b[:, q])
        out = torch.baddbmm(self.head_b, z, self.head_w)
        value, adv = out[..., :1], out[..., 1:]
        return value + adv - adv.mean(dim=-1, keepdim=True)


class StackedReferenceQNet(nn.Module):
    """``members`` stacked copies of the reference's RLlib 1.13 graph (facts §3.6), for ablations.

    Per member: dense ``hiddens`` (ReLU, then a learnable per-unit affine map: the reference's Keras BatchNorm, which
    most likely never left inference mode); a ``block_units``-unit block per automaton state (ReLU, then an affine map
    with one scale and shift per automaton state: that BN normalised the block axis); a 256-unit block output layer
    per automaton state with ReLU (RLlib set ``num_outputs`` to the default ``fcnet_hiddens[-1]`` = 256); selection of
    the block of the automaton state; dueling heads with a 256-unit ReLU hidden layer each (RLlib's default
    ``hiddens`` [256]). Only the selected block's output layer is computed (its weights gathered per row): the full
    layer for all 10 states would be 10× the FLOPs of the rest of the net.
    """

    HEAD_UNITS = 256

    def __init__(self, members: int, state_dim: int, n_automaton: int, n_actions: int, hiddens: list[int],
                 block_units: int, seed: int):
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        m, d, out = members, n_automaton, self.HEAD_UNITS
        self.members, self.n_automaton, self.block_units = members, n_automaton, block_units

        def dense(fan_in: int, fan_out: int, copies: int = 1) -> tuple[nn.Parameter, nn.Parameter]:
            w = torch.cat([_glorot((m, fan_in, fan_out), fan_in, fan_out, gen) for _ in range(copies)], dim=2)
            return nn.Parameter(w), nn.Parameter(torch.zeros(m, 1, fan_out * copies))

        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        self.scales, self.shifts = nn.ParameterList(), nn.ParameterList()
        fan_in = state_dim
        for width in hiddens:
            w, b = dense(fan_in, width)
            self.weights.append(w)
            self.biases.append(b)
            self.scales.append(nn.Parameter(torch.ones(m, 1, width)))
            self.shifts.append(nn.Parameter(torch.zeros(m, 1, width)))
            fan_in = width
        self.block_w, block_b = dense(fan_in, block_units, d)
        self.block_b = nn.Parameter(block_b.view(m, d, block_units).detach().clone())
        self.block_scale = nn.Parameter(torch.ones(m, d, 1))
        self.block_shift = nn.Parameter(torch.zeros(m, d, 1))
        # Block output layer: [members, |D|, units, 256], one Dense per automaton state.
        self.out_w = nn.Parameter(torch.stack([_glorot((m, block_units, out), block_units, out, gen)
                                               for _ in range(d)], dim=1))
        self.out_b = nn.Parameter(torch.zeros(m, d, out))
        self.value_hidden_w, self.value_hidden_b = dense(out, out)
        self.adv_hidden_w, self.adv_hidden_b = dense(out, out)
        self.value_w, self.value_b = dense(out, 1)
        self.adv_w, self.adv_b = dense(out, n_actions)

    def forward(self, state: torch.Tensor, automaton: torch.Tensor) -> torch.Tensor:
        m, b = self.members, state.shape[0]
        h = state.unsqueeze(0).expand(m, b, state.shape[1])
        for w, bias, scale, shift in zip(self.weights, self.biases, self.scales, self.shifts):
            h = torch.relu(torch.baddbmm(bias, h, w)) * scale + shift
        q = automaton.long()
        blocks = torch.bmm(h, self.block_w).view(m, b, self.n_automaton, self.block_units)
        index = q.view(1, b, 1, 1).expand(m, b, 1, self.block_units)
        z = torch.relu(blocks.gather(2, index).squeeze(2) + self.block_b[:, q])
        z = z * self.block_scale[:, q] + self.block_shift[:, q]
        z = torch.relu(torch.einsum("mbu,mbuo->mbo", z, self.out_w[:, q]) + self.out_b[:, q])
        value = torch.baddbmm(self.value_b, torch.relu(torch.baddbmm(self.value_hidden_b, z, self.value_hidden_w)),
                              self.value_w)
        adv = torch.baddbmm(self.adv_b, torch.relu(torch.baddbmm(self.adv_hidden_b, z, self.adv_hidden_w)),
                            self.adv_w)
        return value + adv - adv.mean(dim=-1, keepdim=True)


#: ``model_config["network"]`` → the stacked Q-net class.
NETWORKS = {"paper": StackedDuelingQNet, "reference": StackedReferenceQNet}


def _split_obs(obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
    if isinstance(obs, dict):
        return obs[STATE], obs[AUTOMATON]
    raise TypeError(f"expected a dict observation with {STATE!r} and {AUTOMATON!r}, got {type(obs)}")


class ActivePassiveQModule(TorchRLModule, TargetNetworkAPI):
    """RLModule holding the active and the passive Q-nets (or one, without shaping) and their target nets.

    ``model_config``: ``members`` (1 or 2), ``hiddens``, ``block_units``, ``network`` (``paper`` or ``reference``,
    see :data:`NETWORKS`), ``seed`` (initialisation). The observation
    space is the product env's ``Dict(state=Box(d), automaton=Discrete(|Q|))``.

    * ``forward_exploration``: greedy actions and Q-values of the acting member (ε is applied by the sampler);
    * ``forward_inference``: greedy actions of the output member (passive if there is one);
    * ``forward_train``: online Q of obs (with gradient), online and target Q of next obs (without),
      all members, for the Learner's double-Q loss.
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
        self.acting_member = ACTIVE
        self.output_member = PASSIVE if self.members == 2 else ACTIVE
        self.qnet = NETWORKS[cfg.get("network", "paper")](
            members=self.members, state_dim=int(obs_space[STATE].shape[0]), n_automaton=int(obs_space[AUTOMATON].n),
            n_actions=int(act_space.n), hiddens=list(cfg.get("hiddens", [64, 64])),
            block_units=int(cfg.get("block_units", 64)), seed=int(cfg.get("seed", 0)))
        self.target_qnet: StackedDuelingQNet | None = None

    # ------------------------------------------------------------------------------------------- TargetNetworkAPI
    def make_target_networks(self) -> None:
        if self.target_qnet is None:
            self.target_qnet = copy.deepcopy(self.qnet)
            self.target_qnet.requires_grad_(False)

    def get_target_network_pairs(self):
        return [(self.qnet, self.target_qnet)]

    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        state, automaton = _split_obs(batch[Columns.OBS])
        with torch.no_grad():
            return {"q_target": self.target_qnet(state, automaton)}

    # ------------------------------------------------------------------------------------------- forwards
    def q_values(self, obs: Any) -> torch.Tensor:
        state, automaton = _split_obs(obs)
        return self.qnet(state, automaton)

    def _forward_inference(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        with torch.no_grad():
            q = self.q_values(batch[Columns.OBS])[self.output_member]
        return {Columns.ACTIONS: q.argmax(dim=-1), "q_values": q}

    def _forward_exploration(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        with torch.no_grad():
            q = self.q_values(batch[Columns.OBS])[self.acting_member]
        return {Columns.ACTIONS: q.argmax(dim=-1), "q_values": q}

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        state, automaton = _split_obs(batch[Columns.OBS])
        next_state, next_automaton = _split_obs(batch[NEXT_OBS])
        q = self.qnet(state, automaton)
        with torch.no_grad():  # double Q: the online net picks a*, the target net values it
            q_next = self.qnet(next_state, next_automaton)
            q_target_next = self.target_qnet(next_state, next_automaton)
        return {"q": q, "q_next": q_next, "q_target_next": q_target_next}
