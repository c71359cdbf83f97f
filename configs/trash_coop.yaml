# Two robots, trash collection (the paper's Sec. 5.1), coop multi-agent MAXQ.
seed: 0
env:
  id: trash
  # Episodes cut at 200 steps (a greedy team needs ~50): a long first episode, partners still
  # wandering, wrote its cost into Root's joint values, which no later visit corrected
  # (1,000 steps: 16 of 20 unseen seeds pass configs/expectations.yaml; 200: 20 of 20; docs/results.md).
  kwargs: {n_robots: 2, max_steps: 200}
learner:
  name: coop
  alpha: 0.5
  gamma: 1.0
  joint_levels: 1
  # The paper's tables, not the default marginal start: 20 of 20 unseen seeds pass
  # configs/expectations.yaml with them, 17 of 20 with the marginal (a start or two stuck; docs/results.md).
  joint_init: init
  epsilon: {start: 1.0, end: 0.0, decay_steps: 200}
budget:
  steps: 100000
eval:
  every: 10000
