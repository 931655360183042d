# The paper's Delayed-Q search (appendix, "Hyper-parameter selection"): the PAC m was far too large, so m was
# searched in {1000, 200, 50, 30, 15} and 15 kept as the most stable. Here on the 4-rooms grid with the paper's
# 60000-step budget (experiments/fig2a/rooms4-delayedq.yaml), 3 seeds per point, ranked by the steps to within 5%
# of the exact optimum.
experiment: experiments/fig2a/rooms4-delayedq.yaml
grid:
  levels.grid.algorithm.m: [1000, 200, 50, 30, 15]
seeds: [0, 1, 2]
metric: steps_to_optimum
out: outputs/tune
