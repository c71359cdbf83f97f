# Cooperative MAXQ, slow travel: travel + load/unload about the mean assembly time (Fig. 9).
# The paper's per-agent tables and the team reward, which is the team's objective (what limits
# learning in this regime, and what was tried: docs/results.md).
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 4, buffer_capacity: 3}
learner:
  name: coop
  all_goals: false  # the AGV figures (README, docs/results.md) predate all-goals updating
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  joint_levels: 1
  joint_init: init  # deliveries pay >= 0, so no value is below init and the capped marginal is init: the paper's tables, without storing marginals
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# 120,000 s, the same budget for every slow learner: coop with shared tables still improves
# after half of it (docs/results.md).
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop: long enough that neither the start-up nor
# too few deliveries dominate the number (docs/results.md).
eval:
  every: 20000
  horizon: 5000
