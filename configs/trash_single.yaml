# One robot does the whole trash collection task with the same hierarchy.
seed: 0
env:
  id: trash
  kwargs: {n_robots: 1, max_steps: 1000}
learner:
  name: maxq
  alpha: 1.0
  gamma: 1.0
  epsilon: {start: 1.0, end: 0.0, decay_steps: 200}
budget:
  steps: 100000
eval:
  every: 10000
