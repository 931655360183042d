# Not a curve of the paper's Fig. 4: the "no shaping" reference its text compares against ("the abstraction still
# provides useful information with respect to uninformed exploration"), at Fig. 4's budget. Plain Q-learning on the
# 8-rooms grid with exactly the grid parameters of fig4/rooms8-m2.yaml: 400000 steps, lr 0.05 → 0.01,
# ε 1.0 → 0.1 reached at 300000, episode limit 70, evaluation every 2000 steps.
name: rooms8-q-400k
runs: 10
levels:
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 400000, gamma: 0.98, learning_rate: 0.05, learning_rate_end: 0.01,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 300000}
    evaluation: {interval: 2000, episodes: 10}
