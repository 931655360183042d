# Paper Fig. 2a, curve "Q-learning": plain Q-learning on the 4-rooms grid.
# Source: appendix "Figure 2a" (Algorithms, second item) and docs/reference.md §Fig. 2a.
#   M1 (grid): start (1, 9), fail 4%, episode limit 50, γ1 = 0.98; 60000 steps, lr 0.1 → 0.02, ε 1.0 → 0.0 over
#   the whole run. Evaluation: every 1000 steps, 10 greedy episodes, 10 runs. No deviation.
name: rooms4-q
runs: 10
levels:
  - name: grid
    env: {kind: grid_rooms, map: rooms4, start: [1, 9], fail_p: 0.04, time_limit: 50}
    task: {kind: ldlf, formula: "<(!yellow)*; yellow>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 60000, gamma: 0.98, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    evaluation: {interval: 1000, episodes: 10}
