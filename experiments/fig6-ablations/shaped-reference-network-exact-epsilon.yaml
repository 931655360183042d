# Ablation of shaped-reference-network-exact.yaml (Fig. 6's "DQN + our RS" at the reference's realised ratio, the
# reference's network, the exact V*_grid as the potential) with ε decaying to 0.2 instead of 0.05 (the paper's and the
# reference's, docs/reference.md §Schedules). Question: the passive learner (Algorithm 1's output) mostly fails there
# while the active one learns, and its greedy route leaves the replay's support (`analyze support`); with more
# exploratory transitions from the active learner, does the passive one learn? 4 seeds; ≈ 25 min per 700k run here.
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-reference-network-exact-epsilon
runs: 4
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.shaping.value=exact
  - levels.continuous.algorithm.epsilon_end=0.2
