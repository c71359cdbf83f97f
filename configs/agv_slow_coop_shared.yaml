# Cooperative MAXQ, slow travel, with one table set for all four AGVs (learner.share_tables; not
# in the paper: the agents are homogeneous, and their observations never name the others, so one
# agent's experience is valid for all). Four times the samples per joint value; measured better
# than configs/agv_slow_coop.yaml (the paper's per-agent tables) on seeds 0-1 (issue 9).
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 4, buffer_capacity: 3}
learner:
  name: coop
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  joint_levels: 1
  share_tables: true
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# 120,000 s: coop with shared tables still rose from 0.058 at 60,000 s to 0.062 (seed 0, 5000 s
# evaluations); every slow learner gets the same budget.
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop (see configs/agv_slow_coop.yaml).
eval:
  every: 20000
  horizon: 5000
