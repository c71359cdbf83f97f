# Cooperative MAXQ on the 8-machine factory (AGVConfig.factory8: the loop loop:8:cross, 16 AGVs,
# congestion on; parameters and their reasoning in envs/agv/README.md, "The 8-machine factory"),
# scored like configs/factory8_n16_congestion_{fcfs,hqf,nsf}.yaml: the greedy fleet over 5000 s
# from an empty shop on the evaluation stream EVAL_SEED + seed. The learner choices are those of
# configs/agv_slow_coop_shared.yaml (why each: docs/results.md) but learner.root_average (here it
# halved the greedy throughput), with init_tilde this factory's pseudo-reward (10 x bound 0.3333 /
# beta 0.01, envs/agv/hierarchy.py), and env.kwargs.claims (an empty AGV's DAi claims one of the
# assemblies waiting, so two AGVs do not race for one). The budget is scripts/scale_agv.py's, so this
# config is that script's "coop MAXQ (same, claims)" at 16 AGVs. What it measured, and against whom:
# docs/results.md, "AGV at scale".
seed: 0
env:
  id: agv
  kwargs:
    layout: "loop:8:cross"
    congestion: true
    n_agvs: 16
    part_mix: [0.15, 0.10, 0.15, 0.10, 0.15, 0.10, 0.15, 0.10]
    assembly_mean: [18.0, 27.0, 18.0, 27.0, 18.0, 27.0, 18.0, 27.0]
    assembly_var: 2.0
    interarrival_mean: 3.0
    interarrival_var: 0.5625
    travel_time: 0.4
    load_time: 3.0
    unload_time: 3.0
    claims: assemblies  # not in the paper (agv_hierarchy); without, half the DAi trips found the assembly gone
learner:
  name: coop
  all_goals: false  # as the other AGV configs; on, seed 0 drops from 0.289 to 0.248 (docs/results.md)
  alpha: 0.5
  leaf_alpha: mean
  gamma: 1.0
  joint_levels: 1
  joint_init: init  # deliveries pay >= 0, so no value is below init and the capped marginal is init: the paper's tables, without storing marginals
  share_tables: true
  joint_context: same
  init_tilde: 333.333
  epsilon: {start: 1.0, end: 0.05, decay_steps: 300}
budget:
  sim_time: 10000
eval:
  every: 5000
  horizon: 5000
