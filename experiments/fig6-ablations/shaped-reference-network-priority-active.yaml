# Ablation of Fig. 6's "DQN + our RS" at the reference's realised replay ratio: both shaped-reference-network.yaml
# (the reference's RLlib 1.13 network) and shaped-priority-active.yaml (replay priorities from the active learner's
# TD errors on the shaped reward, as the reference's one learner had, instead of the passive learner's on the true
# reward). Question: with the network plain DQN learns the task with (plain-reference-network.yaml), does the shaped
# arm fail because its replay is prioritised by the passive learner?
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-reference-network-priority-active
runs: 3  # as the other ablations; ≈ 12 min per 700k run here
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.priority_from=active
