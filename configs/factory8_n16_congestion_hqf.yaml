# The HQF dispatching rule on the 8-machine factory (AGVConfig.factory8: the loop loop:8:cross,
# 16 AGVs, congestion on; parameters and their reasoning in envs/agv/README.md, "The 8-machine
# factory"). `deepmaxq train` only evaluates it over eval.horizon simulated seconds where given,
# else budget.sim_time (no learning); see envs/agv/rules.py for the rule. Other fleets: deepmaxq sweep this file
# env.kwargs.n_agvs=4,8,16,32 --seeds 5.
seed: 0
env:
  id: agv
  kwargs:
    layout: "loop:8:cross"
    congestion: true
    n_agvs: 16
    part_mix: [0.15, 0.10, 0.15, 0.10, 0.15, 0.10, 0.15, 0.10]
    assembly_mean: [18.0, 27.0, 18.0, 27.0, 18.0, 27.0, 18.0, 27.0]
    assembly_var: 2.0
    interarrival_mean: 3.0
    interarrival_var: 0.5625
    travel_time: 0.4
    load_time: 3.0
    unload_time: 3.0
learner:
  name: rule
  rule: hqf
# 5000 s from an empty shop, on the learners' evaluation stream: the span (eval.horizon: 5000) and
# the seeds the factory's learners are to be scored on, so rules and learners compare like for like.
budget:
  sim_time: 5000
