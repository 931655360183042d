# Fig. 6 as the reference ran it, arm R1b: R1 (r1-shaped.yaml) with bootstrapped timeouts (ours). It separates the
# timeout change from the one-learner change: R1b against R1 is the timeout alone; R1b against the shaped arms
# with a passive learner (experiments/fig6-ablations/shaped-reference-network.yaml) is the passive learner alone.
base: ../fig6-reference/office-dqn-shaped.yaml
name: as-reference-shaped-bootstrapped
runs: 5
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.passive=false
