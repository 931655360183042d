# Fig. 6 as the reference ran it, arm R1: "DQN + our RS" as the reference's office2-0sh run trained it.
# Base: experiments/fig6-reference/office-dqn-shaped.yaml (abstract 10000 and grid 130000 tabular steps, then 700000
# continuous steps shaped by Φ = V̂*_grid∘φ0, the grid passive learner's value; the reference's replay ratio).
# Three details of the reference, none of which our other shaped arms had together:
# * passive: false. The reference's DQN run had no passive learner: one network, trained on the shaped reward, whose
#   own TD errors set the replay priorities and whose greedy policy is evaluated (the paper plots it, ρ̂^{b*}_0);
# * timeout_terminal: true, as RLlib 1.13: with the potential not zeroed at episode end, a terminal timeout drops
#   γΦ(s') from the target, so the persistent-potential bias the paper discusses reaches the fitted values;
# * network: reference (see r0-plain.yaml).
base: ../fig6-reference/office-dqn-shaped.yaml
name: as-reference-shaped
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.timeout_terminal=true
  - levels.continuous.algorithm.passive=false
