# A task of our own, not in the paper: a sequence of stages on the 8-rooms map, written as an LTLf formula over the
# rooms fluents (the colour names of the rooms): visit blue, then orange, then gray, and do not enter pink before blue.
# Its minimal automaton has 5 states (waiting for blue, for orange, for gray; accepting; the failure sink reached by
# pink before blue): `python -m multinav automaton --formula "..." --logic ltlf --fluents rooms --map rooms8`.
# Trained through the hierarchy as Fig. 2b's "ours" (experiments/fig2b/rooms8-shaped.yaml): the abstract rooms MDP
# with the same formula, then the grid shaped by the abstract passive value (φ keeps colour and automaton state).
# One change: the abstract level trains 100000 steps, not 10000. Its reward is sparser here (a random 30-step episode
# rarely completes three stages in order); after 10000 steps 2 of 3 seeds had not found it, and after 30000 one seed's
# V̂* still left its grid 16% above the optimum at 290000 steps. The abstract steps are cheap (40 product states).
# Exact optimum of the grid level: 39.67 expected steps (the shortest path detours through blue and orange).
name: rooms8-sequence
runs: 5
levels:
  - name: abstract
    env: {kind: abstract_rooms, map: rooms8, start: g, fail_p: 0.1, time_limit: 30}
    task: {kind: ltlf, formula: "F(blue & F(orange & F gray)) & (!pink U blue)", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 100000, gamma: 0.9, learning_rate: 0.1, learning_rate_end: 0.02,
                epsilon: 1.0, epsilon_end: 0.0}
    evaluation: {interval: 1000, episodes: 10}
  - name: grid
    env: {kind: grid_rooms, map: rooms8, start: [2, 3], fail_p: 0.04, time_limit: 70}
    task: {kind: ltlf, formula: "F(blue & F(orange & F gray)) & (!pink U blue)", fluents: rooms}
    algorithm: {kind: q_learning, total_steps: 290000, gamma: 0.98, learning_rate: 0.05, learning_rate_end: 0.01,
                epsilon: 1.0, epsilon_end: 0.1, epsilon_decay_steps: 200000}
    shaping: {from: abstract, return_invariant: false}
    evaluation: {interval: 1000, episodes: 10}
