# Cooperative multi-agent MAXQ on the AGV task (4 AGVs, fast travel) in neural mode: the
# AGVs' Q nodes (one set for the four) are small MLPs over factored one-hot features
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
# that checkpoints stay small; the default 50,000 did not steady it); the rest are the
# NeuralConfig defaults.
neural: {train_every: 8, batch_size: 16, buffer_size: 10000}
budget:
  sim_time: 30000
# Greedy evaluations as configs/agv_coop.yaml (5000 s horizons, see there).
eval:
  every: 5000
  horizon: 5000
