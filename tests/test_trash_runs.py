"""Trash collection end to end: configs -> ``train`` -> run directory -> ``load`` -> checks.

* single robot: on the states its greedy policy visits from the standard start, the learned
  MAXQ values of what runs there equal the exact recursively optimal values of the DP solver
  (which, for this hierarchy, equal the flat optimum V*);
* two cooperating robots after a short run finish from the standard start in fewer steps than
  one robot can at best, each handling a different can (the paper's Figs. 6 and 7);
* the flat baseline's config runs;
* ``scripts/reproduce_trash.py --quick`` runs (a smoke test of the Fig. 7 script).

The exact solver reads states as the ``encode_state`` ints of its model ``P``, while the
hierarchy's callables read a robot's observation tuple; for one robot the observation *is*
the full state, so :func:`decoded` rebuilds the same task graph with every callable composed
with ``world.decode_state`` -- the solver gets an int-state hierarchy and nothing in the
library changes.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deepmaxq.envs.trash import TrashWorld, trash_hierarchy, transition_model
from deepmaxq.exact.solver import solve, value_iteration
from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.run import load, train
from deepmaxq.hierarchy import Hierarchy

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
OPTIMAL_ONE_ROBOT = 89  # from the standard start (the route of test_trash_hierarchy.py)


def decoded(h: Hierarchy, decode) -> Hierarchy:
    """``h`` with every callable reading ``decode(s)`` instead of ``s``."""
    return h.read_through(decode)


def greedy_episode(team, world: TrashWorld, start="standard"):
    """One greedy episode: per step (robot observations, whether robot 0's Root chose a child
    at this step, robot 0's running Root child, its running primitive), per-robot picks, the
    number of steps and whether the goal was reached."""
    obs, _ = world.reset(start=start)
    team.reset()
    steps, picks = [], [set() for _ in team.agents]
    while True:
        deciding = team.agents[0].current_subtask(0) is None
        actions = team.act(obs)
        steps.append((obs, deciding, team.agents[0].current_subtask(0), team.agents[0].current_subtask(1)))
        obs, r, term, trunc, info = world.step(actions)
        team.observe(r, obs, term, trunc, events=info["events"])
        for k, ev in enumerate(info["events"]):
            picks[k] |= {e.split(":")[1] for e in ev if e.startswith("pick:")}
        if term or trunc:
            return steps, picks, len(steps), term


def train_config(name: str, out: Path, *overrides: str) -> dict:
    cfg = load_config(CONFIGS / f"trash_{name}.yaml", ["logger.tensorboard=false", *overrides])
    return train(cfg, out, progress=False)


@pytest.fixture(scope="module")
def exact():
    world = TrashWorld(n_robots=1)
    return world, solve(decoded(trash_hierarchy(world), world.decode_state), transition_model(world), world.n_states)


def test_decoded_hierarchy_reads_ints_like_the_original_reads_tuples(exact):
    world, _ = exact
    h = trash_hierarchy(world)
    hd = decoded(h, world.decode_state)
    assert [n.name for n in hd.nodes] == [n.name for n in h.nodes]
    for i in range(0, world.n_states, 7):
        s = world.decode_state(i)
        for a, b in zip(h.nodes, hd.nodes):
            assert a.terminal(s) == b.terminal(i) and a.can_start(s) == b.can_start(i)
            for sa, sb in zip(a.slots, b.slots):
                assert sa.key(s) == sb.key(i) and sa.node(s) == sb.node(i)


def test_exact_hierarchical_optimum_is_the_flat_optimum(exact):
    world, sol = exact
    vstar = value_iteration(transition_model(world), world.n_states, 6)
    starts = list(world.start_states())
    assert np.allclose([sol.value("Root", s) for s in starts], vstar[starts])
    assert sol.value("Root", world.encode_state(world.standard_start())) == -OPTIMAL_ONE_ROBOT


def test_single_robot_learned_values_match_the_exact_solver(exact, tmp_path):
    """Along the greedy path from the standard start (89 steps, the optimum):

    * at each state where Root chooses, V(Root, s) is exact;
    * at every state, the running Root child j has exact V(j, s) and C(Root, s, j) (so
      Q(Root, s, j) = V*(s)), and inside Nav(t) the running move a has exact C(Nav(t), s, a);
    * everywhere on the path, V(Root, s) >= the exact value (optimistic init 0, alpha = 1 on a
      deterministic model: every update copies an upper bound).

    Not checked: V(Root, s) at states inside a Nav, where Root does not choose. There it is the
    max over *all* children, and the siblings never run from those states keep the (optimistic)
    values of their last exploratory run -- MAXQ-Q only refreshes the child that executes. With
    seed 0 that is C(Root, (T1 in Dump, T2 at can), NavDump) = -48 against the exact -56.
    """
    world, sol = exact
    summary = train_config("single", tmp_path / "single", "budget.steps=50000", "eval.every=50000")
    assert summary["primitive_steps"] == 50000
    team = load(tmp_path / "single")
    agent = team.agents[0]
    steps, picks, n, term = greedy_episode(team, TrashWorld(n_robots=1))
    assert term and n == OPTIMAL_ONE_ROBOT and picks == [{"T1", "T2"}]
    decisions = 0
    for (s,), deciding, child, prim in steps:
        i = world.encode_state(s)
        exact_v = sol.value("Root", i)
        assert agent.value("Root", s) >= exact_v - 1e-9, s
        if deciding:
            decisions += 1
            assert agent.value("Root", s) == pytest.approx(exact_v, abs=1e-9), s
        assert agent.value(child, s) == pytest.approx(sol.value(child, i), abs=1e-9), (s, child)
        assert agent.completion("Root", s, child) == pytest.approx(sol.completion("Root", i, child), abs=1e-9), (s, child)
        assert agent.value(child, s) + agent.completion("Root", s, child) == pytest.approx(exact_v, abs=1e-9), (s, child)
        if child.startswith("Nav"):
            assert agent.completion(child, s, prim) == pytest.approx(sol.completion(child, i, prim), abs=1e-9), (s, child, prim)
    assert decisions == 8  # NavT1, Pick, NavDump, Put, NavT2, Pick, NavDump, Put


def test_short_coop_run_beats_one_robot_and_splits_the_cans(tmp_path):
    # written for 1,000-step episodes: with the config's 200 the config's seed 0 is the one of
    # seeds 0-9 whose robots race (docs/results.md)
    summary = train_config("coop", tmp_path / "coop", "budget.steps=60000", "eval.every=60000",
                           "env.kwargs.max_steps=1000")
    assert summary["eval"]["finished"] > 0.5
    team = load(tmp_path / "coop")
    _, picks, steps, term = greedy_episode(team, TrashWorld(n_robots=2))
    assert term
    assert steps < OPTIMAL_ONE_ROBOT  # fewer than the best any single robot can do
    assert steps <= 50  # and well below (33 is two robots each on its own side, in parallel)
    a, b = picks
    assert len(a) == len(b) == 1 and a != b  # each robot handles a different can


def test_flat_baseline_config_runs(tmp_path):
    """configs/trash_flat.yaml trains and evaluates (flat learners run no subtasks: never a race)."""
    summary = train_config("flat", tmp_path / "flat", "budget.steps=500", "eval.every=500", "env.kwargs.max_steps=50")
    assert summary["learner"] == "flat_q" and summary["eval"]["race_fraction"] == 0.0


def test_reproduce_script_quick(tmp_path):
    out = tmp_path / "fig7.png"
    p = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "reproduce_trash.py"), "--quick", "--out", str(out), "--budget", "1000", "--every", "1000", "--max-steps", "50"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert out.stat().st_size > 10_000
    for name in ("coop", "selfish", "single", "flat"):
        assert f"| {name} |" in p.stdout
    assert "Learned policy for robot 0" in p.stdout and "Learned policy for robot 1" in p.stdout
