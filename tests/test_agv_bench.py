"""The AGV simulator's speed work: golden trajectories, the SimPy model, the benchmark script.

The golden hashes pin the simulator's behaviour bit for bit: they were recorded with the
simulator every README figure was measured with (git 6587330), before any speed work, so an
optimisation that changes one tick, one float or one event of any trajectory fails here. (They
also pin numpy's Generator streams, which numpy keeps stable in practice but does not promise.)
"""

import hashlib
import json
import pathlib
import random

import pytest
from script_util import load_script

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.rules import RuleDriver, run_rule
from deepmaxq.envs.agv.sim import N_ACTIONS, WAIT, AGVSim, goto
from deepmaxq.errors import EnvError


_CONFIGS = {
    "fast": AGVConfig.fast(),
    "slow-cap2": AGVConfig.slow(buffer_capacity=2),
    "fast-own-6agv": AGVConfig.fast(reward="own", n_agvs=6),
    "slow-1agv-beta0": AGVConfig.slow(n_agvs=1, beta=0.0),
}


def _digest(h, d) -> None:
    h.update(repr((d.agent, d.obs, d.tau, d.reward, d.discount, tuple(sorted(d.events)), d.mask.tobytes())).encode())


def _final(h, sim) -> None:
    h.update(repr((sim.time, sim.counts(), sim.n_decisions, sim.n_events, sim.version, sim.lost_by_type)).encode())
    h.update(json.dumps(sim.get_state(), sort_keys=True).encode())


def random_run_hash(name: str, seed: int, n: int = 4000) -> str:
    """Hash of every Decision (time, obs, tau, reward, discount, events, mask) of a run driven by
    random legal actions (a fifth of them random goto's), then of the final state."""
    sim = AGVSim(_CONFIGS[name], seed, horizon=5_000.0)
    pick = random.Random(seed + 1000)
    h = hashlib.sha256()
    ds = sim.reset()
    for _ in range(n):
        if sim.done:
            break
        d = ds[0]
        _digest(h, d)
        h.update(repr(sim.time).encode())
        if pick.random() < 0.2:
            t = pick.randrange(sim.layout.n)
            a = goto(t) if t != d.obs[0] else WAIT
        else:
            a = pick.choice([k for k in range(N_ACTIONS) if d.mask[k]])
        ds = sim.step({d.agent: a})
    for d in ds if sim.done else ():
        _digest(h, d)
    _final(h, sim)
    return h.hexdigest()[:16]


def rule_run_hash(name: str, seed: int, rule: str, macro: bool, fast: bool, horizon: float = 3_000.0) -> str:
    """Hash of a rule-driven run: every subtask choice (time, agent, subtask), then the final state."""
    sim = AGVSim(_CONFIGS[name], seed, horizon=horizon)
    drv = RuleDriver(sim, rule, macro)
    drv.record = True
    run_rule(sim, rule, macro, drv, fast=fast)
    h = hashlib.sha256(repr(drv.chosen).encode())
    _final(h, sim)
    return h.hexdigest()[:16]


