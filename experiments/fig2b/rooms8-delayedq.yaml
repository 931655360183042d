# Paper Fig. 2b, curve "Delayed Q-learning" (Strehl et al. 2006) on the 8-rooms grid: the unshaped PAC baseline.
# Source: appendix "Figure 2b" (Algorithms, first item): ε1 = 0.005, δ = 0.1, MaxR = 1.0, m = 15, 300000 steps;
# docs/reference.md §Delayed Q-learning and §Fig. 2b. Environment as rooms8-q.yaml.
# Deviation, and why (see fig2a/rooms4-delayedq.yaml): the reference's goal rows kept Q = 1/(1 − γ) = 50, so its
# values were 50× ours; the same run in our units (goal terminal, values in [0, 1]) is ε1 × (1 − γ) = 0.0001 with
# Q starting at 1 (= r_max). The paper's ε1 = 0.005 unscaled is rooms8-delayedq-paper.yaml: it cannot separate
# values below 2ε1/(1 − γ) = 0.5, but the 8-rooms V* stays above that (0.59 at the start, more on the way to the
# goal), and it does learn.
name: rooms8-delayedq
runs: 10
levels:
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: ldlf, formula: "<(!gray)*; gray>end", fluents: rooms}
    algorithm: {kind: delayed_q, total_steps: 300000, gamma: 0.98, epsilon1: 0.0001, delta: 0.1, r_max: 1.0, m: 15,
                q_init: 1.0}
    evaluation: {interval: 1000, episodes: 10}
