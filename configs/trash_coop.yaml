# Two robots, trash collection (the paper's Sec. 5.1), coop multi-agent MAXQ.
seed: 0
env:
  id: trash
  kwargs: {n_robots: 2, max_steps: 1000}
learner:
  name: coop
  alpha: 0.5
  gamma: 1.0
  joint_levels: 1
  epsilon: {start: 1.0, end: 0.0, decay_steps: 200}
budget:
  steps: 100000
eval:
  every: 10000
