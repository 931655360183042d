# Control for shaped-reference-network-exact.yaml (Fig. 6's "DQN + our RS" at the reference's realised ratio, the
# reference's network, the exact V*_grid as the potential): the same active/passive pair of DQNs with the shaping
# removed, both members on the true reward (`tandem`; the passive one is still the output and still sets the
# priorities, as there), 700000 steps and ε over them as the shaped arm. Question: there the passive learner mostly
# fails while the active one learns, its greedy route off the replay's support; is that caused by the behaviour the
# shaping induces, or is it the difficulty of any passive deep Q-learner on another learner's replay (the "tandem"
# effect of Ostrovski et al. 2021)? The active member here is a plain Dueling DQN (plain-reference-network.yaml
# learns the task in 8 of 9 seeds). 3 seeds, as the other ablations (docs/investigations.md ran more: --runs N);
# ≈ 20 min per run here.
base: ../fig6-reference/office-dqn.yaml
name: ablation-tandem-reference-network
runs: 3
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.tandem=true
  - levels.continuous.algorithm.total_steps=700000
  - levels.continuous.algorithm.priority_from=passive
