# Candidate: V̂* from the empirical model of the grid level's transitions, from its fixed start (no exploring
# starts): what the model alone does with the data today's learner collects.
base: grid-fixed-start.yaml
name: candidate-grid-empirical-model-fixed-start
set:
  - levels.grid.algorithm.value_from=empirical_model
