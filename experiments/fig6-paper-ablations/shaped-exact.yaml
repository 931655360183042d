# Ablation of Fig. 6's "DQN + our RS" at the paper's stated replay ratio (experiments/fig6/, 4 SGD steps per env
# step): the potential is the *exact* optimal value V*_grid of the grid level's known model (value iteration)
# instead of the grid passive learner's V̂*. Everything else as the base, the same seeds 0-4.
# Question: at the paper's ratio and with the paper's network neither arm's greedy policy learns the task in 15 runs
# per arm (REPRODUCTION.md, "Earlier arms"). Is the learned potential what stops the shaped arm (its V̂* is 30% of
# V* at the start on average and 0 on most (cell, automaton state) pairs off the grid agent's route), or the regime
# itself (network, ratio, budget)? With the reference's network at the reference's ratio the exact potential made
# the acting member learn in 8 of 10 seeds where the learned one made it learn in none (fig6-ablations).
# Measured (docs/investigations.md, "With the exact potential at the paper's ratio"): no different from the
# learned potential (final success 0.08 active, 0 passive); 79 min for the 5 seeds on 2 cores (trials of 3 + 2).
base: ../fig6/office-dqn-shaped.yaml
name: ablation-paper-ratio-shaped-exact
runs: 5
set:
  - levels.continuous.shaping.value=exact
