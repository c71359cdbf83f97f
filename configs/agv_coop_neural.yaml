# Cooperative multi-agent MAXQ on the AGV task (4 AGVs, fast travel) in neural mode: each
# AGV's Q nodes are small MLPs over factored one-hot features (envs/agv/features.py, the
# cardinalities traced through the hierarchy's abstractions); Root's (joint) Q nodes also
# see a one-hot of each other AGV's current subtask. Same as
# `deepmaxq train configs/agv_coop.yaml mode=neural` with the neural section below.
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
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
# A gradient step every 8 primitive steps (for speed: docs/results.md) on minibatches of 16 from
# each of the 19 tasks' buffers (10,000 transitions each, so that checkpoints stay small); the
# rest are the NeuralConfig defaults.
neural: {train_every: 8, batch_size: 16, buffer_size: 10000}
budget:
  sim_time: 30000
# Greedy evaluations as configs/agv_coop.yaml (5000 s horizons, see there).
eval:
  every: 5000
  horizon: 5000
