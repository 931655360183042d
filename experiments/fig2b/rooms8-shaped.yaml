# Paper Fig. 2b, curve "ours": Algorithm 1 with Q-learning on the 8-rooms hierarchy (paper Fig. 1).
# Source: appendix "Figure 2b" (Environment; Algorithms, third item) and docs/reference.md §Fig. 2b.
#   M2 (abstract): 8 rooms, fail 10%, γ2 = 0.9; trained 10000 steps, lr 0.1 → 0.02, ε 1.0 → 0.0 (reference rooms8-2).
#   M1 (grid): start (2, 3), fail 4%, episode limit 70, γ1 = 0.98; 290000 steps, lr 0.05 → 0.01, ε 1.0 → 0.1.
#   The plot shows the passive learner's greedy policy (ρ̂*_1), shifted right by the abstraction's 10000 steps.
# Deviation where the paper is silent: ε reaches 0.1 at step 200000 and stays there, as the reference config did
# (epsilon_end_decay: 200000). Evaluation: every 1000 steps, 10 greedy episodes, 10 runs (paper).
name: rooms8-shaped
runs: 10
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
