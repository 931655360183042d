# Candidate: the grid level's training episodes start uniformly in the reachable (cell, automaton state) pairs
# outside the failure sink (exploring_starts), its V̂* still the passive Q-table's max.
base: grid-fixed-start.yaml
name: candidate-grid-exploring-starts
set:
  - levels.grid.algorithm.exploring_starts=true
