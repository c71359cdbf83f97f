# Two robots, trash collection, cooperative multi-agent MAXQ in neural mode: each robot's
# Q nodes are linear layers over factored one-hot features (envs/trash/features.py); Root's
# (joint) Q nodes also see a one-hot of the other robot's current subtask. Same as
# `deepmaxq train configs/trash_coop.yaml mode=neural` with the neural section below.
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
  # A gradient step every 4 primitive steps: 267 vs 85 env steps/s at every step (3,000-step
  # runs, seed 0, on the shared 2-core machine).
  train_every: 4
  # Linear Q nodes (no hidden layer) over the factored one-hot keys. Nav(t)'s key is the cell
  # alone, so its Q nodes are exact tables: an untried (cell, move) keeps the optimistic init 0
  # -- the only exploration left once epsilon reaches 0 -- with no hidden features shared
  # between cells. Seed 0, 30k steps, cells (of 123) whose greedy Nav(T1|T2|Dump) path
  # reaches the target (`scripts/ablate_tabular_neural.py --nav-reach RUN_DIR`), range over
  # the 2 robots x 3 targets: tanh 64 (the NeuralConfig defaults) 0-8,
  # tanh 256 0-14, tanh 64 at lr 0.01 1-5, linear 1-77, tabular 11-29.
  hidden: []
  lr: 0.05  # Adam; one-hot rows move ~lr per step, and Nav values reach -30
  # ... annealed to 0.005 over 30k gradient steps (120k primitive steps): at a constant 0.05
  # the greedy policy kept flipping (seed 0, steps to goal at 80k / 100k / ... / 200k:
  # 982, 77, 73, 375, 66, 946, 93); annealed: 57, 49.8, 49.9 at 80k / 100k / 120k.
  lr_end: 0.005
  lr_decay_steps: 30000
  # Targets from the online networks, as the table bootstraps from its current values: a
  # target network lags a greedy loop's correction by target_every gradient steps (same
  # measure: linear 1-77 with target_every 100, 5-123 with none (5 of 6 above 80); tanh 64
  # 0-122 with target_every 10, 3-61 with none).
  target_every: 0
budget:
  steps: 100000
eval:
  every: 10000
