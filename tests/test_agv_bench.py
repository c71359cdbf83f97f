"""Smoke test: the benchmark script runs end to end on a tiny horizon (speed and --rules modes)."""

import importlib.util
import pathlib

import pytest

pytest.importorskip("simpy")
SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "bench_agv.py"


def _load():
    spec = importlib.util.spec_from_file_location("bench_agv", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_speed_and_rules_modes_run(capsys):
    bench = _load()
    bench.main(["--quick", "--horizon", "150", "--repeats", "1"])
    out = capsys.readouterr().out
    assert "SimPy" in out and "AGVSim.run_policy" in out and "speed-up" in out
    bench.main(["--rules", "--horizon", "150", "--seeds", "2"])
    out = capsys.readouterr().out
    assert "| fast | FCFS |" in out and "| slow | NSF |" in out


def test_simpy_model_is_the_same_model():
    """Same config, same seed: the SimPy model delivers the same assemblies to within a couple
    (our clock rounds random durations to the microsecond; nothing else differs)."""
    from deepmaxq.envs.agv.config import AGVConfig
    from deepmaxq.envs.agv.rules import run_rule
    from deepmaxq.envs.agv.sim import AGVSim

    bench = _load()
    for cfg in (AGVConfig.fast(), AGVConfig.slow(buffer_capacity=2)):
        for seed in (0, 1):
            for macro in (True, False):
                sim = AGVSim(cfg, seed, horizon=2000.0)
                run_rule(sim, "fcfs", macro)
                shop = bench.SimpyShop(cfg, seed, "fcfs", macro).run(2000.0)
                assert abs(sim.delivered - shop.delivered) <= 2 and abs(sim.lost - shop.lost) <= 2
                assert sim.delivered > 50
