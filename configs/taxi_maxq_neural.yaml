# MAXQ-Q on gymnasium Taxi-v4 in neural mode: per-Q-node MLPs over factored one-hot
# features, SMDP targets from TorchRL replay buffers (deepmaxq/learners/neural_maxq.py;
# the `neural:` section takes any NeuralConfig field). Same as
# `deepmaxq train configs/taxi_maxq.yaml mode=neural` with the neural mode's own budget and
# an exploration floor of 0.05 (networks generalise: without the floor some moves are never
# retried).
seed: 0
mode: neural
env:
  id: taxi
learner:
  name: maxq
  alpha: 1.0
  gamma: 1.0
  init: 0.0
  epsilon: {start: 1.0, end: 0.05, decay_steps: 100}
neural: {}
# 15,000: at 10,000 one of seeds 10-19 (12) still left 2 % of starts stuck; with 15,000 all of
# seeds 10-29 are optimal (docs/results.md)
budget:
  steps: 15000
eval:
  every: 2000
checkpoint:
  every: 5000
