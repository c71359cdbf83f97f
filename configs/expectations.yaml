# What each shipped learner config achieves, on seeds no setting was chosen on (10 and up).
# scripts/check_configs.py trains each config on `seeds` seeds from 10 and checks every bound
# of its final greedy evaluation: `min` / `max` on a metric, or `at_least` the same metric of a
# rule config on the same seed (paired); `settle/<metric>` is the worst evaluation after half
# the budget over the final one. `why`: the bound's source, in a line.
taxi_maxq.yaml:
  seeds: 10
  expect: {mean_return: {min: 7.93}}
  why: "optimal from all 300 start states (value iteration on the env's model)"
taxi_flat_q.yaml:
  seeds: 10
  expect: {mean_return: {min: 7.93}}
  why: "flat Q reaches the same optimum, more slowly (its budget)"
taxi_maxq_neural.yaml:
  seeds: 10
  expect: {mean_return: {min: 7.93}}
  why: "the neural learner reaches the tabular optimum"
trash_coop.yaml:
  seeds: 10
  expect: {finished: {min: 1.0}, steps_to_goal: {max: 55}, settle/steps_to_goal: {max: 1.2}}
  why: "every start finishes; 55 steps is 1.1x the best two-robot figure measured (50.5); no evaluation after half the budget is 20 % above the final one"
trash_selfish.yaml:
  seeds: 10
  expect: {finished: {min: 1.0}}
  why: "every start finishes (selfish robots may race for one can: no bound on steps)"
trash_single.yaml:
  seeds: 10
  expect: {finished: {min: 1.0}}
  why: "every start finishes"
trash_coop_neural.yaml:
  seeds: 10
  expect: {finished: {min: 1.0}, steps_to_goal: {max: 60}}
  why: "within 1.2x of the best two-robot figure"
agv_coop.yaml:
  seeds: 10
  expect: {fraction_of_bound: {min: 0.95}}
  why: "fast travel: every dispatcher can saturate the capacity bound"
agv_coop_2level.yaml:
  seeds: 10
  expect: {fraction_of_bound: {min: 0.95}}
  why: "as agv_coop, with joint values at two levels"
agv_selfish.yaml:
  seeds: 10
  expect: {fraction_of_bound: {min: 0.95}}
  why: "fast travel leaves transport to spare"
agv_single.yaml:
  seeds: 10
  expect: {fraction_of_bound: {min: 0.5}}
  why: "one AGV is transport-bound; NSF reaches 0.91 of its bound, single MAXQ 0.63 (README)"
agv_coop_neural.yaml:
  seeds: 10
  expect: {fraction_of_bound: {min: 0.9}}
  why: "the neural coop learner near the bound (~10 CPU minutes a seed)"
agv_slow_coop_shared.yaml:
  seeds: 10
  expect: {throughput: {at_least: agv_slow_nsf.yaml}}
  why: "slow travel: at or above the best rule, seed by seed"
agv_slow_3agv_coop.yaml:
  seeds: 10
  expect: {throughput: {at_least: agv_slow_nsf.yaml}}
  why: "three AGVs, slow travel (the rule run with env.kwargs.n_agvs=3)"
  rule_overrides: [env.kwargs.n_agvs=3]
factory8_n16_congestion_coop.yaml:
  seeds: 10
  expect: {throughput: {at_least: factory8_n16_congestion_fcfs.yaml}}
  why: "16 AGVs, congestion: above FCFS seed by seed; below NSF (0.321), which it is not expected to reach"
trash_flat.yaml:
  seeds: 10
  expect: {finished: {max: 0.1}}
  why: "flat Q learns far slower (the paper's point): almost no start finishes at its budget"
agv_flat.yaml:
  seeds: 10
  expect: {throughput: {max: 0.01}}
  why: "flat Q learns far slower: no delivery by 70,000 s (the paper: 0.07)"
