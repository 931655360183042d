# Ablation of Fig. 6's "DQN + our RS" at the reference's realised replay ratio (experiments/fig6-reference/): the
# replay priorities (and so the importance weights of both members) come from the active learner's TD errors, not
# the passive one's (priority_from: passive in the base). Question: does prioritising by the passive learner's
# errors starve the acting learner of the transitions it needs? Everything else as the base.
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-priority-active
runs: 3
set:
  - levels.continuous.algorithm.priority_from=active
