"""The neural learner's fast paths compute what the plain ones do: numpy acting makes the
torch graph evaluation's choices, the per-view target cache gives the per-row targets,
the segmented replay buffer holds and draws what per-task buffers would; plus the device
option, the learner's scoped thread setting, bounded memos and the benchmark's smoke run."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from deepmaxq.envs.taxi.hierarchy import N_STATES, taxi_features, taxi_hierarchy
from deepmaxq.errors import ConfigError
from deepmaxq.learners import neural_maxq
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.learners.neural_config import resolve_device
from deepmaxq.learners.neural_maxq import BoundedDict, NeuralConfig, NeuralMaxQ, SegmentWriter, StratifiedSampler
from deepmaxq.values.features import exact_one_hot
from script_util import load_script
from state_util import state_diff
from taxi_util import CORRIDOR_STATES, corridor_hierarchy, corridor_model, train_on_gym, train_on_model

SMALL = dict(hidden=(16,), batch_size=16, learning_starts=50, target_every=25, buffer_size=5000)


def taxi(seed=0, **cfg) -> NeuralMaxQ:
    h = taxi_hierarchy()
    return NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(**{**SMALL, **cfg}), alpha=1.0, gamma=1.0,
                      epsilon=EpsilonSchedule(1.0, 0.05, 100), rng=np.random.default_rng(seed), seed=seed)


def corridor(**cfg) -> NeuralMaxQ:
    h = corridor_hierarchy(pseudo=-10.0)
    agent = NeuralMaxQ(h, features=exact_one_hot(h, range(CORRIDOR_STATES)), config=NeuralConfig(**{**SMALL, **cfg}),
                       alpha=0.5, gamma=0.95, epsilon=EpsilonSchedule(1.0, 0.1, 100), rng=np.random.default_rng(0))
    train_on_model(agent, corridor_model(slip=0.2), list(range(5)), 40, np.random.default_rng(1), cap=60)
    return agent


def all_views(agent, states) -> list[np.ndarray]:
    root = agent.h.root
    return [agent.backend._own_view(s, (), root, 0) for s in states if not agent.h.nodes[root].terminal(s)]


# ============================================================================ acting


@pytest.mark.parametrize("make", ["taxi", "corridor"])
def test_numpy_acting_makes_the_torch_choices(make):
    """evaluate_one (numpy, one view) vs evaluate (torch, batched): the same greedy child
    at every composite of every state's view, the same values to float precision; trained
    networks with a hidden layer (Taxi) and C~ != C (the corridor's pseudo-reward)."""
    if make == "taxi":
        agent = taxi(hidden=(64,))
        train_on_gym(agent, 2000, seed=0)
        states = range(N_STATES)
    else:
        agent = corridor(hidden=(8,))
        states = range(CORRIDOR_STATES)
    v = agent.values
    views = all_views(agent, states)
    assert len(views) > 5 and agent.grad_steps > 100
    with torch.no_grad():
        ev = v.evaluate(torch.from_numpy(np.stack(views)), best=True)
    composites = [n.id for n in agent.h.composites]
    for k, view in enumerate(views):
        V, CC, best = v.evaluate_one(view)
        assert best[composites].tolist() == ev["best"][k, composites].tolist()
        np.testing.assert_allclose(V, ev["V"][k].numpy(), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(CC, ev["CC"][k].numpy(), rtol=1e-5, atol=1e-5)
        for nid in composites:  # the subgraph a task reaches, evaluated alone: the same choice and values
            Vn, _, bn = v.evaluate_one(view, node=nid)
            sub = sorted(v.reach(nid))
            assert bn[sub].tolist() == best[sub].tolist() and np.array_equal(Vn[sub], V[sub])


def test_pad_rows_stay_zero_and_one_hot_banks_carry_no_values():
    """Unused sparse slots point at each member's pad row of W_0, which no step moves; a
    one-hot key bank gathers no values (the first layer is a plain sum of weight rows)."""
    agent = taxi(hidden=(16,))
    train_on_gym(agent, 400, seed=0)
    v = agent.values
    assert v.q_bank.binary and v.q_bank.gather(torch.tensor([1, 2]))[1] is None
    assert (v.q_bank.np_idx[1 : len(v.q_bank)] == v.net.q.in_dim).any()  # 1-component keys pad a slot
    for ens in (v.net.q, v.net.leaf):
        assert ens.weights[0][:, ens.in_dim].abs().sum() == 0
        assert agent.backend.optimizer.state[ens.weights[0]]["exp_avg"][:, ens.in_dim].abs().sum() == 0


def test_greedy_policy_follows_the_parameters():
    """The per-state evaluation cache is dropped at every parameter change: the greedy reads
    after a gradient step are those of a fresh evaluation."""
    agent = taxi()
    train_on_gym(agent, 400, seed=1)
    b = agent.backend
    s = next(s for s in range(N_STATES) if not agent.h.nodes[agent.h.root].terminal(s))
    before = b.evaluate(agent.h.root, s, 0, ())
    with torch.no_grad():
        for p in agent.values.net.parameters():
            p.add_(0.5)
    b.version += 1  # what every optimiser step does
    after = b.evaluate(agent.h.root, s, 0, ())
    V, _, _ = agent.values.evaluate_one(b._own_view(s, (), agent.h.root, 0))
    assert after != before and after == pytest.approx(float(V[agent.h.root]))


# ============================================================================ targets


def per_row_targets(agent, q: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
    """The targets of replay rows with each row's view evaluated on its own (the plain way)."""
    b = agent.backend
    rows = TensorDict({k: q[k] for k in ("start", "discount", "terminal", "pseudo_reward")}, batch_size=q.batch_size)
    rows.set("next_view", torch.from_numpy(b.view_of(q["next_view_id"])))
    b.loss.value_estimate(rows)
    return rows["target_C"], rows["target_Ct"]


@pytest.mark.parametrize("target_every", [25, 0])
def test_target_cache_gives_the_per_row_targets(target_every):
    """The cache (each distinct view once per target update; without target networks, once
    per read) and evaluating every row's view give the same targets, before and after a
    target update."""
    agent = corridor(target_every=target_every)
    b = agent.backend
    rows = TensorDict({k: v for k, v in b.buffers[agent.h.by_name["Fetch"].id][:].items()}, batch_size=[])
    n = len(b.buffers[agent.h.by_name["Fetch"].id])
    q = TensorDict({k: rows[k] for k in ("start", "discount", "terminal", "pseudo_reward", "next_view_id")},
                   batch_size=[n])
    assert n > 20 and len(set(q["next_view_id"].tolist())) > 3
    for _ in range(2):
        want_c, want_ct = per_row_targets(agent, q)
        got = b.loss.value_estimate(q.clone())
        torch.testing.assert_close(got["target_C"], want_c, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(got["target_Ct"], want_ct, rtol=1e-6, atol=1e-6)
        with torch.no_grad():
            for p in agent.values.net.parameters():
                p.mul_(1.5).add_(0.1)
        agent.values.update_target()  # the cache must follow (a no-op without target networks)


def test_view_compaction_keeps_rows_and_targets(monkeypatch):
    """Compacting the view table renumbers the views the buffer still holds and drops the
    rest: every row decodes to the same view, and its target is unchanged."""
    agent = taxi()
    train_on_gym(agent, 1500, seed=2)
    b = agent.backend
    b.flush_replay()
    nid = agent.h.by_name["Get"].id
    before = b.buffers[nid][:]
    views_before = b.view_of(before["next_view_id"])
    q = TensorDict({k: before[k] for k in ("start", "discount", "terminal", "pseudo_reward", "next_view_id")},
                   batch_size=before.batch_size)
    y_before = b.loss.value_estimate(q.clone())["target_C"]
    # drop most rows' views: overwrite every segment but Get's with copies of its first row
    n_views = len(b.views)
    for k, seg in enumerate(b.writer.count):
        if k != b.segment[nid] and seg:
            off = b.writer.offsets[k]
            b._cols["next_view_id"][off : off + seg] = 0
    b._compact_views()
    assert len(b.views) < n_views
    after = b.buffers[nid][:]
    assert np.array_equal(b.view_of(after["next_view_id"]), views_before)
    q.set("next_view_id", after["next_view_id"])
    torch.testing.assert_close(b.loss.value_estimate(q.clone())["target_C"], y_before, rtol=0, atol=0)


def _decoded(b) -> tuple[list, list]:
    """Every replay row's key and every view's keys, decoded (row numbers left out)."""
    v, Q = b.values, b.values.Q
    off = b.writer.offsets[b.leaf_segment]
    start = b._cols["start"].numpy()
    rows = [(q, v.q_bank.keys[r] if i < off else v.leaf_bank.keys[r]) for i, (q, r) in enumerate(start)]
    views = [([v.q_bank.keys[r] for r in w[:Q]], list(w[Q : 2 * Q]), [v.leaf_bank.keys[r] for r in w[2 * Q :]])
             for w in b.views.rows()]
    return rows, views


def test_key_compaction_drops_what_only_acting_met_and_keeps_the_rest():
    """The key banks hold the keys the replay rows and their views refer to, not every key a
    run meets: the keys an evaluation interns go at the next compaction (the AGV memory
    growth, docs/results.md). What is kept decodes to the same keys; targets and greedy
    values are unchanged."""
    agent = taxi(buffer_size=40)  # small rings: most keys seen in training fall out too
    train_on_gym(agent, 400, seed=2)
    b, v, root = agent.backend, agent.values, agent.h.root
    b.flush_replay()
    states = [s for s in range(N_STATES) if not agent.h.nodes[root].terminal(s)]
    greedy = [b.evaluate(root, s, 0, ()) for s in states]  # interns every state's keys
    grown = len(v.q_bank), len(v.leaf_bank)
    b._compact_views()  # the first thing a key compaction does (it drops views, not keys)
    rows, views = _decoded(b)
    nid = agent.h.by_name["Get"].id
    seg = b.buffers[nid][:]
    q = TensorDict({k: seg[k] for k in ("start", "discount", "terminal", "pseudo_reward", "next_view_id")},
                   batch_size=seg.batch_size)
    y_before = b.loss.value_estimate(q.clone())["target_C"]
    b._compact_keys()
    assert len(v.q_bank) < grown[0] and len(v.leaf_bank) <= grown[1]
    off, Q = b.writer.offsets[b.leaf_segment], v.Q
    start, table = b._cols["start"].numpy(), b.views.rows()
    live_q = set(start[:off, 1]) | set(table[:, :Q].ravel()) | {0}
    live_leaf = set(start[off:, 1]) | set(table[:, 2 * Q :].ravel()) | {0}
    assert live_q == set(range(len(v.q_bank))) and live_leaf == set(range(len(v.leaf_bank)))
    assert _decoded(b) == (rows, views)
    assert len(b.views.ids) == len(b.views)
    q.set("start", b.buffers[nid][:]["start"])
    torch.testing.assert_close(b.loss.value_estimate(q.clone())["target_C"], y_before, rtol=0, atol=0)
    assert [b.evaluate(root, s, 0, ()) for s in states] == greedy


def test_resume_is_exact_across_view_compactions(monkeypatch):
    """A checkpoint between compactions of the view table and the key banks (forced often
    here) resumes to the very run never stopped: same actions, parameters, replay rows, view
    table and keys."""
    import io

    monkeypatch.setattr(neural_maxq, "VIEWS_COMPACT_AT", 20)
    monkeypatch.setattr(neural_maxq, "VIEWS_GROWTH", 1.02)
    monkeypatch.setattr(neural_maxq, "KEYS_COMPACT_AT", 40)
    compactions, key_compactions = [], []
    real = neural_maxq.NeuralBackend._compact_views
    monkeypatch.setattr(neural_maxq.NeuralBackend, "_compact_views", lambda self: (compactions.append(self), real(self)))
    real_keys = neural_maxq.NeuralBackend._compact_keys
    monkeypatch.setattr(neural_maxq.NeuralBackend, "_compact_keys",
                        lambda self: (key_compactions.append(self), real_keys(self)))
    a = taxi(seed=3, buffer_size=300)  # small rings: views fall out of the buffer and get dropped
    train_on_gym(a, 900, seed=3)
    before, keys_before = len(compactions), len(key_compactions)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = taxi(seed=77, buffer_size=300)
    b.load_state_dict(torch.load(buf, weights_only=True))
    b.set_episode_state(a.episode_state())
    env_a, env_b = (__import__("gymnasium").make("Taxi-v4") for _ in range(2))
    steps = []
    for agent, env in ((a, env_a), (b, env_b)):
        s, _ = env.reset(seed=5)
        agent.reset()
        acts = []
        for _ in range(700):
            act = agent.act(s)
            acts.append(act)
            s, r, term, trunc, _ = env.step(act)
            agent.observe(r, s, term, trunc)
            if term or trunc:
                s, _ = env.reset()
                agent.reset()
        steps.append(acts)
    assert steps[0] == steps[1]
    after_a = sum(x is a.backend for x in compactions[before:])
    assert before > 0 and after_a > 0 and sum(x is b.backend for x in compactions) == after_a
    keys_a = sum(x is a.backend for x in key_compactions[keys_before:])
    assert keys_before > 0 and keys_a > 0 and sum(x is b.backend for x in key_compactions) == keys_a
    for pa, pb in zip(a.values.net.parameters(), b.values.net.parameters()):
        assert torch.equal(pa, pb)
    sa, sb = a.state_dict(), b.state_dict()
    assert torch.equal(sa["views"], sb["views"])
    assert a.values.q_bank.keys == b.values.q_bank.keys and a.values.leaf_bank.keys == b.values.leaf_bank.keys
    for k, col in a.backend._cols.items():
        assert torch.equal(col, b.backend._cols[k]), k
    assert sa["replay"]["_writer"] == sb["replay"]["_writer"]


# ============================================================================ replay


def test_segment_writer_rings_and_stratified_draws():
    """Each segment is a ring of its own (a write larger than the ring keeps its last rows);
    a draw takes the same number of rows from every non-empty segment, inside its filled part."""
    w = SegmentWriter([4, 3, 5])
    index, keep = w.place([0, 0, 2, 1, 1, 1, 1, 1])  # segment 1 (3 rows) gets 5: the last 3 stay
    assert keep == [0, 1, 2, 5, 6, 7] and index == [0, 1, 7, 4 + 2, 4 + 0, 4 + 1]
    assert w.count == [2, 3, 1] and w.cursor == [2, 2, 1]
    sampler = StratifiedSampler(w, torch.Generator().manual_seed(0))
    idx, _ = sampler.sample(None, 3 * 1000)
    parts = idx.view(3, 1000)
    assert set(parts[0].tolist()) == {0, 1} and set(parts[1].tolist()) == {4, 5, 6} and set(parts[2].tolist()) == {7}
    u = torch.rand((3, 1000), generator=torch.Generator().manual_seed(0), dtype=torch.float64)  # the same draw
    count, offset = torch.tensor([[2], [3], [1]]), torch.tensor([[0], [4], [7]])
    assert torch.equal(idx, (u * count).long().clamp_max_(count - 1).add_(offset).view(-1))  # the device formula
    with pytest.raises(RuntimeError, match="split"):
        sampler.sample(None, 1000)


def test_replay_batch_is_batch_size_rows_of_each_task_and_the_primitives(monkeypatch):
    calls = []
    agent = taxi()
    real = agent.backend.loss.losses

    def losses(q_start=None, y=None, yt=None, weight=None, leaf_start=None, reward=None):
        calls.append({k: x[:, 0].tolist() for k, x in (("q", q_start), ("leaf", leaf_start)) if x is not None})
        return real(q_start, y, yt, weight, leaf_start, reward)

    monkeypatch.setattr(agent.backend.loss, "losses", losses)
    train_on_gym(agent, 300, seed=0)
    v, bs = agent.values, agent.cfg.batch_size
    last = calls[-1]
    assert len(last["leaf"]) == bs
    tasks = [v.qnodes[q][0] for q in last["q"]]
    ready = [nid for nid, seg in agent.buffers.items() if len(seg)]
    assert [tasks[k] for k in range(0, len(tasks), bs)] == ready  # segment order, batch_size each
    assert all(tasks[k] == tasks[k - k % bs] for k in range(len(tasks)))


# ============================================================================ device, threads, memos


def test_device_auto_is_cpu_without_cuda_and_cuda_needs_one():
    cfg = NeuralConfig(device="auto")
    if torch.cuda.is_available():
        assert resolve_device("auto") == "cuda"
    else:
        assert resolve_device("auto") == "cpu"
        with pytest.raises(ConfigError, match="no CUDA device"):
            taxi(device="cuda")
    assert NeuralConfig().device == "cpu"
    agent = taxi(device="auto")
    assert agent.backend.device.type == resolve_device(cfg.device)
    with pytest.raises(ConfigError, match="device"):
        NeuralConfig(device="tpu").validate()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_taxi_config_on_cuda():
    """configs/taxi_maxq_neural.yaml's learner with device=cuda: every tensor of the learner on
    the GPU, training and greedy acting work, and a checkpoint resumes there."""
    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import build_agent
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parent.parent / "configs" / "taxi_maxq_neural.yaml", ["neural.device=cuda"])
    agent = build_agent(cfg, np.random.default_rng(0))
    train_on_gym(agent, 1200, seed=0)
    b = agent.backend
    assert agent.grad_steps > 500
    assert all(p.is_cuda for p in agent.values.net.parameters()) and all(p.is_cuda for p in agent.values.target.parameters())
    assert all(t.is_cuda for t in b._cols.values()) and b.targets.V.is_cuda and b.views.tensor().is_cuda
    assert agent.values.q_bank.idx.is_cuda
    state = agent.state_dict()
    other = build_agent(cfg, np.random.default_rng(1))
    other.load_state_dict(state)
    agent.training = other.training = False
    for s in range(0, N_STATES, 11):
        agent.reset(), other.reset()
        assert agent.act(s) == other.act(s)


def test_building_and_training_leave_the_process_threads_alone(monkeypatch):
    """num_threads applies inside the learner's own torch work, not to the process."""
    before = torch.get_num_threads()
    want = 2 if before != 2 else 1
    torch.set_num_threads(want)
    try:
        agent = taxi(num_threads=3)
        assert torch.get_num_threads() == want
        seen = []
        real = agent.backend.optimizer.step
        monkeypatch.setattr(agent.backend.optimizer, "step", lambda *a, **k: (seen.append(torch.get_num_threads()), real())[1])
        train_on_gym(agent, 120, seed=0)
        assert seen and set(seen) == {3} and torch.get_num_threads() == want
    finally:
        torch.set_num_threads(before)


def test_memos_are_bounded(monkeypatch):
    d = BoundedDict(3)
    for k in range(7):
        d[k] = k
    assert len(d) <= 3 and d[6] == 6
    monkeypatch.setattr(neural_maxq, "MEMO_LIMIT", 50)
    agent = taxi()
    assert all(isinstance(c, BoundedDict) for c in agent.keys._cache)
    train_on_gym(agent, 600, seed=0)
    b = agent.backend
    for s in range(N_STATES):  # greedy reads with no training between them (an evaluation): one version
        if not agent.h.nodes[agent.h.root].terminal(s):
            b.evaluate(agent.h.root, s, 0, ())
    for memo in (b._views, b._view_ids, b._ev_cache, *agent.keys._cache):
        assert len(memo) <= 50


def test_memos_are_caches_a_tiny_bound_learns_the_same(monkeypatch):
    """A memo that empties itself every 50 entries changes no choice and no parameter."""
    ref = taxi()
    traj = train_on_gym(ref, 900, seed=0)
    monkeypatch.setattr(neural_maxq, "MEMO_LIMIT", 50)
    small = taxi()
    assert train_on_gym(small, 900, seed=0) == traj
    assert state_diff(ref.backend.values.state_dict(), small.backend.values.state_dict()) is None


def test_updates_per_s_counts_optimiser_updates():
    agent = taxi()
    train_on_gym(agent, 300, seed=0)
    b = agent.backend
    assert b.updates == b.grad_steps == 300 - SMALL["learning_starts"] + 1
    m = agent.metrics()
    assert m["charts/updates_per_s"] == pytest.approx(b.updates / b.train_time)
    h = corridor_hierarchy(pseudo=-10.0)
    online = NeuralMaxQ(h, features=exact_one_hot(h, range(CORRIDOR_STATES)),
                        config=NeuralConfig(replay=False, target_every=0, hidden=()), alpha=0.5,
                        epsilon=EpsilonSchedule(1.0, 0.1, 100), rng=np.random.default_rng(0))
    steps = train_on_model(online, corridor_model(slip=0.2), list(range(5)), 5, np.random.default_rng(1), cap=60)
    assert online.backend.updates >= steps and online.metrics()["charts/updates_per_s"] > 0  # online updates count


# ============================================================================ benchmark


def test_bench_neural_quick_runs(capsys):
    load_script("bench_neural").main(["--quick"])
    out = capsys.readouterr().out
    for line in ("deepmaxq neural MAXQ", "plain DQN", "TorchRL DQN", "replay I/O per env step"):
        assert line in out


@pytest.mark.slow
def test_compiled_loss_matches_eager():
    """neural.compile: the compiled differentiable part gives the eager losses and gradients."""
    agent = taxi()
    train_on_gym(agent, 300, seed=0)
    b = agent.backend
    eager = b.loss
    compiled = NeuralMaxQ(agent.h, features=taxi_features(agent.h), config=NeuralConfig(**{**SMALL, "compile": True}),
                          alpha=1.0).backend.loss
    compiled.values = eager.values  # the same networks and banks
    compiled.targets = eager.targets
    idx, _ = b.replay.sampler.sample(None, 16 * len(b.replay.sampler.ready()))
    nq = len(idx) - 16
    cols = b._cols
    q = TensorDict({k: cols[k][idx[:nq]] for k in ("start", "discount", "terminal", "pseudo_reward", "next_view_id")},
                   batch_size=[nq])
    lf = TensorDict({k: cols[k][idx[nq:]] for k in ("start", "reward")}, batch_size=[16])
    grads = []
    for loss in (eager, compiled):
        out = loss(TensorDict(q=q.clone(), leaf=lf.clone(), batch_size=[]))
        agent.values.net.zero_grad(set_to_none=True)
        (out["loss_C"] + out["loss_Ct"] + out["loss_V"]).backward()
        grads.append([p.grad.clone() for p in agent.values.net.parameters()])
    for ge, gc in zip(*grads):
        torch.testing.assert_close(gc, ge, rtol=1e-5, atol=1e-6)


def test_lean_adam_is_fused_adam():
    """LeanAdam's own step is torch's fused Adam step: the same parameters, bit for bit,
    through steps with and without gradients, a learning-rate change and a reload."""
    from deepmaxq.learners.neural_maxq import LeanAdam

    g = torch.Generator().manual_seed(0)
    init = [torch.randn(5, 3, generator=g), torch.randn(4, generator=g)]
    a = [torch.nn.Parameter(t.clone()) for t in init]
    b = [torch.nn.Parameter(t.clone()) for t in init]
    ref, lean = torch.optim.Adam(a, lr=0.01, fused=True), LeanAdam(b, lr=0.01)
    for k in range(12):
        grads = [torch.randn(t.shape, generator=g) for t in init]
        for ps in (a, b):
            for p, gr in zip(ps, grads):
                p.grad = None if (k == 0 and p is ps[1]) else gr.clone()
        if k == 5:
            for opt in (ref, lean):
                opt.param_groups[0]["lr"] = 0.003
        if k == 8:
            lean.load_state_dict(lean.state_dict())
        ref.step(), lean.step()
        for p, q in zip(a, b):
            assert torch.equal(p, q), k
    assert lean._fast is not None
    with pytest.raises(NotImplementedError, match="hooks"):
        lean.register_step_pre_hook(lambda *a: None)


def test_host_tanh_is_torch_tanh_to_an_ulp_with_its_gradient():
    """The eager CPU tanh (numpy's kernel) agrees with torch.tanh to float32 rounding, and its
    gradient is g (1 - tanh^2) at its own output."""
    from deepmaxq.values.neural import _tanh

    x = (torch.randn(300, 64, generator=torch.Generator().manual_seed(0)) * 2).requires_grad_()
    y = _tanh(x)
    torch.testing.assert_close(y, torch.tanh(x), rtol=0, atol=2e-7)
    g = torch.randn(300, 64)
    (gx,) = torch.autograd.grad(y, x, g)
    torch.testing.assert_close(gx, g * (1 - y.detach() ** 2), rtol=1e-6, atol=1e-7)


@pytest.mark.slow
def test_bench_neural_against_a_checkout_runs(capsys):
    """--against: worker processes train each config from a checkout (here this one twice)."""
    from pathlib import Path

    load_script("bench_neural").main(["--quick", "--only-teams", "--against", str(Path(__file__).resolve().parent.parent)])
    out = capsys.readouterr().out
    for config in ("taxi_maxq_neural.yaml", "trash_coop_neural.yaml", "agv_coop_neural.yaml"):
        assert config in out


def test_measure_rss_step_cost_is_training_time_per_step_of_an_interval():
    """measure_rss's per-step cost: an interval's budget units over its training rate, per
    primitive step it took."""
    mod = load_script("measure_rss")
    rows = [{"sim_time": 100.0, "charts/steps_per_s": 50.0, "charts/primitive_steps/agent0": 400.0},
            {"sim_time": 200.0, "charts/steps_per_s": 25.0, "charts/primitive_steps/agent0": 600.0}]
    assert mod.step_cost(rows, "sim_time") == {"us_per_step_first_10pct": 5000.0, "us_per_step_last_10pct": 20000.0,
                                               "us_per_step_by_interval": [5000.0, 20000.0]}
    assert mod.step_cost(rows[:1], "sim_time") == {}
