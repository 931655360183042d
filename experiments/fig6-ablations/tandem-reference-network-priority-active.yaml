# Ablation of tandem-reference-network.yaml with the priorities from the acting learner's TD errors: the acting
# member is then a plain Dueling DQN in everything but its initial weights (plain-reference-network.yaml, which
# learns the task in 8 of 9 seeds), and the passive one a pure observer of its replay, the tandem setting of
# Ostrovski et al. 2021. Question: when the acting learner learns the task, does a passive DQN on its replay learn
# it too? (In tandem-reference-network.yaml the priorities come from the passive learner, as in the shaped arm, and
# the acting one often does not learn.) 3 seeds, as the other ablations (docs/investigations.md ran more: --runs
# N); ≈ 20 min per run here.
base: ../fig6-reference/office-dqn.yaml
name: ablation-tandem-reference-network-priority-active
runs: 3
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.tandem=true
  - levels.continuous.algorithm.total_steps=700000
  - levels.continuous.algorithm.priority_from=active
