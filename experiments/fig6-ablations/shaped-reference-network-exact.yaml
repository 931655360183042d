# Ablation of Fig. 6's "DQN + our RS" at the reference's realised replay ratio: both shaped-reference-network.yaml
# (the reference's RLlib 1.13 network) and shaped-exact.yaml (the exact V*_grid as the potential, no cliffs where
# the grid agent never went). Question: with the network plain DQN learns the task with
# (plain-reference-network.yaml), does the shaped arm fail because of the learned potential?
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-reference-network-exact
runs: 3  # as the other ablations (docs/investigations.md ran 10: --runs 10); ≈ 16–21 min per 700k run here
         # (it learns: shorter episodes, so the 16 SGD steps after each come more often)
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.shaping.value=exact
