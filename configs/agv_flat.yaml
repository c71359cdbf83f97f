# Flat Q-learning (the paper's Fig. 10): one flat learner per AGV over its full local observation,
# primitive actions, buffer capacity 1. n_agvs=1 gives the paper's single flat agent.
seed: 0
env:
  id: agv
  kwargs: {regime: fast, n_agvs: 4, buffer_capacity: 1}
learner:
  name: flat_q
  alpha: 0.5
  gamma: 1.0
  epsilon: {start: 1.0, end: 0.05, decay_steps: 200000}
budget:
  sim_time: 70000
# Greedy evaluations run 5000 s from an empty shop: long enough that neither the start-up nor
# too few deliveries dominate the number (docs/results.md).
eval:
  every: 10000
  horizon: 5000
