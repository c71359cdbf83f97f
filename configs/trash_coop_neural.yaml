# Two robots, trash collection, cooperative multi-agent MAXQ in neural mode: each robot's Q nodes
# are linear layers over a one-hot of the node's whole key (neural.features below; the keys:
# envs/trash/features.py); Root's (joint) Q nodes see the other robot's current subtask too.
# configs/trash_coop.yaml's learner in neural mode, with 1,000-step episodes (200 did worse
# here: docs/results.md) and the neural section below.
seed: 0
mode: neural
env:
  id: trash
  kwargs: {n_robots: 2, max_steps: 1000}
learner:
  name: coop
  alpha: 0.5
  gamma: 1.0
  joint_levels: 1
  epsilon: {start: 1.0, end: 0.0, decay_steps: 200}
neural:
  # A gradient step every 4 primitive steps, for speed (docs/results.md).
  train_every: 4
  # Linear Q nodes (no hidden layer) over one-hot keys. Nav(t)'s key is the cell
  # alone, so its Q nodes are exact tables: an untried (cell, move) keeps the optimistic init 0
  # -- the only exploration left once epsilon reaches 0 (hidden layers compared: docs/results.md).
  hidden: []
  # One input per whole key (with the other's subtask at Root): each linear Q node is a table,
  # interactions included. Over factored blocks (additive in the two statuses and the other's
  # subtask) 4 of seeds 0-9 ended above 60 steps, the robots racing for one can; crossed, none.
  features: crossed
  lr: 0.05  # Adam; one-hot rows move ~lr per step, and Nav values reach -30
  # ... annealed to 0.005 over 30k gradient steps (120k primitive steps): at a constant rate
  # the greedy policy kept flipping (docs/results.md).
  lr_end: 0.005
  lr_decay_steps: 30000
  # Targets from the online networks, as the table bootstraps from its current values: a
  # target network lags a greedy loop's correction by target_every gradient steps
  # (docs/results.md).
  target_every: 0
budget:
  steps: 100000
eval:
  every: 10000
