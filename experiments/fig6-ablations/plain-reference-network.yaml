# Control for shaped-reference-network.yaml: plain "Dueling DQN" at the reference's realised replay ratio
# (experiments/fig6-reference/office-dqn.yaml) with the reference's RLlib 1.13 network (docs/reference.md §Network)
# instead of the paper's. Question: if the shaped arm learns more with that network, is it the network alone? This arm
# has the same network and no shaping. 5 seeds, as its base arm; ≈ 25 min per 840k run here (once it learns, episodes
# are shorter and their 16 SGD steps each come more often).
base: ../fig6-reference/office-dqn.yaml
name: ablation-plain-reference-network
runs: 5
set:
  - levels.continuous.algorithm.network=reference
