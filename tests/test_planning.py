"""Planning from a model of the moves (``MaxQQ(planning=k)``, Dyna): what the model holds, that
its replays are exact SMDP updates (the solver's values), and that a resumed run is exact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from taxi_util import make_maxq, taxi_solution, train_on_gym

import deepmaxq
from deepmaxq.envs.taxi.hierarchy import N_STATES
from deepmaxq.errors import ConfigError
from deepmaxq.learners.maxq import MODEL_OUTCOMES, MaxQQ
from deepmaxq.learners.multi import maxq_team
from state_util import state_diff

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def navigate_errors(agent: MaxQQ, sol) -> float:
    """Largest |V(Navigate(t), s) - V*(Navigate(t), s)| over every state where it can run."""
    navs = [n for n in agent.h.composites if n.task == "Navigate"]
    return max(abs(agent.value(n.name, s) - sol.value(n.name, s)) for n in navs for s in range(N_STATES)
               if not n.terminal(s))


def test_the_model_holds_the_moves_only_and_their_last_outcomes():
    agent = make_maxq(0, planning=3)
    train_on_gym(agent, 3000, 0)
    b = agent.backend
    assert b._entries and list(b.model) == b._entries
    for (nid, slot, depth, key), outcomes in b.model.items():
        assert agent.nodes[agent.nodes[nid].slots[slot].target].primitive  # a move, never a subtask
        assert depth == agent.h.depth[nid]
        assert 1 <= len(outcomes) == min(b.model_seen[(nid, slot, depth, key)], MODEL_OUTCOMES)
    # Root's and Get's / Put's subtask Q nodes are not modelled; Navigate's moves and Pickup are
    modelled = {agent.nodes[nid].task for nid, *_ in b.model}
    assert "Navigate" in modelled and "Root" not in modelled
    # a Navigate move seen more often than the ring holds keeps exactly its last outcomes
    entry = max(b.model_seen, key=b.model_seen.get)
    assert b.model_seen[entry] > MODEL_OUTCOMES and len(b.model[entry]) == MODEL_OUTCOMES


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planning_replays_are_exact_updates_navigate_equals_the_solver(seed):
    """Taxi is deterministic: replayed updates with alpha 1 are the Bellman backups of the
    moves, so after 2,000 steps every Navigate value is V* to 1e-9 (without planning, 2,000
    steps leave some cells' routes wrong: a replay that used a stale or wrong target would not
    reach V*)."""
    sol = taxi_solution()
    planned = make_maxq(seed, planning=10)
    train_on_gym(planned, 2000, seed)
    assert navigate_errors(planned, sol) < 1e-9
    plain = make_maxq(seed)
    train_on_gym(plain, 2000, seed)
    assert navigate_errors(plain, sol) > 0.5


def test_a_resumed_planning_learner_keeps_training_identically(tmp_path):
    a = make_maxq(3, planning=4)
    train_on_gym(a, 3000, 3)
    path = tmp_path / "mid.pt"
    torch.save(a.state_dict(), path)
    b = make_maxq(0, planning=4)
    b.load_state_dict(torch.load(path, weights_only=True))
    b.rng.bit_generator.state = a.rng.bit_generator.state  # the run owns the generator
    assert b.backend.model == a.backend.model and b.backend.model_seen == a.backend.model_seen
    assert train_on_gym(a, 3000, 33) == train_on_gym(b, 3000, 33)
    assert state_diff(a.state_dict(), b.state_dict()) is None


def test_planning_is_tabular_only_and_a_count():
    with pytest.raises(ValueError, match="planning"):
        make_maxq(0, planning=-1)
    with pytest.raises(ValueError, match="planning"):
        make_maxq(0, planning=1.5)
    h = make_maxq(0).h
    with pytest.raises(ConfigError, match="learner.planning"):
        maxq_team(h, 2, mode="neural", planning=5)
    off = make_maxq(0)
    train_on_gym(off, 500, 0)
    assert off.backend.model == {}  # planning 0 keeps no model
    rng = np.random.default_rng(0)
    assert MaxQQ(h, rng=rng, planning=2).backend.rng is rng  # one generator for exploration and planning


def test_a_joint_roots_moves_are_modelled_with_their_context_and_survive_a_checkpoint(tmp_path):
    """Trash coop: Root's Pick / Put (primitive children of the joint level) are modelled with
    the other robot's subtasks in s' (their targets read joint keys); Nav's moves without one.
    Read back from the run's checkpoint: the key codec keeps the contexts."""
    cfg = deepmaxq.load_config(CONFIGS / "trash_coop.yaml", ["budget.steps=4000", "eval.every=4000",
                                                              "learner.planning=3", "logger.tensorboard=false"])
    deepmaxq.train(cfg, tmp_path / "run", progress=False)
    team = deepmaxq.load(tmp_path / "run")
    for agent in team.agents:
        b = agent.backend
        root_rows = [(e, o) for e, o in b.model.items() if e[0] == agent.h.root]
        nav_rows = [(e, o) for e, o in b.model.items() if e[0] != agent.h.root]
        assert root_rows and nav_rows
        assert {agent.nodes[agent.nodes[e[0]].slots[e[1]].target].name for e, _ in root_rows} <= {"Pick", "Put"}
        for _, outcomes in root_rows:
            for _s1, ctx, _g, _pseudo in outcomes:
                assert isinstance(ctx, tuple) and len(ctx) == 1  # the others' subtasks at depth 0
        assert all(ctx is None for _, outcomes in nav_rows for _s1, ctx, _g, _p in outcomes)
