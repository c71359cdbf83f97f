# Flat Q-learning on gymnasium Taxi-v4, gamma = 1: the baseline without a hierarchy.
# Optimistic init (20 = the delivery reward) is what makes it reach the optimum at all
# (docs/results.md).
seed: 0
mode: tabular
env:
  id: taxi
learner:
  name: flat_q
  alpha: 1.0
  gamma: 1.0
  init: 20.0
  epsilon: {start: 1.0, end: 0.0, decay_steps: 2000}
budget:
  steps: 150000
eval:
  every: 10000
checkpoint:
  every: 50000
