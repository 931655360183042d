# Fig. 6 as the reference ran it, arm R2: R1 (r1-shaped.yaml) shaped by the *abstract* level's V̂* instead of the
# grid's, as the reference's side branch whose DQN settings match the paper's exactly (700000 steps, epsilon over
# 700000, buffer 80000) trained it. There is no grid level: Φ(x, y, θ, v, q) = V̂*_abstract(room of the rounded cell,
# q) (multinav/mappings.py, continuous → abstract). This potential is defined everywhere (the abstract learner saw
# every room) and changes in steps of ≈ 0.1 at room boundaries, where the grid's changes by ≈ 0.01 per cell.
# The curve is shifted by the abstract level's 10000 steps only (the reference plotted the branch's run unshifted).
# One learner, terminal timeouts and the reference's network as R1.
name: as-reference-shaped-abstract
runs: 10
seed: 0
out: outputs
levels:
  - name: abstract
    env: {kind: abstract_rooms, map: office, start: G, fail_p: 0.1, time_limit: 30}
    task: {kind: office}
    algorithm: {kind: q_learning, total_steps: 10000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    shaping: null
    evaluation: {interval: 1000, episodes: 10}
  - name: continuous
    env: {kind: continuous_rooms, map: office, start: [16, 6], fail_p: 0.03, time_limit: 200,
          params: {angular_speed: 40.0, acceleration: 0.2, max_velocity: 0.6, min_velocity: 0.0}}
    task: {kind: office}
    algorithm:
      kind: dqn
      total_steps: 700000         # the branch's 700000
      epsilon_decay_steps: null   # = total_steps (the branch: epsilon over 700000)
      gamma: 0.99
      learning_rate: 0.0005
      batch_size: 64
      update_on: episodes         # the reference's realised schedule: 16 SGD steps of 64 after each whole episode
      updates_per_episode: 16
      buffer_size: 80000
      learning_starts: 1000
      target_update_interval: 1000
      epsilon: 0.85
      epsilon_end: 0.05
      prioritized_replay: true
      priority_alpha: 0.6
      priority_beta: 0.4
      grad_clip: 40.0
      hiddens: [64, 64]
      block_units: 64
      network: reference
      timeout_terminal: true
      passive: false              # one shaped learner, its own priorities, evaluated as the output
      checkpoint_interval: 20000
    shaping: {from: abstract, return_invariant: false}  # γ_s: null = the level's γ (0.99)
    evaluation: {interval: 5000, episodes: 2, final_episodes: 20}
