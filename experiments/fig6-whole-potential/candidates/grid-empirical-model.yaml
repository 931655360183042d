# Candidate (chosen, R4's): exploring starts, and V̂* by value iteration on the model of the grid level's own
# transitions (value_from: empirical_model); behaviour as the level's ε schedule.
base: grid-fixed-start.yaml
name: candidate-grid-empirical-model
set:
  - levels.grid.algorithm.exploring_starts=true
  - levels.grid.algorithm.value_from=empirical_model
