# Two robots, trash collection (the paper's Sec. 5.1), selfish multi-agent MAXQ.
seed: 0
env:
  id: trash
  kwargs: {n_robots: 2, max_steps: 1000}
learner:
  name: selfish
  alpha: 0.5
  gamma: 1.0
  epsilon: {start: 1.0, end: 0.0, decay_steps: 200}
budget:
  steps: 100000
eval:
  every: 10000
