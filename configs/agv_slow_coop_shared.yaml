# Cooperative MAXQ, slow travel, two learner choices not in the paper (issue 9):
# - learner.share_tables: one table set for all four AGVs. The agents are homogeneous and their
#   observations never name the others, so one agent's experience is valid for all: four times
#   the samples per value.
# - learner.joint_context: same: Root's Q node for subtask a keys its joint values by how many
#   of the others run a itself (0..3) instead of the multiset of all their subtasks (165
#   contexts): the interaction the joint values exist for -- two AGVs after the same part or
#   assembly -- with every context that agrees on it pooled.
# Seeds 0-1 at 120,000 s (`deepmaxq sweep configs/agv_slow_coop.yaml --seeds 2 ...`): per-agent
# multiset 0.051 / 0.055, same 0.059 / 0.060, same + shared 0.074 / 0.058. What still costs
# throughput: AGVs sent from UD to fetch an assembly that an AGV chaining DMi -> DAi at station
# i loads first (26 % of DA trips aborted on seed 1, 7 % on the best seed).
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
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# Every slow learner gets the same budget (see configs/agv_slow_coop.yaml).
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop (see configs/agv_slow_coop.yaml).
eval:
  every: 20000
  horizon: 5000
