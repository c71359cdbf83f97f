# Selfish MAXQ, slow travel (Fig. 9).
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 4, buffer_capacity: 3}
learner:
  name: selfish
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# 120,000 s: coop with shared tables still rose from 0.058 at 60,000 s to 0.062 (seed 0, 5000 s
# evaluations); every slow learner gets the same budget.
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop: on 2000 s the start-up cost NSF 6 % of its
# 20,000 s throughput with slow travel (0.0665 vs 0.0708) and ~55 deliveries made the number noisy.
eval:
  every: 20000
  horizon: 5000
