# Dietterich's MAXQ-Q on gymnasium Taxi-v4 (deterministic), gamma = 1.
# alpha = 1 is exact for a deterministic model; exploration: epsilon-greedy per task node.
seed: 0
mode: tabular
env:
  id: taxi
learner:
  name: maxq
  alpha: 1.0
  gamma: 1.0
  init: 0.0
  epsilon: {start: 1.0, end: 0.0, decay_steps: 100}
budget:
  steps: 30000
eval:
  every: 2000
checkpoint:
  every: 10000
