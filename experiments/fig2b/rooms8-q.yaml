# Paper Fig. 2b, curve "Q-learning": plain Q-learning on the 8-rooms grid, no abstraction, no shaping.
# Source: appendix "Figure 2b" (Algorithms, second item) and docs/reference.md §Fig. 2b.
#   M1 (grid): start (2, 3), fail 4%, episode limit 70, γ1 = 0.98; 300000 steps (= 10000 abstract + 290000 of
#   ours, so both curves end at the same x), lr 0.05 → 0.01, ε 1.0 → 0.1.
# Deviation where the paper is silent: ε reaches 0.1 at step 200000, as the reference config did.
name: rooms8-q
runs: 10
levels:
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 300000, gamma: 0.98, learning_rate: 0.05, learning_rate_end: 0.01,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 200000}
    evaluation: {interval: 1000, episodes: 10}
