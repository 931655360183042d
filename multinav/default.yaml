# The default job of 'python -m multinav train': Fig. 2b's shaped 8-rooms hierarchy (experiments/fig2b/
# rooms8-shaped.yaml), one seed. Abstract rooms MDP first, then the grid shaped by its passive value.
name: rooms8-shaped
runs: 1
levels:
  - name: abstract
    env: {kind: abstract_rooms, map: rooms8, start: g, fail_p: 0.1, time_limit: 30}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 10000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    evaluation: {interval: 1000, episodes: 10}
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 290000, gamma: 0.98, learning_rate: 0.05, learning_rate_end: 0.01,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 200000}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 1000, episodes: 10}
