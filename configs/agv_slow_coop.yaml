# Cooperative MAXQ, slow travel: travel + load/unload about the mean assembly time (Fig. 9).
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
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
budget:
  sim_time: 60000
eval:
  every: 5000
  horizon: 2000
