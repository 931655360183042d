# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), cell R3: the same
# experiment as experiments/fig6-as-reference/r3-shaped-exact.yaml (same name and config: the same runs), at 10 seeds.
base: ../fig6-reference/office-dqn-shaped.yaml
name: as-reference-shaped-exact
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.timeout_terminal=true
  - levels.continuous.algorithm.passive=false
  - levels.continuous.shaping.value=exact
