# Paper Fig. 2a, curve "Delayed Q-learning" (Strehl et al. 2006) on the 4-rooms grid: the unshaped PAC baseline.
# Source: appendix "Figure 2a" (Algorithms, first item): ε1 = 0.01, δ = 0.1, MaxR = 1.0, m = 15, 60000 steps;
# docs/reference.md §Delayed Q-learning and §Fig. 2a. Environment as rooms4-q.yaml.
# Deviation, and why: our Delayed-Q is the original algorithm with goal transitions terminal (no bootstrap), so
# values live in [0, 1] and an update must lower Q by 2ε1 = 0.02 > (1 − γ)·V: with the paper's ε1 nothing below
# Q ≈ 2ε1/(1 − γ) = 1 is ever learned and the greedy policy times out (measured: length 50 at 60k to 30M steps).
# The reference learned because its goal rows were never updated and kept Q = 1/(1 − γ) = 50: every value was 50×
# ours. The same run in our units is ε1 × (1 − γ) = 0.0002 with Q starting at 1 (= r_max, the tight optimistic
# bound of a goal MDP, the reference's 50 rescaled). m stays 15, δ only sets m when m is null.
name: rooms4-delayedq
runs: 10
levels:
  - name: grid
    env: {kind: grid_rooms, map: rooms4, start: [1, 9], fail_p: 0.04, time_limit: 50}
    task: {kind: ldlf, formula: "<(!yellow)*; yellow>end", fluents: rooms}
    algorithm: {kind: delayed_q, total_steps: 60000, gamma: 0.98, epsilon1: 0.0002, delta: 0.1, r_max: 1.0, m: 15,
                q_init: 1.0}
    evaluation: {interval: 1000, episodes: 10}
