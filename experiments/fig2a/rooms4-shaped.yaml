# Paper Fig. 2a, curve "ours": Algorithm 1 with Q-learning on the 4-rooms hierarchy (Sutton et al. 1999 map).
# Source: appendix "Figure 2a" (Environment; Algorithms, third item) and docs/reference.md §Fig. 2a.
#   M2 (abstract): 4 rooms, fail 10%, γ2 = 0.9; 10000 steps, lr 0.1 → 0.02, ε 1.0 → 0.0 (reference rooms4-2).
#   M1 (grid): start (1, 9), fail 4%, episode limit 50, γ1 = 0.98; 50000 steps, lr 0.1 → 0.02, ε 1.0 → 0.0
#   over the whole run. The plot shows ρ̂*_1 (passive), shifted right by 10000 steps.
# Evaluation: every 1000 steps, 10 greedy episodes, 10 runs (paper). No deviation.
name: rooms4-shaped
runs: 10
levels:
  - name: abstract
    env: {kind: abstract_rooms, map: rooms4, start: r, fail_p: 0.1, time_limit: 30}
    task: {kind: ldlf, formula: "<(!yellow)*; yellow>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 10000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    evaluation: {interval: 1000, episodes: 10}
  - name: grid
    env: {kind: grid_rooms, map: rooms4, start: [1, 9], fail_p: 0.04, time_limit: 50}
    task: {kind: ldlf, formula: "<(!yellow)*; yellow>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 50000, gamma: 0.98, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 1000, episodes: 10}
