# Ablation of Fig. 6's "DQN + our RS" at the reference's realised replay ratio (experiments/fig6-reference/): time-limit
# truncations are terminal (no bootstrap), as RLlib 1.13 treated them in the reference, instead of bootstrapped
# (docs/design.md §5. Terminated and truncated). With the non-zeroed potential, a terminal timeout drops γΦ(s') from the
# target, which changes what the active learner is paid for running out the clock. Everything else as the base.
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-timeout-terminal
runs: 3
set:
  - levels.continuous.algorithm.timeout_terminal=true
