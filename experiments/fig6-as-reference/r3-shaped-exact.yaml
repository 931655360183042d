# Fig. 6 as the reference ran it, arm R3: R1 (r1-shaped.yaml) with the exact V*_grid (value iteration on the grid
# level's known model) as the potential instead of the learned V̂*_grid. It asks whether R1's result is the learned
# potential's (its unvisited cells are 0, cliffs off the grid agent's route) or the method's.
base: ../fig6-reference/office-dqn-shaped.yaml
name: as-reference-shaped-exact
runs: 5
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.timeout_terminal=true
  - levels.continuous.algorithm.passive=false
  - levels.continuous.shaping.value=exact
