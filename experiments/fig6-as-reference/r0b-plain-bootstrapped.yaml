# Fig. 6 as the reference ran it, arm R0b: plain "Dueling DQN" with the reference's network and *bootstrapped*
# timeouts (ours). It is the same experiment as experiments/fig6-ablations/plain-reference-network.yaml, under the
# same name, so the two figures share its runs. Drawn here to separate the timeout change (R0 against R0b; R1
# against R1b) from the potential's effect.
base: ../fig6-reference/office-dqn.yaml
name: ablation-plain-reference-network
runs: 5
set:
  - levels.continuous.algorithm.network=reference
