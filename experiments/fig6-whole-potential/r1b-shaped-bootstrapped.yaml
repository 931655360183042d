# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), cell R1b: the same experiment as
# experiments/fig6-as-reference/r1b-shaped-bootstrapped.yaml (same name and config: the same runs), at 10 seeds.
base: ../fig6-reference/office-dqn-shaped.yaml
name: as-reference-shaped-bootstrapped
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.passive=false
