# Paper Fig. 4, robustness to modelling errors: ours on the 8-rooms hierarchy driven by M2^(c): M2^(b) plus an edge b–p (the blue dead end to pink), not achievable in M1.
# Source: appendix "Figure 4" and main text §"Robustness to Modelling Errors"; docs/reference.md §Fig. 4. All three
# curves share the parameters: abstraction 10000 steps (as Fig. 2b, edges undirected); grid 400000 steps, lr
# 0.05 → 0.01, ε 1.0 → 0.1, reached at step 300000 as the reference's rooms8-1sh-*error configs (the paper does not
# say).
# Deviations: the paper says "same environment as Fig. 2b", so the episode limit is 70, not the reference's 100;
# evaluation every 2000 steps as the reference (10 greedy episodes, 10 runs).
name: rooms8-m2c
runs: 10
levels:
  - name: abstract
    env: {kind: abstract_rooms, map: rooms8, start: g, fail_p: 0.1, time_limit: 30, add_edges: [[p, G], [b, p]]}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 10000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    evaluation: {interval: 1000, episodes: 10}
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 400000, gamma: 0.98, learning_rate: 0.05, learning_rate_end: 0.01,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 300000}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 2000, episodes: 10}
