# Cooperative MAXQ on the firefighters' street: joint values at Root.
env:
  id: firefighters
  kwargs: {length: 9, max_steps: 100}
learner:
  name: coop
  alpha: 0.5
  leaf_alpha: mean
  joint_levels: 1
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
budget:
  steps: 20000
eval:
  every: 5000
  episodes: 100
checkpoint:
  every: 5000
