# Selfish multi-agent MAXQ: the same hierarchy, no knowledge of the other AGVs; fast travel.
seed: 0
env:
  id: agv
  kwargs: {regime: fast, n_agvs: 4, buffer_capacity: 3}
learner:
  name: selfish
  all_goals: false  # the AGV figures (README, docs/results.md) predate all-goals updating
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
budget:
  sim_time: 30000
# Greedy evaluations run 5000 s from an empty shop: long enough that neither the start-up nor
# too few deliveries dominate the number (docs/results.md).
eval:
  every: 5000
  horizon: 5000
