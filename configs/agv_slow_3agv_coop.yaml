# Cooperative MAXQ with slow travel and three AGVs: a regime where the rules fall short of the
# capacity bound and the learner need not (issue 9). Transport binds harder than with four AGVs
# (bound 3 / 50 s = 0.06: all of type 1 and a little of type 4, the two cheapest trips); the rules
# serve whatever request comes first / has the longest queue / is nearest and so spend AGV time on
# types 2 and 3. The learner is configs/agv_slow_coop_shared.yaml with n_agvs 3 (init_tilde 80 is
# above this regime's pseudo-reward, 10 x 0.06 / 0.01 = 60, so still optimistic). The rules in
# this regime: configs/agv_slow_{fcfs,hqf,nsf}.yaml with env.kwargs.n_agvs=3.
# Root's exploration decays over 3,000 of its decisions and evaluations run polled, as in
# configs/agv_slow_coop_shared.yaml.
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 3, buffer_capacity: 3}
learner:
  name: coop
  all_goals: false  # the AGV figures (README, docs/results.md) predate all-goals updating
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  joint_levels: 1
  joint_init: init  # deliveries pay >= 0, so no value is below init and the capped marginal is init: the paper's tables, without storing marginals
  share_tables: true
  joint_context: same
  init_tilde: 80
  root_average: 0.003
  epsilon: {start: 1.0, end: 0.05, decay_steps: 3000}
budget:
  sim_time: 120000
eval:
  polled: true
  every: 20000
  horizon: 5000
