# Cooperative multi-agent MAXQ on the AGV task (the paper's Sec. 5.2, Fig. 8): 4 AGVs,
# joint completion functions at the children of Root, fast travel (the paper's parameters).
seed: 0
env:
  id: agv
  kwargs: {regime: fast, n_agvs: 4}
learner:
  name: coop
  alpha: 0.1
  gamma: 1.0
  joint_levels: 1
  epsilon: {start: 1.0, end: 0.01, decay_steps: 2000}
budget:
  sim_time: 20000
eval:
  every: 2000
  horizon: 2000
