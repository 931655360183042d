# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), arm R4p: Algorithm 1 proper on
# R4b (r4b-whole-potential-bootstrapped.yaml): the same whole potential and bootstrapped timeouts, with the passive
# learner beside the shaped one (passive: true), the replay priorities from the active (acting) learner's TD
# errors. It asks whether the passive member, the paper's output, learns when the active one does. 5 seeds.
base: ../fig6-reference/office-dqn-shaped.yaml
name: whole-potential-active-passive
runs: 5
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.passive=true
  - levels.continuous.algorithm.priority_from=active
  - levels.grid.algorithm.exploring_starts=true
  - levels.grid.algorithm.value_from=empirical_model
