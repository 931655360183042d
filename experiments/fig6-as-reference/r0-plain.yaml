# Fig. 6 as the reference ran it, arm R0: plain "Dueling DQN", the reference's own baseline (its office2-0dqn run).
# Base: experiments/fig6-reference/office-dqn.yaml (the reference's realised replay ratio: 16 SGD steps of 64 after
# each whole episode; 840000 steps; epsilon over 700000; buffer 80000). Two details of the reference changed here:
# * network: reference (its RLlib 1.13 graph: 256-unit block outputs per automaton state, 256-unit dueling hidden
#   layers, its never-trained BatchNorm as a per-channel affine map; docs/reference.md "Network");
# * timeout_terminal: true (RLlib 1.13 applied the done mask at the 200-step limit: a timeout does not bootstrap).
# Against R0b (r0b-plain-bootstrapped.yaml: the same with bootstrapped timeouts) it measures what terminal timeouts
# do to plain DQN; against R1-R3 it is the baseline the paper's claim is tested on.
base: ../fig6-reference/office-dqn.yaml
name: as-reference-plain
runs: 10
set:
  - levels.continuous.algorithm.network=reference
  - levels.continuous.algorithm.timeout_terminal=true
