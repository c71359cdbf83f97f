# The NSF dispatching rule (slow travel): `deepmaxq train` only evaluates it
# over eval.horizon simulated seconds where given, else budget.sim_time (no learning); see
# envs/agv/rules.py for its definition.
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 4, buffer_capacity: 3}
learner:
  name: rule
  rule: nsf
# 5000 s from an empty shop, on the learners' evaluation stream: the span (eval.horizon) and the
# seeds every learned policy is scored on, so rules and learners are compared like for like.
budget:
  sim_time: 5000
