"""The examples in ``examples/`` run (their ``--quick`` versions) and print what they claim.

Each runs as a user would run it: a fresh interpreter on the script, checked from its stdout.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from deepmaxq.envs.agv import AGVConfig, capacity_bound
from deepmaxq.exact.solver import value_iteration

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
NUMBER = r"(-?\d+(?:\.\d+)?)"


def run_example(name: str) -> str:
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--quick"],
        capture_output=True, text=True, timeout=120, cwd=EXAMPLES.parent,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def figure(stdout: str, label: str) -> float:
    """The number printed after ``label:`` on its own line."""
    m = re.search(rf"^{re.escape(label)}: {NUMBER}\b", stdout, re.MULTILINE)
    assert m, f"no '{label}: <number>' line in:\n{stdout}"
    return float(m.group(1))


def random_policy_return(episodes: int = 100, seed: int = 0) -> float:
    """Mean return of uniformly random actions on rainy Taxi (about -780: the 200-step cap)."""
    env = gym.make("Taxi-v4", is_rainy=True)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    total = 0.0
    for _ in range(episodes):
        env.reset()
        done = False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            total, done = total + r, term or trunc
    return total / episodes


def test_rainy_taxi_tabular_learns_near_the_optimum_and_neural_runs():
    out = run_example("rainy_taxi.py")
    env = gym.make("Taxi-v4", is_rainy=True)
    u = env.unwrapped
    optimum = value_iteration(u.P, 500, 6)[u.initial_state_distrib > 0].mean()
    assert figure(out, "optimal") == pytest.approx(optimum, abs=0.006)
    tabular = figure(out, "tabular MAXQ-Q")
    assert tabular > random_policy_return() + 500
    # 50,000 steps (also in --quick) bring tabular MAXQ-Q to the optimum, up to the sampling
    # error of 1,000 noisy greedy episodes
    assert abs(tabular - optimum) < 1.0
    neural = figure(out, "neural MAXQ-Q")  # --quick trains 1,000 steps only: it runs, no more
    assert -2000.0 <= neural <= 20.0  # between 200 illegal actions and one delivery in one step


def test_pettingzoo_coop_drives_the_aec_face_and_delivers():
    out = run_example("pettingzoo_coop.py")
    bound = capacity_bound(AGVConfig.fast(n_agvs=4))
    assert figure(out, "capacity bound") == pytest.approx(bound, abs=1e-4)
    m = re.search(rf"throughput while learning: {NUMBER}", out)
    assert m and 0.0 < float(m.group(1)) <= bound  # the exploring team did deliver
    assert 0.0 <= figure(out, "coop MAXQ (greedy)") <= bound + 1e-9
    assert 0.0 < figure(out, "NSF rule") <= bound + 1e-9


def test_torchrl_agv_trains_a_dqn_through_the_gym_face():
    out = run_example("torchrl_agv.py")
    bound = capacity_bound(AGVConfig.fast(n_agvs=1))
    assert re.search(r"^trained 1000 decisions in ", out, re.MULTILINE), out
    assert figure(out, "capacity bound") == pytest.approx(bound, abs=1e-4)
    for label in ("DQN (greedy)", "random legal actions"):
        assert 0.0 <= figure(out, label) <= bound + 1e-9
    assert 0.0 < figure(out, "NSF rule") <= bound + 1e-9


def test_torchrl_taxi_policy_rolls_out_the_greedy_evaluation():
    out = run_example("torchrl_taxi.py")
    greedy = figure(out, "greedy evaluation")
    assert greedy == pytest.approx(7.93, abs=1e-9)  # 15,000 steps (--quick) reach the optimum
    assert figure(out, "TorchRL rollout") == greedy  # the same 300 start states through env.rollout
    assert figure(out, "Collector episodes") >= 50  # 1,000 frames of ~13-step optimal episodes
    collected = figure(out, "Collector mean return")
    assert 3.0 <= collected <= 15.0  # sampled start states, optimal returns
    assert figure(out, "plain loop mean return") == collected  # the same seeded episodes, act by act


def test_demo_quick_prints_its_tables_writes_the_figure_and_no_progress_bar(tmp_path):
    """``scripts/demo.py --quick`` (what ``make demo`` runs, with short budgets): with stdout
    and stderr not a terminal it writes no progress bar, only its tables and the figure."""
    out = tmp_path / "demo"
    p = subprocess.run(
        [sys.executable, str(EXAMPLES.parent / "scripts" / "demo.py"), "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stderr == ""  # no tqdm bar (it would write "\r...%|...|" updates here)
    for rule in ("FCFS", "HQF", "NSF", "capacity bound"):
        assert re.search(rf"^\| {rule} \| {NUMBER} \| {NUMBER} \|$", p.stdout, re.MULTILINE), p.stdout
    assert "| taxi_maxq | 3000 |" in p.stdout and "| taxi_flat_q | 3000 |" in p.stdout
    png = out / "agv_learning_curve.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
