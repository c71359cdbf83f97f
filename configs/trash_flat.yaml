# Two robots, each an independent flat Q-learner over its own observation (no hierarchy).
seed: 0
env:
  id: trash
  kwargs: {n_robots: 2, max_steps: 1000}
learner:
  name: flat_q
  alpha: 0.5
  gamma: 1.0
  init: 0.0
  epsilon: {start: 1.0, end: 0.0, decay_steps: 20000}
budget:
  steps: 100000
eval:
  every: 10000
