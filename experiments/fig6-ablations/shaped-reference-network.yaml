# Ablation of Fig. 6's "DQN + our RS" at the reference's realised replay ratio (experiments/fig6-reference/): the
# reference's RLlib 1.13 network (docs/reference.md §Network: 256-unit block outputs per automaton state, 256-unit
# dueling hidden layers, its never-trained BatchNorm as a learnable per-channel affine map) instead of the paper's
# [64, 64, 64·|D|] with linear dueling heads. Question: does the larger graph the reference actually trained change the
# result?
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-reference-network
runs: 3  # as the other ablations; ≈ 12 min per 700k run here (33 min before the C++ kernels)
set:
  - levels.continuous.algorithm.network=reference
