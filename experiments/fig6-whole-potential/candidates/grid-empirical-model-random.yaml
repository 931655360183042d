# Candidate: as grid-empirical-model.yaml with uniformly random actions throughout (ε = 1), the design of a
# certainty-equivalence estimate that tries every action equally.
base: grid-fixed-start.yaml
name: candidate-grid-empirical-model-random
set:
  - levels.grid.algorithm.exploring_starts=true
  - levels.grid.algorithm.value_from=empirical_model
  - levels.grid.algorithm.epsilon_end=1.0
