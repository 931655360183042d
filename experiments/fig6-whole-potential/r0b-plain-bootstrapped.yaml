# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), cell R0b: the same experiment as
# experiments/fig6-as-reference/r0b-plain-bootstrapped.yaml (same name and config: the same runs), at 10 seeds.
base: ../fig6-reference/office-dqn.yaml
name: ablation-plain-reference-network
runs: 10
set:
  - levels.continuous.algorithm.network=reference
