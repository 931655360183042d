"""Flat numpy replay buffer with proportional prioritisation (Schaul et al. 2016) on sum/min trees.

Same semantics as RLlib 1.13's ``PrioritizedReplayBuffer`` used by the reference: new transitions get the maximum
priority seen so far; a row's priority is (|δ| + ε)^α; sampling is proportional and stratified (the total mass is
split into ``batch_size`` equal segments, one uniform draw in each); importance weights (N·P(i))^−β are normalised by
the largest possible weight, that of the least likely row in the buffer. Sampling draws many minibatches at once and
the tree walk is one compiled loop over all of them, which is what makes it ≈100× faster than RLlib 2's episode
buffer per sampled row (docs/rllib.md §Replay buffer).
"""

from __future__ import annotations

import numba
import numpy as np

#: Columns of a stored transition: name -> (dtype, per-row shape given the state dimension d).
COLUMNS = {
    "state": (np.float32, "d"), "automaton": (np.int64, ""), "action": (np.int64, ""),
    "reward": (np.float32, ""), "shaped_reward": (np.float32, ""),
    "next_state": (np.float32, "d"), "next_automaton": (np.int64, ""), "terminated": (np.float32, ""),
}


@numba.njit(cache=True)
def _set_leaves(sum_tree: np.ndarray, min_tree: np.ndarray, nodes: np.ndarray, values: np.ndarray) -> None:
    """Set leaf ``nodes[i]`` to ``values[i]`` (the last write wins for duplicates), then their ancestors from their
    children, level by level up: a level's children are final before it is computed, so each node gets the sum and
    min of its final children, as the level-by-level numpy version made them, float for float. 0.05 ms for 16
    minibatches of 64 rows of an 80k-row buffer, against 0.10 walking leaf by leaf to the root (a chain of
    dependent loads) and 0.59 for the numpy version; a new row: 3 µs against 16."""
    for i in range(len(nodes)):
        sum_tree[nodes[i]] = values[i]
        min_tree[nodes[i]] = values[i]
    parents = nodes >> 1  # every leaf is on the bottom level: the walks reach the root together
    while len(parents) and parents[0]:
        for node in parents:
            sum_tree[node] = sum_tree[2 * node] + sum_tree[2 * node + 1]
            min_tree[node] = min(min_tree[2 * node], min_tree[2 * node + 1])
        parents >>= 1


@numba.njit(cache=True)
def _find_leaves(sum_tree: np.ndarray, mass: np.ndarray, depth: int) -> np.ndarray:
    """The leaf node of each ``mass``: down from the root, left while the mass is below the left child's sum, else
    right with that sum taken off: the leaf whose prefix sum first exceeds the mass (``test_dqn``), the nodes the
    numpy walk it replaced found, float for float. ``sample(16, 64)`` of an 80k-row buffer takes 0.33 ms with it,
    0.62 with numpy's."""
    nodes = np.ones(len(mass), dtype=np.int64)
    left_over = mass.copy()
    for _ in range(depth):  # level by level: the loads of one level are independent, so they overlap in memory
        for i in range(len(nodes)):
            node = 2 * nodes[i]
            if left_over[i] >= sum_tree[node]:
                left_over[i] -= sum_tree[node]
                node += 1
            nodes[i] = node
    return nodes


class PrioritizedReplay:
    """Fixed-capacity ring buffer of transitions; ``alpha = 0`` or ``prioritized=False`` gives uniform sampling."""

    def __init__(self, capacity: int, state_dim: int, alpha: float = 0.6, beta: float = 0.4, eps: float = 1e-6,
                 prioritized: bool = True):
        self.capacity, self.state_dim = int(capacity), int(state_dim)
        self.alpha, self.beta, self.eps, self.prioritized = float(alpha), float(beta), float(eps), bool(prioritized)
        self.data = {name: np.zeros((self.capacity, state_dim) if shape == "d" else (self.capacity,), dtype=dtype)
                     for name, (dtype, shape) in COLUMNS.items()}
        self.leaves = 1 << max(1, (self.capacity - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self.sum_tree = np.zeros(2 * self.leaves)
        self.min_tree = np.full(2 * self.leaves, np.inf)
        self.next_index, self.size, self.max_priority = 0, 0, 1.0

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------------------------------------- writing
    def add(self, state, automaton, action, reward, shaped_reward, next_state, next_automaton, terminated) -> None:
        i = self.next_index
        d = self.data
        d["state"][i] = state
        d["automaton"][i] = automaton
        d["action"][i] = action
        d["reward"][i] = reward
        d["shaped_reward"][i] = shaped_reward
        d["next_state"][i] = next_state
        d["next_automaton"][i] = next_automaton
        d["terminated"][i] = terminated
        _set_leaves(self.sum_tree, self.min_tree, np.array([i + self.leaves]),
                    np.array([self.max_priority ** self.alpha]))
        self.next_index = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def update_priorities(self, indices: np.ndarray, td_abs: np.ndarray) -> None:
        """Set the priorities of rows ``indices`` from their |TD errors| (last write wins for duplicates)."""
        if not self.prioritized:
            return
        priority = np.abs(np.asarray(td_abs, dtype=np.float64)) + self.eps
        self.max_priority = max(self.max_priority, float(priority.max()))
        _set_leaves(self.sum_tree, self.min_tree, np.asarray(indices, dtype=np.int64) + self.leaves,
                    priority ** self.alpha)

    # ------------------------------------------------------------------------------------------------- sampling
    def sample(self, n_batches: int, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Indices [n_batches·batch_size] (minibatch after minibatch) and their importance weights."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        n = n_batches * batch_size
        if not self.prioritized:
            return rng.integers(0, self.size, size=n), np.ones(n, dtype=np.float32)
        total = self.sum_tree[1]
        segment = total / batch_size
        offsets = np.tile(np.arange(batch_size) * segment, n_batches)
        mass = offsets + rng.random(n) * segment
        mass = np.minimum(mass, np.nextafter(total, 0))
        indices = _find_leaves(self.sum_tree, mass, self.depth) - self.leaves
        # Float round-off can walk into an empty leaf past the end: fold those back onto filled rows.
        indices = np.minimum(indices, self.size - 1)
        prob = self.sum_tree[indices + self.leaves] / total
        min_prob = self.min_tree[1] / total
        weights = (prob * self.size) ** (-self.beta) / (min_prob * self.size) ** (-self.beta)
        return indices, weights.astype(np.float32)

    def gather(self, indices: np.ndarray, out: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Rows ``indices`` of every column, into ``out`` (column name -> array of their shape) if given."""
        if out is None:
            return {name: column[indices] for name, column in self.data.items()}
        for name, column in self.data.items():
            np.take(column, indices, axis=0, out=out[name])
        return out

    # ------------------------------------------------------------------------------------------------- state
    def get_state(self) -> dict[str, np.ndarray]:
        n = self.size
        state = {f"data/{name}": column[:n] for name, column in self.data.items()}
        state.update(sum_tree=self.sum_tree, min_tree=self.min_tree,
                     counters=np.array([self.next_index, self.size], dtype=np.int64),
                     max_priority=np.array(self.max_priority))
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        next_index, size = (int(v) for v in state["counters"])
        for name, column in self.data.items():
            column[:size] = state[f"data/{name}"]
        self.sum_tree[:] = state["sum_tree"]
        self.min_tree[:] = state["min_tree"]
        self.next_index, self.size, self.max_priority = next_index, size, float(state["max_priority"])
