# The FCFS dispatching rule (slow travel): `deepmaxq train` only evaluates it
# over budget.sim_time simulated seconds (no learning); see envs/agv/rules.py for its definition.
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 4, buffer_capacity: 3}
learner:
  name: rule
  rule: fcfs
budget:
  sim_time: 20000
