# Paper Fig. 6, "Dueling DQN" baseline: the office task (Fig. 5 automaton, 10 states) on the continuous level alone,
# no shaping, no passive learner (plain Dueling Double DQN: one network that acts and is evaluated).
# Source: appendix "Figure 6" (M0,d and the DQN parameters) and the reference's office2-0dqn (docs/reference.md §DQN,
# §Fig. 6).
#   M0,d: actions {Left, Accelerate, Right, Decelerate, Interact, NoOp}; 40° turns; ±0.2 velocity; v ∈ [0, 0.6];
#   state (x, y, cos θ, sin θ, v cos θ, v sin θ); fail 3%; episode limit 200; γ0 = 0.99; 21-wide office map, start
#   (16, 6).
#   DQN: lr 0.0005; ε 0.85 → 0.05 linear (reference: over 700000 steps); buffer 80000; batch 64; "4 optimizations per
#   env step", run here as stated: 16 SGD steps of 64 every 4 env steps. The reference's settings did not realise that
#   ratio: with batch_mode complete_episodes each RLlib 1.13 sample call returned a whole episode, then
#   training_intensity 256 gave 16 SGD steps, ≈ 0.08 SGD steps per env step on 200-step episodes
#   (docs/reference.md §Replay ratio); that regime is experiments/fig6-reference/;
#   target update every 1000 steps; 840000 steps; prioritised replay α 0.6, β 0.4 (RLlib 1.13 defaults);
#   Huber loss, gradient-norm clip 40, learning starts at 1000 steps (RLlib 1.13 defaults).
#   Evaluation: 2 greedy episodes every ≈5000 steps (RLlib: every 5 iterations of ≥ 1000 steps), 5 runs.
# Deviations (each also in multinav/rllib/*.py):
#   * network: dense [64, 64] shared, one 64-unit block per automaton state, then linear dueling heads; no BatchNorm
#     (the reference's Keras BN most likely never left inference mode: a per-channel affine map) and no extra
#     256-unit dueling hidden layers (RLlib 1.13's default `hiddens`; the paper describes [64, 64, 64·|D|]).
#   * timeouts are truncations (bootstrapped); RLlib 1.13 treated them as terminal
#     (docs/design.md §5. Terminated and truncated).
#   * priorities refresh after each learner call of 16 minibatches (sampled together), not after each minibatch.
#   * the paper's stated replay ratio (see above), not the reference's realised one (experiments/fig6-reference/).
#   * evaluation every 5000 env steps exactly, with its own seeded env (not RLlib's iteration-based schedule).
#
# Full run: python -m multinav train --params experiments/fig6/office-dqn.yaml
#   (3 + 2 seeds to a trial, batch_seeds below: with the whole SGD step in one C++ call `reproduce fig6` took
#   2.2 h on a 2-core AVX2 machine, this arm's trials 61 and 45 min at 340 → 181 and 410 → 365 env steps/s per
#   seed, after the shaped arm's (docs/investigations.md, "The same run again"); before the C++ kernels it took
#   6.0 h at ≈47 → 36).
# Short profile for this machine (≈25 min per run; ε decay scaled to 5/6 of the steps as in the paper):
#   python -m multinav train --params experiments/fig6/office-dqn.yaml \
#     --set levels.continuous.algorithm.total_steps=120000 \
#     --set levels.continuous.algorithm.epsilon_decay_steps=100000
name: office-dqn
runs: 5
seed: 0
# Seeds per trial: 3 (trials of 3 + 2 seeds per arm). With the whole SGD step in one C++ call batching gains little
# (1.14x, `bench dqn`), so what decides is how the trials pack onto 2 cores. The shaped arm is 5 x 700k steps x 2
# members = 7.0 M member-steps, the plain arm 5 x 840k x 1 = 4.2 M. One trial per arm (batch_seeds 5) leaves a core
# idle once the plain arm ends: 7.0 units of wall. Trials of 3 + 2 seeds per arm run shaped 4.2 + plain 1.7 on one
# core and shaped 2.8 + plain 2.5 on the other: 5.9 units, 16% less (with the per-pass kernels, when batching
# gained more, 5 was faster: multinav/hierarchy.py).
batch_seeds: 3
out: outputs
levels:
  - name: continuous
    env: {kind: continuous_rooms, map: office, start: [16, 6], fail_p: 0.03, time_limit: 200,
          params: {angular_speed: 40.0, acceleration: 0.2, max_velocity: 0.6, min_velocity: 0.0}}
    task:  # the reference's office formula (docs/reference.md §Formulas), read as the automaton of paper Fig. 5
      kind: ldlf
      fluents: office
      formula: "<!out1*; (out1 & closed + (out1 & !closed; !in1*; ((in1 & !person; !bip) + (in1 & person; bip))))>\
                <!out2*; (out2 & closed + (out2 & !closed; !in2*; ((in2 & !person; !bip) + (in2 & person; bip))))>end"
    algorithm:
      kind: dqn
      total_steps: 840000         # paper: 840000 (= 700000 + the 140000 steps of the shaped run's upper levels)
      epsilon_decay_steps: 700000 # reference office2-0dqn: epsilon_timesteps 700000
      gamma: 0.99
      learning_rate: 0.0005
      batch_size: 64
      updates_per_step: 4         # paper: 4 optimisations per env step
      rollout_fragment_length: 4  # 16 SGD steps every 4 env steps (what the paper states)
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
