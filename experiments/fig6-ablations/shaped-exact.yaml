# Ablation of Fig. 6's "DQN + our RS" at the reference's realised replay ratio (experiments/fig6-reference/):
# the potential is the *exact* optimal value V*_grid of the grid level's known model (value iteration) instead of
# the grid passive learner's V̂*. Question: does the learned potential's weakness (0 on most (cell, automaton state)
# pairs the grid agent never visited: crossing into one is a shaping penalty −Φ(s)) explain the shaped arm's poor
# exploration? The exact V*_grid has no such cliffs. Everything else as the base.
base: ../fig6-reference/office-dqn-shaped.yaml
name: ablation-shaped-exact
runs: 3
set:
  - levels.continuous.shaping.value=exact
