"""Neural mode: feature encoders, replay-buffer contents, checkpoints, batched vs per-node loop."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from deepmaxq.envs.taxi.hierarchy import N_STATES, TAXI_CARDINALITIES, taxi_features, taxi_hierarchy
from deepmaxq.errors import ConfigError
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.learners.neural_maxq import NeuralConfig, NeuralMaxQ, build_neural_maxq
from deepmaxq.values.features import (
    Joint,
    KeyIndex,
    OneHot,
    Values,
    exact_one_hot,
    infer_factored,
)

SMALL = dict(hidden=(16,), batch_size=16, learning_starts=50, target_every=25, buffer_size=5000)


def make(seed=0, gamma=1.0, eps=(1.0, 0.0, 100), **cfg) -> NeuralMaxQ:
    h = taxi_hierarchy()
    return NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(**{**SMALL, **cfg}), alpha=1.0, gamma=gamma,
                      epsilon=EpsilonSchedule(*eps), rng=np.random.default_rng(seed), seed=seed)


def run_episodes(agent, episodes, first=0, actions=None, cap=200):
    env = gym.make("Taxi-v4", max_episode_steps=cap)
    steps = 0
    for ep in range(first, first + episodes):
        s, _ = env.reset(seed=ep)
        agent.reset()
        while True:
            a = agent.act(s)
            if actions is not None:
                actions.append(a)
            s, r, term, trunc, _ = env.step(a)
            agent.observe(r, s, term, trunc)
            steps += 1
            if term or trunc:
                break
    return steps


# ============================================================================ features


def test_one_hot_encoders():
    assert OneHot((3, 2))((2, 1)).tolist() == [0, 0, 1, 0, 1]
    assert OneHot(2)(True).tolist() == [0, 1]
    assert OneHot(())(()).tolist() == [1.0]  # the empty key is a constant feature
    with pytest.raises(ValueError):
        OneHot((3,))(3)
    k = KeyIndex([(0, 1), (2, 3), (0, 1)])
    assert k.dim == 2 and k((2, 3)).tolist() == [0, 1]
    with pytest.raises(KeyError):
        k((9, 9))
    ctx = Values([None, "Nav(T1)", "Pick"], n=1)
    assert ctx(("Pick",)).tolist() == [0, 0, 1] and ctx(None).tolist() == [1, 0, 0]
    assert Joint(OneHot(4), ctx)((1, ("Nav(T1)",))).tolist() == [0, 1, 0, 0, 0, 1, 0]


def test_exact_one_hot_taxi_counts_are_dietterichs():
    """One-hot of the full abstracted state: one input per abstract state of each Q node."""
    h = taxi_hierarchy()
    fm = exact_one_hot(h, range(N_STATES))
    dims = {f"{n.name}/{s.label}": fm.qnodes[(n.id, s.index)].dim for n in h.composites for s in n.slots}
    assert dims["Get/Pickup"] == 100 and dims["Put/Putdown"] == 100
    assert dims["Get/Navigate(source)"] == 4 and dims["Put/Navigate(destination)"] == 4
    assert dims["Root/Get"] == 12 and dims["Root/Put"] == 1  # Get may start where p != d: 4 x 3
    assert dims["Navigate(R)/North"] == 24  # the taxi cell, off the target (terminal there)


def test_factored_and_inferred_encoders():
    h = taxi_hierarchy()
    fm = taxi_features(h)
    get = h.by_name["Get"]
    assert fm.qnodes[(get.id, 0)].dim == 25 + 5  # QPickup: taxi cell + passenger
    assert fm.qnodes[(get.id, 1)].dim == 5  # QNavigateForGet: passenger
    inf = infer_factored(h, range(N_STATES))
    assert inf.qnodes[(get.id, 0)].dim == 25 + 4  # passengers seen where Get runs: 0..3
    assert set(TAXI_CARDINALITIES) >= {"Root/Get", "Navigate/North", "Putdown"}


# ============================================================================ replay buffers


def test_replay_contents_and_shapes():
    gamma = 0.9
    agent = make(gamma=gamma, eps=(1.0, 1.0, 1.0), learning_starts=10**9)  # random walk, never train
    steps = run_episodes(agent, 3)
    v = agent.values
    assert len(agent.leaf_buffer) == 0  # samples wait for the next gradient step ...
    agent.flush_replay()  # ... or a flush, in one write per buffer
    assert len(agent.leaf_buffer) == steps
    leaf = agent.leaf_buffer[:]
    assert leaf["start"].shape == (steps, 2) and leaf["reward"].shape == (steps,)
    assert set(leaf["reward"].tolist()) <= {-1.0, -10.0, 20.0}
    h = agent.h
    for nid, buf in agent.buffers.items():
        if len(buf) == 0:
            continue
        td = buf[:]
        n = len(buf)
        assert td["start"].shape == (n, 2) and td["start"].dtype == torch.long
        assert td["next_view_id"].shape == (n,) and td["next_view_id"].dtype == torch.long
        assert (td["task"] == agent.backend.segment[nid]).all()  # the task-id field names the segment
        views = agent.backend.view_of(td["next_view_id"])  # rows hold view ids into the view table
        assert views.shape == (n, v.W) and views.dtype == np.int32
        assert td["discount"].shape == td["terminal"].shape == td["pseudo_reward"].shape == (n,)
        # every sample belongs to a Q node of this task, and its key row is that Q node's
        qs = td["start"][:, 0].tolist()
        assert {v.qnodes[q][0] for q in qs} == {nid}
        assert all(v.q_bank.keys[r][0] == q for q, r in td["start"].tolist())
        # a child ending the task leaves no next state to bootstrap from: the zero view, id 0
        assert (td["next_view_id"][td["terminal"]] == 0).all() and not views[td["terminal"].numpy()].any()
        # a live row's view covers the task's own Q nodes
        assert all(views[k][agent.backend._qslots[nid]].any() for k in range(n) if not td["terminal"][k])
        # discounts are gamma^N for N = steps from each visited state to the child's end
        ks = np.log(td["discount"].double().numpy()) / np.log(gamma)
        assert np.allclose(ks, np.round(ks), atol=1e-4) and ks.min() >= 1 - 1e-6
        if h.nodes[nid].task == "Navigate":  # children are primitives: N = 1
            assert np.allclose(td["discount"].numpy(), gamma)
    # all-states updating: a Navigate(source) execution of N steps gave Get N samples, one
    # per visited state, with discounts gamma^1 .. gamma^N (pushed from the end backwards)
    get = agent.buffers[h.by_name["Get"].id][:]
    nav = get["start"][:, 0] == v.qidx[(h.by_name["Get"].id, 1)]
    ks = np.round(np.log(get["discount"][nav].double().numpy()) / np.log(gamma)).astype(int).tolist()
    assert len(ks) >= 2 and ks[0] == 1 and max(ks) >= 2
    assert all(k == prev + 1 or k == 1 for prev, k in zip(ks, ks[1:]))


def test_metrics_tags():
    agent = make()
    run_episodes(agent, 2)
    m = agent.metrics()
    assert m["charts/grad_steps"] > 0 and m["charts/updates_per_s"] > 0
    assert "losses/Root" in m or "losses/Get" in m
    assert any(k.startswith("losses/Navigate(") for k in m)
    assert m["charts/replay_size/primitives"] == m["charts/primitive_steps"]
    assert 0.0 <= m["charts/epsilon/Root"] <= 1.0


# ============================================================================ checkpoints


def _round_trip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def test_checkpoint_resume_equals_uninterrupted_run():
    a = make(seed=1)
    run_episodes(a, 6, cap=50)
    state = _round_trip(a.state_dict())
    b = make(seed=99)  # another seed: everything must come from the checkpoint
    b.load_state_dict(state)
    acts_a, acts_b = [], []
    run_episodes(a, 4, first=6, actions=acts_a, cap=50)
    run_episodes(b, 4, first=6, actions=acts_b, cap=50)
    assert acts_a == acts_b
    for (name, pa), pb in zip(a.values.net.named_parameters(), b.values.net.parameters()):
        assert torch.equal(pa, pb), name
    for pa, pb in zip(a.values.target.parameters(), b.values.target.parameters()):
        assert torch.equal(pa, pb)
    a.flush_replay(), b.flush_replay()
    for nid in a.buffers:
        assert len(a.buffers[nid]) == len(b.buffers[nid])
    assert torch.equal(a.leaf_buffer[:]["start"], b.leaf_buffer[:]["start"])
    assert a.grad_steps == b.grad_steps and a.decisions == b.decisions


# ============================================================================ batched vs loop


def test_batched_and_per_node_loop_compute_the_same():
    """Stacked networks in one pass vs a Python loop over per-node networks: with plain SGD
    the same samples give the same parameters (Adam differs only in its step counters)."""
    cfg = dict(optimizer="sgd", lr=0.05, dtype="float64", learning_starts=20, target_every=10)
    a, b = make(seed=2, batched=True, **cfg), make(seed=2, batched=False, **cfg)
    acts_a, acts_b = [], []
    run_episodes(a, 6, actions=acts_a, cap=50)
    run_episodes(b, 6, actions=acts_b, cap=50)
    assert acts_a == acts_b
    qa, qb = a.values.net.q, b.values.net.q
    for m in range(qa.M):
        d, o = qa.in_dims[m], qa.out_dims[m]
        lin0, lin1 = qb.members[m]
        assert torch.allclose(qa.weights[0][m, :d], lin0.weight.T, atol=1e-9)
        assert torch.allclose(qa.weights[1][m, :, :o], lin1.weight.T, atol=1e-9)


# ============================================================================ config


def test_builder_and_config_errors():
    h = taxi_hierarchy()
    common = dict(alpha=1.0, gamma=1.0, epsilon=None, rng=np.random.default_rng(0), seed=0)
    agent = build_neural_maxq(h, encoder=TAXI_CARDINALITIES, neural={"hidden": [8], "lr": 0.01}, init=0.0, **common)
    assert agent.cfg.hidden == (8,) and agent.num_values() > 0
    with pytest.raises(ConfigError, match="neural.hiden"):
        build_neural_maxq(h, encoder=TAXI_CARDINALITIES, neural={"hiden": [8]}, **common)
    with pytest.raises(ConfigError, match="encoder"):
        build_neural_maxq(h, encoder=None, neural={}, **common)
    with pytest.raises(ConfigError, match="loss"):
        build_neural_maxq(h, encoder=TAXI_CARDINALITIES, neural={"loss": "l3"}, **common)
    with pytest.raises(ConfigError, match="Navigate/North"):
        build_neural_maxq(h, encoder={k: v for k, v in TAXI_CARDINALITIES.items() if k != "Navigate/North"},
                          neural={}, **common)
