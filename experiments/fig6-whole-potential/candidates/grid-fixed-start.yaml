# Candidate potentials for Fig. 6's deep level, measured on the tabular levels alone (REPRODUCTION.md, "The whole
# potential"): the abstract and grid levels of experiments/fig6-reference/office-dqn-shaped.yaml as they are, the
# grid level learning from its fixed start (today's V̂*_grid, the potential of R1). Each other file here changes
# the grid level's learning only. Measured with `analyze potential --gamma 0.99` (the continuous level's γ).
name: candidate-grid-fixed-start
runs: 10
seed: 0
out: outputs
levels:
  - name: abstract
    env: {kind: abstract_rooms, map: office, start: G, fail_p: 0.1, time_limit: 30}
    task: {kind: office}
    algorithm: {kind: q_learning, total_steps: 10000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    shaping: null
    evaluation: {interval: 1000, episodes: 10}
  - name: grid
    env: {kind: grid_rooms, map: office, start: [16, 6], fail_p: 0.04, time_limit: 70}
    task: {kind: office}
    algorithm: {kind: q_learning, total_steps: 130000, gamma: 0.98, learning_rate: 0.1, learning_rate_end: 0.05,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 100000}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 1000, episodes: 10}
