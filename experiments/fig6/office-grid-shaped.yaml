# Paper Fig. 6, upper levels of "DQN + our RS": the office task (paper Fig. 5 automaton, 10 states) on the abstract
# and grid levels; the grid's passive value is the potential of the continuous level (office-dqn-shaped.yaml).
# Source: appendix "Figure 6" (M2,d and M1,d) and docs/reference.md §Fig. 6.
#   M2,d (abstract): the colours of the office map, an edge where two colours touch; fail 10%, γ2 = 0.9, limit 30,
#   start G; Q-learning 10000 steps, lr 0.1 → 0.02, ε 1.0 → 0.0 (reference office2-2).
#   M1,d (grid): the cells of the same map, fail 4%, γ1 = 0.98, limit 70; Q-learning with our shaping 130000 steps,
#   lr 0.1 → 0.05, ε 1.0 → 0.1 reached at step 100000 (the paper gives no grid hyper-parameters; these are the
#   reference's saved run, branch abst2const-shaping 770edfe, whose table the paper's continuous run loaded).
# Deviations: the 21-wide office map on both levels, as that saved run (docs/reference.md §Maps: main's 19-wide grid
# config would misalign φ0's cells); but the grid starts at the continuous level's start (16, 6), not the saved run's
# (9, 1): the grid's passive V̂* is the potential of level 0, and a grid trained from (9, 1) never visits the continuous
# start in q0, so Φ0 was exactly 0 there (measured: V̂* > 0 in 178 of 1520 product states, 0 at (16, 6, q0); from
# (16, 6): V̂*(16, 6, q0) = 0.061, final exact gap 0.1%).
name: office-grid-shaped
runs: 5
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
