# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), cell R0: the same
# experiment as experiments/fig6-as-reference/r0-plain.yaml (same name and config: the same runs), at 10 seeds.
base: ../fig6-reference/office-dqn.yaml
name: as-reference-plain
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.timeout_terminal=true
