# Cooperative MAXQ, slow travel, four learner choices not in the paper (issue 9):
# - learner.share_tables: one table set for all four AGVs. The agents are homogeneous and their
#   observations never name the others, so one agent's experience is valid for all: four times
#   the samples per value.
# - learner.joint_context: same: Root's Q node for subtask a keys its joint values by how many
#   of the others run a itself (0..3) instead of the multiset of all their subtasks (165
#   contexts): the interaction the joint values exist for -- two AGVs after the same part or
#   assembly -- with every context that agrees on it pooled.
# - learner.init_tilde: 80, the pseudo-reward of the slow regime (10 x bound 0.08 / beta 0.01,
#   envs/agv/hierarchy.py): never-tried entries of the pseudo-rewarded C~ tables (Nav, DMi, DAi)
#   start optimistic. Their values are that bonus discounted, so an init of 0 is pessimistic:
#   a route never tried stayed untried (seed 1: Nav(P4) from the north never took the X -> Y
#   cross-link; 5.1 % of its navigation moves were detours, 0.0 % with init_tilde).
# - learner.root_average: 0.003: the greedy (evaluated) policy reads, at Root, a per-entry
#   exponential average of C over its updates (rate 0.003) instead of the last value: alpha 0.5
#   keeps Root's values following the others' deliveries, and the greedy fleet flipped between
#   near-equal choices from one evaluation to the next (0.060-0.077 on one seed). Seeds 0-9,
#   rate 1 (off) / 0.01 / 0.003 / 0.001: 0.068 / 0.070 / 0.072 / 0.058; with 3 AGVs 0.053 /
#   0.058 / 0.058 / 0.054 (`deepmaxq sweep configs/agv_slow_coop_shared.yaml --seeds 10
#   learner.root_average=...`). Learning itself is unchanged.
# Seeds 0-1 at 120,000 s (`deepmaxq sweep configs/agv_slow_coop.yaml --seeds 2 ...`): per-agent
# multiset 0.051 / 0.055, same 0.059 / 0.060, same + shared 0.074 / 0.058, + init_tilde 80
# 0.076 / 0.068. What still costs throughput: AGVs sent from UD to fetch an assembly that an
# AGV chaining DMi -> DAi at station i loads first (scripts/agv_policy_stats.py).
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
  joint_context: same
  init_tilde: 80
  root_average: 0.003
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# Every slow learner gets the same budget (see configs/agv_slow_coop.yaml).
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop (see configs/agv_slow_coop.yaml).
eval:
  every: 20000
  horizon: 5000
