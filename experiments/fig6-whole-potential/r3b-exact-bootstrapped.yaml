# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), cell R3b: the exact V*_grid as
# the potential (the oracle control) with bootstrapped timeouts: R1b (r1b-shaped-bootstrapped.yaml) with
# shaping.value: exact. Against R0b it asks whether even the exact potential helps the best plain Dueling DQN.
base: ../fig6-reference/office-dqn-shaped.yaml
name: whole-potential-exact-bootstrapped
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.passive=false
  - levels.continuous.shaping.value=exact
