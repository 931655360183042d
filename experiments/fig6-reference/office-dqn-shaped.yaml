# Paper Fig. 6, "DQN + our RS", at the replay ratio the reference actually ran (docs/reference.md §Replay ratio), not
# the paper's stated "4 optimizations per env step" (that is experiments/fig6/office-dqn-shaped.yaml, identical
# otherwise).
# Why this regime: see experiments/fig6-reference/office-dqn.yaml; update_on episodes, updates_per_episode 16.
# Upper levels (abstract 10000, grid 130000 steps), shaping from the grid's passive value, active and passive DQN,
# and every deviation: as experiments/fig6/office-dqn-shaped.yaml (read it). Both members are evaluated: the active
# one is the paper's plotted curve, the passive one our output.
# Run: python -m multinav reproduce fig6-reference
name: office-dqn-shaped-reference
runs: 5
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
  - name: grid
    env: {kind: grid_rooms, map: office, start: [16, 6], fail_p: 0.04, time_limit: 70}
    task: {kind: office}
    algorithm: {kind: q_learning, total_steps: 130000, gamma: 0.98, learning_rate: 0.1, learning_rate_end: 0.05,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 100000}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 1000, episodes: 10}
  - name: continuous
    env: {kind: continuous_rooms, map: office, start: [16, 6], fail_p: 0.03, time_limit: 200,
          params: {angular_speed: 40.0, acceleration: 0.2, max_velocity: 0.6, min_velocity: 0.0}}
    task: {kind: office}
    algorithm:
      kind: dqn
      total_steps: 700000         # paper: 700000 (curve shifted by the 140000 steps of the upper levels)
      epsilon_decay_steps: null   # = total_steps (branch a042c8f: epsilon_timesteps 700000)
      gamma: 0.99
      learning_rate: 0.0005
      batch_size: 64
      update_on: episodes         # the reference's realised schedule: SGD steps after each whole episode
      updates_per_episode: 16     # training_intensity 256 / (train batch 64 / fragment 4) = 16 SGD steps of 64
      buffer_size: 80000
      learning_starts: 1000
      target_update_interval: 1000
      epsilon: 0.85
      epsilon_end: 0.05
      prioritized_replay: true
      priority_alpha: 0.6
      priority_beta: 0.4
      priority_from: passive
      grad_clip: 40.0
      hiddens: [64, 64]
      block_units: 64
      passive: true
      checkpoint_interval: 20000
    shaping: {from: grid, return_invariant: false}  # γ_s: null = the level's γ (0.99)
    evaluation: {interval: 5000, episodes: 2, final_episodes: 20}  # paper: mean length of 2 greedy episodes;
    # final_episodes: 20 greedy episodes per member at the end, for a final success rate with less noise
