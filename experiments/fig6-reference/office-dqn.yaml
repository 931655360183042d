# Paper Fig. 6, "Dueling DQN" baseline, at the replay ratio the reference actually ran
# (docs/reference.md §Replay ratio), not the paper's stated "4 optimizations per env step" (that is
# experiments/fig6/office-dqn.yaml, identical otherwise).
# Why this regime: the reference's RLlib 1.13 settings (batch_mode complete_episodes, rollout_fragment_length 4,
# training_intensity 256, num_workers 0) make each sample call return one whole episode and then run 16 SGD steps of
# 64, i.e. ≈ 0.08 SGD steps per env step on 200-step episodes, some 50× fewer than stated; the paper's curves most
# likely came from this regime. Here: update_on episodes, updates_per_episode 16 (target syncs still every 1000 env
# steps, learning starts at 1000).
# Everything else, and every deviation, as experiments/fig6/office-dqn.yaml (read it).
# Run: python -m multinav reproduce fig6-reference   (5 seeds × both arms, ≈ 3–4 min per run here with the C++ kernels)
name: office-dqn-reference
runs: 5
seed: 0
out: outputs
levels:
  - name: continuous
    env: {kind: continuous_rooms, map: office, start: [16, 6], fail_p: 0.03, time_limit: 200,
          params: {angular_speed: 40.0, acceleration: 0.2, max_velocity: 0.6, min_velocity: 0.0}}
    task: {kind: office}
    algorithm:
      kind: dqn
      total_steps: 840000         # paper: 840000 (= 700000 + the 140000 steps of the shaped run's upper levels)
      epsilon_decay_steps: 700000 # reference office2-0dqn: epsilon_timesteps 700000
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
      grad_clip: 40.0
      hiddens: [64, 64]
      block_units: 64
      checkpoint_interval: 20000
    shaping: null
    evaluation: {interval: 5000, episodes: 2, final_episodes: 20}  # paper: mean length of 2 greedy episodes;
    # final_episodes: 20 greedy episodes per member at the end, for a final success rate with less noise
