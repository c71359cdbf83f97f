# Cooperative multi-agent MAXQ (the paper's Sec. 5.2, Fig. 8): 4 AGVs, joint completion
# functions over the other AGVs' subtasks at the children of Root; fast travel.
seed: 0
env:
  id: agv
  kwargs: {regime: fast, n_agvs: 4, buffer_capacity: 3}
learner:
  name: coop
  all_goals: false  # the AGV figures (README, docs/results.md) predate all-goals updating
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  joint_levels: 1
  joint_init: init  # deliveries pay >= 0, so no value is below init and the capped marginal is init: the paper's tables, without storing marginals
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
budget:
  sim_time: 30000
# Greedy evaluations run 5000 s from an empty shop: long enough that neither the start-up nor
# too few deliveries dominate the number (docs/results.md).
eval:
  every: 5000
  horizon: 5000
