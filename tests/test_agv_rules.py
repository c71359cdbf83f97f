"""Dispatching rules and the capacity bound: exact equivalences, invariants, and rules vs the bound."""

import math

import pytest

from deepmaxq.envs.agv.bound import capacity_bound, capacity_bound_details, transport_cost
from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.hierarchy import da_available, dm_available
from deepmaxq.envs.agv.layout import LAYOUT
from deepmaxq.envs.agv.rules import RULES, RuleDriver, compare_rules, evaluate_rule, markdown_table, run_rule
from deepmaxq.envs.agv.sim import GOTO, LOAD1, UNLOAD, WAIT, AGVSim
from deepmaxq.errors import EnvError


# ------------------------------------------------------------------------------------ the bound
def test_bound_of_the_papers_parameters():
    fast = capacity_bound_details(AGVConfig.fast())
    # arrivals 0.25/s x mix vs machines 1/15, 1/24, 1/24, 1/30: type 1 arrival-limited, the rest machine-limited
    assert fast["type_limit"] == pytest.approx([0.05, 1 / 24, 1 / 24, 1 / 30])
    assert fast["capacity_bound"] == pytest.approx(1 / 6) and not fast["transport_binds"]
    # c_i = 2 (load + unload) + travel x (d(LD,Di) + 3 + d(Pi,UD) + 10) = 4 + 0.1 x (44, 68, 68, 44)
    assert transport_cost(AGVConfig.fast()) == pytest.approx([8.4, 10.8, 10.8, 8.4])
    slow = capacity_bound_details(AGVConfig.slow())
    assert transport_cost(AGVConfig.slow()) == pytest.approx([50.0, 62.0, 62.0, 50.0])
    # 4 AGV-seconds per second: type 1 fully (0.05 x 50 = 2.5), type 4 with the remaining 1.5 / 50
    assert slow["capacity_bound"] == pytest.approx(0.05 + 1.5 / 50) and slow["transport_binds"]
    one = capacity_bound(AGVConfig.fast(n_agvs=1))
    assert one == pytest.approx(0.05 + (1 - 0.05 * 8.4 - (1 / 30) * 8.4) / 10.8 + 1 / 30)


def test_bound_is_monotone_in_fleet_and_speeds():
    b = [capacity_bound(AGVConfig.slow(n_agvs=n)) for n in range(1, 12)]  # needs 9.33 AGVs
    assert all(x <= y + 1e-15 for x, y in zip(b, b[1:]))
    assert b[-1] == pytest.approx(1 / 6)  # enough AGVs: the flow bound
    assert capacity_bound(AGVConfig.slow(travel_time=0.1)) > capacity_bound(AGVConfig.slow())
    assert capacity_bound(AGVConfig(interarrival_mean=2.0, interarrival_var=0.5)) > capacity_bound(AGVConfig())


def test_transport_bound_is_tight_for_one_agv_cycling_one_type():
    """One AGV doing DM1, DA1, DM1, ... with parts always waiting and an instant machine reaches
    exactly 1 / c_1: the transport cost is the real minimum cycle, timed as the simulator does."""
    cfg = AGVConfig(n_agvs=1, part_mix=(1.0, 0, 0, 0), interarrival_mean=0.5, interarrival_var=0.01,
                    assembly_mean=(0.2, 24, 24, 30), assembly_var=0.0, assembly_min=0.1)
    c1 = transport_cost(cfg)[0]
    assert capacity_bound(cfg) == pytest.approx(1 / c1)
    D1, P1 = LAYOUT.drop[0], LAYOUT.pick[0]
    phase = {"k": 0}
    plan = [LOAD1, GOTO + D1, UNLOAD, GOTO + P1, LOAD1, GOTO + LAYOUT.UD, UNLOAD, GOTO + LAYOUT.LD]

    def decide(j, loc, load):
        a = plan[phase["k"] % len(plan)]
        phase["k"] += 1
        return a

    T = 5000.0
    sim = AGVSim(cfg, seed=0, horizon=T)
    sim.reset()
    sim.step({0: WAIT})  # let the first part arrive
    sim.run_policy(decide)
    assert abs(sim.delivered - T / c1) <= 1
    assert sim.throughput() <= capacity_bound(cfg) + 1e-12
    assert sim.throughput() > 0.99 * capacity_bound(cfg)


# ------------------------------------------------------------------------------------ the rules
def test_evaluate_rule_reports_throughput_and_bound_in_the_same_unit():
    r = evaluate_rule(AGVConfig(), "fcfs", 2000.0, seed=0)
    for k in ("throughput", "capacity_bound", "delivered", "sim_time"):
        assert k in r
    assert r["sim_time"] == 2000.0 and r["throughput"] == r["delivered"] / 2000.0
    assert r["capacity_bound"] == pytest.approx(1 / 6)
    with pytest.raises(EnvError, match="unknown dispatching rule 'lifo'"):
        evaluate_rule(AGVConfig(), "lifo", 10.0, 0)


