# Cooperative multi-agent MAXQ on the AGV task (4 AGVs, fast travel) in neural mode: the
# AGVs' Q nodes (one set for the four) are linear layers over factored one-hot features
# (envs/agv/features.py, the cardinalities traced through the hierarchy's abstractions);
# Root's (joint) Q nodes also see a one-hot of each other AGV's current subtask. Same as
# `deepmaxq train configs/agv_coop.yaml mode=neural` with share_tables and the neural section below.
seed: 0
mode: neural
env:
  id: agv
  kwargs: {regime: fast, n_agvs: 4, buffer_capacity: 3}
learner:
  name: coop
  alpha: 0.5
  gamma: 1.0
  joint_levels: 1
  # One network set for the four (homogeneous) AGVs: with one each, a Nav(t) that an AGV's
  # Root seldom picks stays half-trained, its greedy route runs round the loop for ever, and
  # the fleet collapsed once Root picked it (docs/results.md).
  share_tables: true
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# A gradient step every 8 primitive steps of any AGV (for speed: docs/results.md) on minibatches
# of 16 from each of the 19 tasks' segments of the team's buffer (10,000 transitions each, so
# that checkpoints stay small; the default 50,000 did not steady it).
neural:
  train_every: 8
  batch_size: 16
  buffer_size: 10000
  # Linear Q nodes over the factored one-hots: Nav(t) sees the cell alone, so its Q nodes are
  # exact tables. With the default MLP (64 tanh) a Nav's greedy route over near-equal values
  # ran round the loop for ever and the greedy fleet dropped to ~0 mid-run (docs/results.md).
  hidden: []
  # Adam on one-hot rows moves a value ~lr per step; annealed as in configs/trash_coop_neural.yaml.
  lr: 0.1
  lr_end: 0.01
  lr_decay_steps: 60000
  # Targets from the online networks, as a table bootstraps from its current values.
  target_every: 0
budget:
  sim_time: 30000
# Greedy evaluations as configs/agv_coop.yaml (5000 s horizons, see there).
eval:
  every: 5000
  horizon: 5000
