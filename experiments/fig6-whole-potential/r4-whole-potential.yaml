# The timeouts × potential factorial (experiments/fig6-whole-potential/README.md), cell R4: R1 (one shaped learner,
# terminal timeouts, the reference's network; r1-shaped.yaml) with the whole potential the grid level now hands down.
# Changed on the grid level only, within its 130000 steps (the paper's budget, so total_step is shifted as R1's):
# * exploring_starts: each training episode starts uniformly in a reachable (cell, automaton state) outside the
#   failure sink, not at the fixed start, so the level sees every state the continuous agent can be in;
# * value_from: empirical_model: V̂* is value iteration on the model of the level's own transitions (certainty
#   equivalence), not the max of its Q-table, whose values propagate only along the routes it followed.
# Measured on the grid level alone (REPRODUCTION.md, "The whole potential"): its shaping term is within ≈ 2% of the
# exact potential's, where today's V̂*_grid is off by ≈ 160%.
base: ../fig6-reference/office-dqn-shaped.yaml
name: whole-potential-shaped
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.timeout_terminal=true
  - levels.continuous.algorithm.passive=false
  - levels.grid.algorithm.exploring_starts=true
  - levels.grid.algorithm.value_from=empirical_model