@pytest.mark.parametrize("rule", RULES)
def test_fast_path_macro_and_primitive_driving_are_the_same_run(rule):
    """run_policy == step() Decision by Decision (identical state), and macro trips == cell moves
    (identical sequence of dispatching choices, deliveries, arrivals, losses)."""
    cfg = AGVConfig(buffer_capacity=2)
    runs = {}
    for macro in (True, False):
        for fast in (True, False):
            sim = AGVSim(cfg, seed=7, horizon=1500.0)
            drv = RuleDriver(sim, rule, macro)
            drv.record = True
            run_rule(sim, rule, macro, drv, fast=fast)
            runs[macro, fast] = (sim, drv)
    for macro in (True, False):
        a, b = runs[macro, True][0], runs[macro, False][0]
        assert a.get_state() == b.get_state()
    (m, dm), (p, dp) = runs[True, True], runs[False, True]
    assert dm.chosen == dp.chosen and len(dm.chosen) > 50
    assert (m.delivered, m.arrived, m.lost, m.delivered_by_type) == (p.delivered, p.arrived, p.lost, p.delivered_by_type)
    assert p.n_decisions > 3 * m.n_decisions  # the primitive run really moved cell by cell


@pytest.mark.parametrize("rule", RULES)
def test_rule_runs_keep_the_invariants_and_choose_only_available_subtasks(rule):
    cfg = AGVConfig(buffer_capacity=1 + RULES.index(rule))
    sim = AGVSim(cfg, seed=RULES.index(rule), horizon=3000.0)
    drv = RuleDriver(sim, rule, macro=True)
    ds = sim.reset()
    cap = cfg.buffer_capacity
    n = 0
    while not sim.done:
        d = ds[0]
        was_idle = drv.plan[d.agent] < 0
        a = drv.act(d)
        if was_idle and drv.plan[d.agent] >= 0:  # a new subtask: the hierarchy must allow it
            p = drv.plan[d.agent]
            assert (dm_available(d.obs, p + 1, cap) if p < 4 else da_available(d.obs, p - 3)), (d.obs, p)
        assert a >= GOTO or d.mask[a], (a, d.obs)  # claims make every load/unload legal on arrival
        ds = sim.step({d.agent: a})
        n += 1
        if n % 25 == 0:
            assert sim.invariant_violations() == []
    assert sim.invariant_violations() == [] and sim.delivered > 0


@pytest.mark.slow
def test_rule_runs_over_a_million_events():
    total = 0
    for seed in range(3):
        for rule in RULES:
            for regime in ("fast", "slow"):
                sim = AGVSim(AGVConfig(regime=regime), seed=seed, horizon=100_000.0)
                run_rule(sim, rule)
                assert sim.invariant_violations() == []
                total += sim.n_events
    assert total > 1_000_000


def _arrival_noise(cfg, horizon):
    """Standard deviation of the type-1 throughput from the binomial type draw (type 1 is the
    arrival-limited type in the fast regime; the machine-limited types hardly fluctuate)."""
    n = horizon / cfg.interarrival_mean
    p = cfg.part_mix[0]
    return math.sqrt(n * p * (1 - p)) / horizon


@pytest.mark.parametrize("rule", RULES)
def test_rules_are_strictly_below_the_bound_where_transport_binds(rule):
    for cfg in (AGVConfig.slow(), AGVConfig.fast(n_agvs=1), AGVConfig.slow(n_agvs=2, buffer_capacity=1)):
        bound = capacity_bound(cfg)
        for seed in (0, 1):
            tp = evaluate_rule(cfg, rule, 4000.0, seed)["throughput"]
            assert 0 < tp < bound, (cfg.regime, cfg.n_agvs, tp, bound)


@pytest.mark.parametrize("rule", RULES)
def test_rules_reach_the_flow_bound_in_the_fast_regime(rule):
    """Four fast AGVs have transport to spare: every rule keeps the bottleneck machines busy and
    delivers the bound, up to the sampling noise of the arrivals (this is not 'strictly below')."""
    cfg = AGVConfig.fast()
    bound = capacity_bound(cfg)
    T = 4000.0
    tps = [evaluate_rule(cfg, rule, T, seed)["throughput"] for seed in (0, 1, 2)]
    sd = _arrival_noise(cfg, T)
    for tp in tps:
        assert abs(tp - bound) < 4 * sd + 0.01 * bound, (tps, bound, sd)


def test_compare_rules_table():
    rows = compare_rules(regimes=("slow",), seeds=(0, 1), horizon=500.0, rules=("fcfs", "nsf"))
    assert [r["rule"] for r in rows] == ["fcfs", "nsf"] and all(len(r["runs"]) == 2 for r in rows)
    text = markdown_table(rows, 500.0, 2)
    assert "| slow | FCFS |" in text and "capacity bound" in text