GOLDEN_RANDOM = {
    "fast/0": "661a856affe6881f",
    "fast/1": "4462d25ae4dab0eb",
    "fast/2": "15bc6778b3319b0d",
    "slow-cap2/0": "13f46a0a155c31c8",
    "slow-cap2/1": "7ef439e6a493802a",
    "slow-cap2/2": "de06e4d4d7716399",
    "fast-own-6agv/0": "32a2786eb03a66c9",
    "fast-own-6agv/1": "36068fd46165216f",
    "fast-own-6agv/2": "862166f3a557ec53",
    "slow-1agv-beta0/0": "d3b4c86e4595c8ee",
    "slow-1agv-beta0/1": "765193deb134ac1d",
    "slow-1agv-beta0/2": "5b128c1e9cca7e7d",
}
GOLDEN_RULES = {
    "fast/0/fcfs/macro": "2a1d6d029c4474a6",
    "fast/0/fcfs/primitive": "3ed69a13f47d4e59",
    "fast/0/hqf/macro": "2a1d6d029c4474a6",
    "fast/0/hqf/primitive": "3ed69a13f47d4e59",
    "fast/0/nsf/macro": "1640cd326deef42b",
    "fast/0/nsf/primitive": "b9f1b8f3d6245b21",
    "fast/1/fcfs/macro": "2a3fa6e5b6705ed7",
    "fast/1/fcfs/primitive": "7d1742b3c984e6eb",
    "fast/1/hqf/macro": "2a3fa6e5b6705ed7",
    "fast/1/hqf/primitive": "7d1742b3c984e6eb",
    "fast/1/nsf/macro": "381a3e67a77b9237",
    "fast/1/nsf/primitive": "b3083669018f5aec",
    "slow-cap2/0/fcfs/macro": "0755f6752a7be991",
    "slow-cap2/0/fcfs/primitive": "1538decc65d6a8b1",
    "slow-cap2/0/hqf/macro": "8cd54eefcefafb86",
    "slow-cap2/0/hqf/primitive": "59976bbe96679aea",
    "slow-cap2/0/nsf/macro": "834333f8074f9cc0",
    "slow-cap2/0/nsf/primitive": "f1adc355fec19067",
    "slow-cap2/1/fcfs/macro": "0740f936b3cc5de1",
    "slow-cap2/1/fcfs/primitive": "cf38d5a442930e12",
    "slow-cap2/1/hqf/macro": "2ce097f89471332c",
    "slow-cap2/1/hqf/primitive": "708c9c23645e2b21",
    "slow-cap2/1/nsf/macro": "d68b5b31996c4f2a",
    "slow-cap2/1/nsf/primitive": "fd39335c99760bba",
    "fast-own-6agv/0/fcfs/macro": "c099d0f5fa739f78",
    "fast-own-6agv/0/fcfs/primitive": "c82b5872bfb4136b",
    "fast-own-6agv/0/hqf/macro": "c099d0f5fa739f78",
    "fast-own-6agv/0/hqf/primitive": "c82b5872bfb4136b",
    "fast-own-6agv/0/nsf/macro": "39cbc69e3d2dc82b",
    "fast-own-6agv/0/nsf/primitive": "9672064e02c56e02",
    "fast-own-6agv/1/fcfs/macro": "0ecf112a52dfc970",
    "fast-own-6agv/1/fcfs/primitive": "5ce96a9831f1e84d",
    "fast-own-6agv/1/hqf/macro": "0ecf112a52dfc970",
    "fast-own-6agv/1/hqf/primitive": "5ce96a9831f1e84d",
    "fast-own-6agv/1/nsf/macro": "7f747d9fe7234743",
    "fast-own-6agv/1/nsf/primitive": "c434efecedcffd88",
    "slow-1agv-beta0/0/fcfs/macro": "fc297d34cea38d11",
    "slow-1agv-beta0/0/fcfs/primitive": "a5896c8bbc674995",
    "slow-1agv-beta0/0/hqf/macro": "17dba3a2951ff9dc",
    "slow-1agv-beta0/0/hqf/primitive": "5ef33240aead481a",
    "slow-1agv-beta0/0/nsf/macro": "d3ea977324d14787",
    "slow-1agv-beta0/0/nsf/primitive": "c5f52ff19ad20d58",
    "slow-1agv-beta0/1/fcfs/macro": "e357abf5107c913f",
    "slow-1agv-beta0/1/fcfs/primitive": "5c8c7c95260f0780",
    "slow-1agv-beta0/1/hqf/macro": "9c19ffee94ca7446",
    "slow-1agv-beta0/1/hqf/primitive": "552c1a5f03a51a4b",
    "slow-1agv-beta0/1/nsf/macro": "b7ead0893398e954",
    "slow-1agv-beta0/1/nsf/primitive": "404fc6a47b39494d",
}


