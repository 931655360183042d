# The paper's Q-learning search (appendix, "Hyper-parameter selection"): learning rate 0.05 trained more stably than
# 0.1 or 0.2, and ε decaying linearly from 1.0 beat lower starting values. Here on the 8-rooms hierarchy with our
# shaping (the paper used the same settings with and without it), lr ∈ {0.05, 0.1, 0.2} × initial ε ∈ {1.0, 0.5},
# 3 seeds per point, ranked by the area under the exact gap curve (speed and stability in one number).
experiment: experiments/fig2b/rooms8-shaped.yaml
grid:
  levels.grid.algorithm.learning_rate: [0.05, 0.1, 0.2]
  levels.grid.algorithm.epsilon: [1.0, 0.5]
seeds: [0, 1, 2]
metric: gap_area
out: outputs/tune
