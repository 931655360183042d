# Not a curve of the paper's Fig. 2b: the paper's own Delayed-Q parameters on the 8-rooms grid, unscaled, next to
# rooms8-delayedq.yaml (the same run in our units). Source: appendix "Figure 2b" (Algorithms, first item): ε1 = 0.005,
# δ = 0.1, MaxR = 1.0, m = 15, 300000 steps; docs/reference.md §Delayed Q-learning and §Fig. 2b. Environment as
# rooms8-q.yaml.
# Why it is here: with goal transitions terminal (values in [0, 1]) an update must lower Q by 2ε1, so zero-reward
# cycles stop at Q ≈ 2ε1/(1 − γ) = 0.5. On 4-rooms with ε1 = 0.01 that floor (1.0) is above every V* and nothing is
# learned (fig2a/rooms4-delayedq.yaml); on 8-rooms with ε1 = 0.005 it is 0.5, below V* near the start
# (V*(start) = 0.59, more on the way to the goal), so those values can still be ranked and the paper's parameters
# do learn (see REPRODUCTION.md).
# Q starts at 1 (= r_max, the tight optimistic bound of a goal MDP), as rooms8-delayedq.yaml.
name: rooms8-delayedq-paper
runs: 10
levels:
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: reach, goal: G}
    algorithm: {kind: delayed_q, total_steps: 300000, gamma: 0.98, epsilon1: 0.005, delta: 0.1, r_max: 1.0, m: 15,
                q_init: 1.0}
    evaluation: {interval: 1000, episodes: 10}
