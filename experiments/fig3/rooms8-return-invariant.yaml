# Paper Fig. 3, curve "return-invariant RS": the same hierarchy, potential and hyper-parameters as "ours"
# (fig3/rooms8-shaped.yaml, a link to fig2b's), but Φ = 0 at every episode end (Grzes 2017), goal or time limit, as
# the reference's rooms8-1shinv did. Source: appendix "Figure 3" (Algorithms, second item), docs/reference.md §Fig. 3.
#   M2: 10000 steps (as Fig. 2b); M1: 290000 steps, lr 0.05 → 0.01, ε 1.0 → 0.1 (reached at 200000, as the
#   reference; the paper does not say when). The bottom panel plots episodes.csv's return_active: the shaped
#   discounted return each agent observes per training episode.
name: rooms8-return-invariant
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
    shaping: {from: abstract, return_invariant: true}
    evaluation: {interval: 1000, episodes: 10}
