# Selfish MAXQ on the firefighters' street: no knowledge of the other.
env:
  id: firefighters
  kwargs: {length: 9, max_steps: 100}
learner:
  name: selfish
  alpha: 0.5
  leaf_alpha: mean
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
budget:
  steps: 20000
eval:
  every: 5000
  episodes: 100
checkpoint:
  every: 5000