@pytest.mark.parametrize("key", sorted(GOLDEN_RANDOM))
def test_random_trajectories_are_bit_identical_to_the_golden_ones(key):
    name, seed = key.rsplit("/", 1)
    assert random_run_hash(name, int(seed)) == GOLDEN_RANDOM[key]


@pytest.mark.parametrize("key", sorted(GOLDEN_RULES))
def test_rule_runs_are_bit_identical_to_the_golden_ones(key):
    name, seed, rule, mode = key.split("/")
    want = GOLDEN_RULES[key]
    assert rule_run_hash(name, int(seed), rule, mode == "macro", fast=True) == want
    if name == "fast" and seed == "0":  # the Decision path too (slower; once per rule and mode)
        assert rule_run_hash(name, int(seed), rule, mode == "macro", fast=False) == want


def _load():
    pytest.importorskip("simpy")
    return load_script("bench_agv")


def test_bench_speed_and_rules_modes_run(capsys):
    bench = _load()
    bench.main(["--quick", "--horizon", "150", "--repeats", "1"])
    out = capsys.readouterr().out
    assert "SimPy" in out and "AGVSim.run_policy" in out and "speed-up" in out
    bench.main(["--rules", "--horizon", "150", "--seeds", "2"])
    out = capsys.readouterr().out
    assert "| fast | FCFS |" in out and "| slow | NSF |" in out
    bench.main(["--factory8", "--horizon", "100", "--seeds", "2", "--fleets", "2,5"])
    out = capsys.readouterr().out
    assert "| 5 | 0.1524 | NSF |" in out and out.count("| HQF |") == 2
    sim_py = pathlib.Path(__file__).resolve().parents[1] / "envs" / "agv" / "sim.py"
    bench.main(["--against", str(sim_py), "--horizon", "150", "--repeats", "1", "--inner", "1"])
    out = capsys.readouterr().out
    assert out.count("| yes |") == 4 and "NO" not in out


def test_simpy_model_is_the_same_model():
    """Same config, same seed: the SimPy model delivers the same assemblies to within a couple
    (our clock rounds random durations to the microsecond; nothing else differs)."""
    bench = _load()
    for cfg in (AGVConfig.fast(), AGVConfig.slow(buffer_capacity=2)):
        for seed in (0, 1):
            for macro in (True, False):
                sim = AGVSim(cfg, seed, horizon=2000.0)
                run_rule(sim, "fcfs", macro)
                shop = bench.SimpyShop(cfg, seed, "fcfs", macro).run(2000.0)
                assert abs(sim.delivered - shop.delivered) <= 2 and abs(sim.lost - shop.lost) <= 2
                assert sim.delivered > 50


def test_run_policy_stops_cleanly_when_the_policy_fails_and_resumes_exactly():
    """A policy error or an illegal action inside run_policy leaves the sim as the step() loop
    has it at that Decision (that agent pending, counters up to date); run_policy then resumes
    to the same end as a run never interrupted."""
    cfg = AGVConfig.fast()
    ref = AGVSim(cfg, 3, horizon=1500.0)
    run_rule(ref, "fcfs", True)
    sim = AGVSim(cfg, 3, horizon=1500.0)
    sim.reset()
    drv = RuleDriver(sim, "fcfs")
    calls = []

    def flaky(j, loc, ld):
        calls.append(j)
        if len(calls) == 700:
            raise KeyError("policy bug")
        if len(calls) == 1400:
            return goto(loc)  # illegal: already there
        return drv.decide(j, loc, ld)

    for n, err in ((700, KeyError), (1400, EnvError)):
        with pytest.raises(err):
            sim.run_policy(flaky)
        twin = AGVSim(cfg, 3, horizon=1500.0)
        ds = twin.reset()
        tdrv = RuleDriver(twin, "fcfs")
        for _ in range(n - 1 - (n > 700)):  # the failed calls were no Decisions
            ds = twin.step({ds[0].agent: tdrv.act(ds[0])})
        assert sim.pending == calls[-1] == ds[0].agent
        assert sim.get_state() == twin.get_state()
    sim.run_policy(flaky)
    assert sim.get_state() == ref.get_state()
