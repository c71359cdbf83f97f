# Cooperative MAXQ, slow travel: travel + load/unload about the mean assembly time (Fig. 9).
# The paper's per-agent tables. Measured causes of poor slow-regime learning (issue 9, seeds 0-1):
# Nav circling for ever under the team reward (fixed in envs/agv/hierarchy.py: pseudo_reward),
# idling while work waits (fixed there: Wait only for idle AGVs), and the team reward's noise at
# Root: an AGV's own choice moves the team's value (r / beta ~ 5) by under one delivery, while
# the others' deliveries during one trip are Poisson noise that alpha 0.5 keeps in the values
# (env.kwargs.reward=own, each AGV paid for its own deliveries only, learned more: 0.051 and
# 0.055 against 0.034 and 0.042 before the Wait fix; kept off: it is not the team's objective).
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
# 120,000 s: coop with shared tables still rose from 0.058 at 60,000 s to 0.062 (seed 0, 5000 s
# evaluations); every slow learner gets the same budget.
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop: on 2000 s the start-up cost NSF 6 % of its
# 20,000 s throughput with slow travel (0.0665 vs 0.0708) and ~55 deliveries made the number noisy.
eval:
  every: 20000
  horizon: 5000
