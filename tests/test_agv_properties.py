"""Hypothesis: random configs x random action sequences keep every invariant; illegal actions
raise EnvError and change nothing; random bad configs are refused with the field named."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deepmaxq.envs.agv.bound import capacity_bound
from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.rules import RULES, evaluate_rule
from deepmaxq.envs.agv.sim import GOTO, N_ACTIONS, AGVSim
from deepmaxq.errors import EnvError

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def configs(draw):
    w = [draw(st.floats(0.0, 1.0)) for _ in range(4)]
    if sum(w) < 1e-3:
        w[0] = 1.0
    mix = tuple(x / sum(w) for x in w)
    mean = draw(st.floats(0.3, 8.0))
    return AGVConfig(
        regime=draw(st.sampled_from(["fast", "slow"])),
        n_agvs=draw(st.integers(1, 5)),
        buffer_capacity=draw(st.integers(1, 4)),
        warehouse_capacity=draw(st.integers(1, 6)),
        interarrival_mean=mean,
        interarrival_var=draw(st.floats(0.0, 1.0)) * mean * mean / 3,
        part_mix=mix,
        assembly_mean=tuple(draw(st.floats(0.2, 40.0)) for _ in range(4)),
        assembly_var=tuple(draw(st.floats(0.0, 4.0)) for _ in range(4)),
        assembly_min=draw(st.floats(0.01, 1.0)),
        travel_time=draw(st.floats(0.01, 1.0)),
        load_time=draw(st.floats(0.01, 5.0)),
        unload_time=draw(st.floats(0.01, 5.0)),
        wait_time=draw(st.floats(0.05, 3.0)),
        beta=draw(st.floats(0.0, 0.1)),
        reward=draw(st.sampled_from(["team", "own"])),
    )


def _check(sim):
    assert sim.invariant_violations() == []
    c = sim.counts()
    assert c["arrived"] == c["waiting"] + c["carried"] + c["buffered"] + c["in_machines"] + c["delivered"] + c["lost"]


@SETTINGS
@given(cfg=configs(), seed=st.integers(0, 2**32 - 1), moves=st.lists(st.tuples(st.booleans(), st.integers(0, 40)), min_size=20, max_size=150))
def test_random_actions_on_random_configs(cfg, seed, moves):
    sim = AGVSim(cfg, seed=seed, horizon=5000.0)
    (d,) = sim.reset()
    t = 0.0
    for raw, k in moves:
        legal = [a for a in range(N_ACTIONS) if d.mask[a]]
        a = k if raw else legal[k % len(legal)]
        ok = d.mask[a] if a < N_ACTIONS else a - GOTO != d.obs[0]  # raw k >= 8 is the macro GOTO(k - 8)
        if not ok:
            before = sim.get_state()
            with pytest.raises(EnvError, match="is illegal"):
                sim.step({d.agent: a})
            assert sim.get_state() == before
            continue
        ds = sim.step({d.agent: a})
        assert sim.time >= t
        t = sim.time
        _check(sim)
        if sim.done:
            assert len(ds) == cfg.n_agvs
            break
        (d,) = ds
        assert 0 <= d.tau and 0 < d.discount <= 1 and d.reward >= 0
        assert math.isclose(d.discount, math.exp(-cfg.beta * d.tau), rel_tol=1e-12)


@settings(max_examples=12, deadline=None)
@given(cfg=configs(), seed=st.integers(0, 1000), rule=st.sampled_from(RULES))
def test_rules_on_random_configs_keep_invariants_and_stay_below_the_bound(cfg, seed, rule):
    r = evaluate_rule(cfg, rule, 1500.0, seed)
    # a finite run from an empty shop can only beat the long-run bound by arrival noise
    noise = 4 * math.sqrt(1500.0 / cfg.interarrival_mean) / 1500.0
    assert r["throughput"] <= capacity_bound(cfg) + noise
    sim = AGVSim(cfg, seed, horizon=300.0)
    from deepmaxq.envs.agv.rules import run_rule

    run_rule(sim, rule)
    _check(sim)


_BAD = {
    "n_agvs": st.sampled_from([0, -3, 1.5, "4", None]),
    "buffer_capacity": st.sampled_from([0, -1, 2.2, "3"]),
    "travel_time": st.floats(max_value=0.0, allow_nan=False) | st.just(float("nan")),
    "interarrival_mean": st.floats(max_value=0.0, allow_nan=False),
    "part_mix": st.lists(st.floats(0, 1), min_size=1, max_size=3).map(tuple),
    "beta": st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
    "reward": st.text(max_size=5).filter(lambda x: x not in ("team", "own")),
}


@settings(max_examples=60, deadline=None)
@given(data=st.data(), field=st.sampled_from(sorted(_BAD)))
def test_random_bad_configs_name_the_field(data, field):
    value = data.draw(_BAD[field])
    with pytest.raises(EnvError, match=f"AGVConfig.{field} "):
        AGVConfig(**{field: value})
