# Two robots, trash collection, cooperative multi-agent MAXQ in neural mode: each robot's
# Q nodes are small MLPs over factored one-hot features (envs/trash/features.py); Root's
# (joint) Q nodes also see a one-hot of the other robot's current subtask. Same as
# `deepmaxq train configs/trash_coop.yaml mode=neural` with the neural section below.
seed: 0
mode: neural
env:
  id: trash
  kwargs: {n_robots: 2, max_steps: 1000}
learner:
  name: coop
  alpha: 0.5
  gamma: 1.0
  joint_levels: 1
  epsilon: {start: 1.0, end: 0.0, decay_steps: 200}
# A gradient step every 4 primitive steps: 267 vs 85 env steps/s at every step (3,000-step
# runs, seed 0, on the shared 2-core machine); the rest are the NeuralConfig defaults.
neural: {train_every: 4}
budget:
  steps: 100000
eval:
  every: 10000
