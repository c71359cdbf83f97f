# Cooperative MAXQ, slow travel, five learner choices and one way of executing the learned policy
# not in the paper (issues 9 and 19; what each one measured: docs/results.md):
# - learner.share_tables: one table set for all four AGVs (they are homogeneous and their
#   observations never name the others, so one agent's experience is valid for all).
# - learner.joint_context: same: Root's joint values for subtask a keyed by how many of the
#   others run a itself, the interaction the joint values exist for.
# - learner.init_tilde: pseudo_reward: never-tried entries of the pseudo-rewarded C~ tables start
#   at the largest pseudo-reward their task has paid (80 in this factory, envs/agv/hierarchy.py;
#   read off the task, so another factory gets its own), so untried routes get tried.
# - learner.root_average: the greedy (evaluated) policy reads, at Root, a per-entry exponential
#   average of C instead of its noisy last value; learning itself is unchanged.
# - learner.epsilon.decay_steps: 3000 (per task node's own decisions): Root decides about 4,000
#   times per AGV in the budget, so its exploration is still about 0.27 at the end (with 300 it
#   is below 0.06 after the first third). A fleet that stopped exploring kept whichever set of
#   machines it had settled on serving, right or wrong; the Nav nodes decide 7,000-32,000 times
#   and still reach 0.05-0.13, and every DMi / DAi has one child to run at a time.
seed: 0
env:
  id: agv
  kwargs: {regime: slow, n_agvs: 4, buffer_capacity: 3}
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
  init_tilde: pseudo_reward
  root_average: 0.003
  epsilon: {start: 1.0, end: 0.05, decay_steps: 3000}
# Every slow learner gets the same budget (see configs/agv_slow_coop.yaml).
budget:
  sim_time: 120000
# Greedy evaluations run 5000 s from an empty shop (see configs/agv_slow_coop.yaml), polled
# (Dietterich's polled execution): each AGV chooses again from Root at every decision instead of
# finishing the subtask it chose, on the same learned values (chosen on seeds 0-9 and the three
# factories' seeds 0-4; docs/results.md, session 26).
eval:
  polled: true
  every: 20000
  horizon: 5000