agv_slow_coop.yaml:
  seeds: 10
  expect: {throughput: {min: 0.045}}
  why: "the paper's literal coop with slow travel: 0.052 on seeds 0-4, below NSF (0.069)"
agv_slow_selfish.yaml:
  seeds: 10
  expect: {throughput: {min: 0.055}}
  why: "selfish with slow travel: 0.062 on seeds 0-4"
"agv_slow_coop_shared, 5 evaluation streams":
  config: agv_slow_coop_shared.yaml
  overrides: [eval.episodes=5]
  seeds: 20
  expect: {throughput: {at_least: agv_slow_nsf.yaml}}
  why: "the same bar with each policy (and NSF) scored as the mean of 5 arrival streams: one stream can catch a learned fleet in a blocked-machine cycle"
"agv_slow_3agv_coop, 5 evaluation streams":
  config: agv_slow_3agv_coop.yaml
  overrides: [eval.episodes=5]
  seeds: 10
  expect: {throughput: {at_least: agv_slow_nsf.yaml}}
  why: "the agv_slow_3agv_coop bar, each policy (and NSF) scored as the mean of 5 arrival streams"
  rule_overrides: [env.kwargs.n_agvs=3]
# Factories no shipped config uses (issue 19): the slow coop recipe unchanged, only env.kwargs,
# against the best of the three rules on the mean of 5 seeds. Fixed before any run; each moves
# a number the recipe could have been fitted to (pseudo-reward, fleet, mix, travel):
"factory: six AGVs":
  config: agv_slow_coop_shared.yaml
  overrides: [env.kwargs.n_agvs=6]
  seeds: 5
  expect: {throughput: {mean_at_least: [agv_slow_nsf.yaml, agv_slow_fcfs.yaml, agv_slow_hqf.yaml]}}
  why: "fleet size: transport bound 0.113 (pseudo-reward 112.9 where the paper's factory has 80)"
"factory: busier, another mix":
  config: agv_slow_coop_shared.yaml
  overrides: [env.kwargs.interarrival_mean=3.0, "env.kwargs.part_mix=[0.35,0.15,0.35,0.15]"]
  seeds: 5
  expect: {throughput: {mean_at_least: [agv_slow_nsf.yaml, agv_slow_fcfs.yaml, agv_slow_hqf.yaml]}}
  why: "a third more arrivals, types 1 and 3 dominant (the paper: 2 and 4): other parts worth fetching"
"factory: slower travel, five AGVs":
  config: agv_slow_coop_shared.yaml
  overrides: [env.kwargs.n_agvs=5, env.kwargs.travel_time=0.8, env.kwargs.load_time=10.0, env.kwargs.unload_time=10.0]
  seeds: 5
  expect: {throughput: {mean_at_least: [agv_slow_nsf.yaml, agv_slow_fcfs.yaml, agv_slow_hqf.yaml]}}
  why: "a travel regime between the paper's two (1.5x slow's costs): bound 0.0665, pseudo-reward 66.5"
"factory: six AGVs, 5 evaluation streams":
  config: agv_slow_coop_shared.yaml
  overrides: [env.kwargs.n_agvs=6, eval.episodes=5]
  seeds: 5
  expect: {throughput: {mean_at_least: [agv_slow_nsf.yaml, agv_slow_fcfs.yaml, agv_slow_hqf.yaml]}}
  why: "the six-AGV bar with each policy (and each rule) scored as the mean of 5 arrival streams"
"factory: slower travel, five AGVs, 5 evaluation streams":
  config: agv_slow_coop_shared.yaml
  overrides: [env.kwargs.n_agvs=5, env.kwargs.travel_time=0.8, env.kwargs.load_time=10.0, env.kwargs.unload_time=10.0, eval.episodes=5]
  seeds: 5
  expect: {throughput: {mean_at_least: [agv_slow_nsf.yaml, agv_slow_fcfs.yaml, agv_slow_hqf.yaml]}}
  why: "the slower-travel bar, each policy (and each rule) scored as the mean of 5 arrival streams"
