# Paper Fig. 6, "DQN + our RS": the office task (Fig. 5 automaton, 10 states) on three levels; the continuous level
# is shaped by the grid level's passive value through φ0 (rounded cell, automaton state kept), and trains Algorithm
# 1's pair: an active Dueling DQN on the shaped reward that acts, and a passive one on the true reward that is
# evaluated (and is the level's output).
# Source: appendix "Figure 6" (M2,d, M1,d, M0,d, DQN parameters) and the reference (docs/reference.md §Shaping, §DQN,
# §Fig. 6).
#   Upper levels: exactly office-grid-shaped.yaml (abstract 10000 steps, grid 130000 steps with shaping), whose
#   grid starts at the continuous start (16, 6) so that Φ0 is informative where level 0 starts (see that file).
#   M0,d and DQN: as office-dqn.yaml ("the same parameters were used with and without shaping"), 700000 steps.
#   Shaping: Φ0 = max_a Q̂_grid,passive(φ0(s)), γ_s = 0.99 (the continuous γ), not return-invariant.
# Deviations (each also in multinav/rllib/*.py):
#   * a passive learner at level 0: the reference's DQN had none ("TODO: active passive?") and the paper plots the
#     shaped DQN's own greedy policy; here the passive (unbiased) policy is evaluated, as Algorithm 1 prescribes.
#     Priorities come from the passive learner's TD errors (priority_from: passive; also active or max).
#   * shaping from the grid level (main's office2-0sh) with 700000 steps and ε over 700000 and buffer 80000 (branch
#     a042c8f): the combination the paper's 840000 = 700000 + 130000 + 10000 implies
#     (docs/reference.md §Branch abst2const-shaping).
#   * network, truncation, priorities refresh, replay ratio and evaluation schedule: as office-dqn.yaml.
#   * evaluation of both members: the passive one (our output) in length_mean/success_rate, the active one (the
#     paper's plotted ρ̂^{b*}_0) in active_length_mean/active_success_rate, on the same episodes.
#
# Full run: python -m multinav train --params experiments/fig6/office-dqn-shaped.yaml
#   (the upper levels take seconds, per seed; the continuous levels train 3 + 2 seeds to a trial, batch_seeds
#   below: `reproduce fig6` took 2.2 h on a 2-core AVX2 machine with the whole SGD step in one C++ call, this
#   arm's trials 84 and 60 min at 223 → 139 and 331 → 164 env steps/s per seed (docs/investigations.md, "The
#   same run again"); before the C++ kernels it took 6.75 h at ≈33 → 26).
# Short profile for this machine (≈20 min per run at level 0):
#   python -m multinav train --params experiments/fig6/office-dqn-shaped.yaml \
#     --set levels.continuous.algorithm.total_steps=100000
#   (epsilon_decay_steps is null: ε decays over total_steps, as the paper's 700000 over 700000.)
name: office-dqn-shaped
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
  - name: abstract
    env: {kind: abstract_rooms, map: office, start: G, fail_p: 0.1, time_limit: 30}
    task:  # the reference's office formula (docs/reference.md §Formulas), read as the automaton of paper Fig. 5
      kind: ldlf
      fluents: office
      formula: "<!out1*; (out1 & closed + (out1 & !closed; !in1*; ((in1 & !person; !bip) + (in1 & person; bip))))>\
                <!out2*; (out2 & closed + (out2 & !closed; !in2*; ((in2 & !person; !bip) + (in2 & person; bip))))>end"
    algorithm: {kind: q_learning, total_steps: 10000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    shaping: null
    evaluation: {interval: 1000, episodes: 10}
  - name: grid
    env: {kind: grid_rooms, map: office, start: [16, 6], fail_p: 0.04, time_limit: 70}
    task:  # the reference's office formula (docs/reference.md §Formulas), read as the automaton of paper Fig. 5
      kind: ldlf
      fluents: office
      formula: "<!out1*; (out1 & closed + (out1 & !closed; !in1*; ((in1 & !person; !bip) + (in1 & person; bip))))>\
                <!out2*; (out2 & closed + (out2 & !closed; !in2*; ((in2 & !person; !bip) + (in2 & person; bip))))>end"
    algorithm: {kind: q_learning, total_steps: 130000, gamma: 0.98, learning_rate: 0.1, learning_rate_end: 0.05,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 100000}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 1000, episodes: 10}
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
      total_steps: 700000         # paper: 700000 (curve shifted by the 140000 steps of the upper levels)
      epsilon_decay_steps: null   # = total_steps (branch a042c8f: epsilon_timesteps 700000)
      gamma: 0.99
      learning_rate: 0.0005
      batch_size: 64
      updates_per_step: 4         # paper: 4 optimisations per env step (each step trains both learners)
      rollout_fragment_length: 4  # 16 SGD steps every 4 env steps (what the paper states)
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
