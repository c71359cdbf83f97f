# Cooperative MAXQ in neural mode: features derived from the hierarchy and the MultiDiscrete observations.
env:
  id: firefighters
  kwargs: {length: 9, max_steps: 100}
mode: neural
learner:
  name: coop
  alpha: 0.5
  joint_levels: 1
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
neural: {hidden: [32], batch_size: 32, learning_starts: 200, train_every: 4}
budget:
  steps: 6000
eval:
  every: 3000
  episodes: 50
