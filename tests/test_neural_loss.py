"""The neural mode's one update path: MaxQLoss, a TorchRL LossModule whose targets are the
tabular equations, applied by NeuralBackend to every batch it learns from."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from deepmaxq.envs.taxi.hierarchy import taxi_features, taxi_hierarchy
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.maxq_loss import MaxQLoss
from deepmaxq.learners.neural_maxq import NeuralBackend, NeuralConfig, NeuralMaxQ
from deepmaxq.values.features import exact_one_hot
from taxi_util import CORRIDOR_STATES, corridor_hierarchy, corridor_model, train_on_model
from test_neural_equivalence import TABULAR_EQUIVALENT


def corridor_pair(episodes: int = 30):
    """A tabular and a tabular-equivalent neural learner driven in lockstep on the corridor
    (pseudo-reward: C~ != C): their values agree (tests/test_neural_equivalence.py)."""
    h = corridor_hierarchy(pseudo=-10.0)
    eps = EpsilonSchedule(1.0, 0.1, 100)
    tab = MaxQQ(h, alpha=0.5, gamma=0.95, epsilon=eps, rng=np.random.default_rng(0))
    neu = NeuralMaxQ(h, features=exact_one_hot(h, range(CORRIDOR_STATES)), config=TABULAR_EQUIVALENT, alpha=0.5,
                     gamma=0.95, epsilon=eps, rng=np.random.default_rng(0))
    P = corridor_model(slip=0.2)
    for agent in (tab, neu):
        train_on_model(agent, P, list(range(5)), episodes, np.random.default_rng(1), cap=60)
    return h, tab, neu


def test_loss_is_a_torchrl_loss_module_over_the_value_networks():
    h = taxi_hierarchy()
    agent = NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(hidden=(8,)))
    loss = agent.backend.loss
    assert isinstance(loss, MaxQLoss) and isinstance(loss, LossModule)
    ptrs = [p.data_ptr() for p in loss.parameters()]
    assert len(set(ptrs)) == len(ptrs) and ptrs == [p.data_ptr() for p in agent.values.net.parameters()]
    out = loss(TensorDict({}, batch_size=[]))  # an empty batch: every loss present, 0
    assert {k: float(out[k]) for k in ("loss_C", "loss_Ct", "loss_V")} == {"loss_C": 0.0, "loss_Ct": 0.0, "loss_V": 0.0}
    with pytest.raises(ValueError, match="loss"):
        MaxQLoss(agent.values, loss="l3")


def test_targets_are_the_tabular_brackets():
    """value_estimate: y = g (V(a*,s') + C(i,s',a*)), y~ = g (V(a*,s') + C~(i,s',a*)) with
    a* the greedy child under C~ -- what the tabular learner bootstraps from -- and
    y = 0, y~ = g R~ where the task ended."""
    h, tab, neu = corridor_pair()
    b, v = neu.backend, neu.values
    fetch = h.by_name["Fetch"]
    g = 0.7
    rows = []
    for s1 in range(CORRIDOR_STATES):
        if fetch.terminal(s1):
            continue
        view = b._own_view(s1, (), fetch.id, 1)
        if view[b._qslots[fetch.id]].any():
            rows.append((s1, view))
    assert len(rows) >= 4
    q = v.qidx[(fetch.id, 0)]
    td = TensorDict(
        {
            "start": torch.tensor([[q, 0]] * (len(rows) + 1)),
            "discount": torch.full((len(rows) + 1,), g, dtype=v.dtype),
            "terminal": torch.tensor([False] * len(rows) + [True]),
            "pseudo_reward": torch.tensor([0.0] * len(rows) + [-10.0], dtype=v.dtype),
            "next_view": torch.from_numpy(np.stack([view for _, view in rows] + [np.zeros(v.W, dtype=np.int32)])),
        },
        batch_size=[len(rows) + 1],
    )
    b.loss.value_estimate(td)
    ct = tab.values.Ct[fetch.id]
    for k, (s1, _) in enumerate(rows):
        slot1, _, k1, v1, c1 = tab._greedy(fetch.id, s1, 1, ())
        assert float(td["target_C"][k]) == pytest.approx(g * (v1 + c1), abs=1e-6)
        assert float(td["target_Ct"][k]) == pytest.approx(g * (v1 + ct[slot1].get(k1, 0.0)), abs=1e-6)
    assert float(td["target_C"][-1]) == 0.0 and float(td["target_Ct"][-1]) == pytest.approx(g * -10.0)
    assert any(abs(float(a - c)) > 1e-3 for a, c in zip(td["target_C"], td["target_Ct"]))  # C~ != C here


def test_each_task_loss_is_the_mean_over_its_rows_given_the_weights():
    """loss_C = sum_rows w l; the backend's weights 1 / (rows of the row's task) make it the
    sum over tasks of each task's mean loss; without weights, the mean; loss_V the mean."""
    h = taxi_hierarchy()
    agent = NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(hidden=(8,), loss="mse"))
    v, loss = agent.values, agent.backend.loss
    get, put = h.by_name["Get"].id, h.by_name["Put"].id
    qs = [v.qidx[(get, 0)]] * 3 + [v.qidx[(put, 1)]]
    rows = [v.q_bank.row(q, k) for q, k in zip(qs, [(0, 0), (1, 0), (2, 1), (3,)])]
    y = torch.tensor([1.0, 2.0, -1.0, 4.0])
    base = {"start": torch.tensor(list(zip(qs, rows))), "target_C": y, "target_Ct": y,
            "discount": torch.ones(4), "terminal": torch.zeros(4, dtype=torch.bool),
            "pseudo_reward": torch.zeros(4), "next_view": torch.zeros((4, v.W), dtype=torch.int32)}
    pred = v.q_values(base["start"][:, 1], base["start"][:, 0])[:, 0].detach()
    l = 0.5 * (pred - y) ** 2
    w = torch.tensor([1 / 3, 1 / 3, 1 / 3, 1.0])
    out = loss(TensorDict(q=TensorDict({**base, "weight": w}, batch_size=[4]), batch_size=[])).detach()
    assert float(out["loss_C"]) == pytest.approx(float(l[:3].mean() + l[3]), rel=1e-6)
    assert torch.equal(out["q_row_loss"], l)
    out = loss(TensorDict(q=TensorDict(base, batch_size=[4]), batch_size=[])).detach()
    assert float(out["loss_C"]) == pytest.approx(float(l.mean()), rel=1e-6)
    p = v.pidx[h.by_name["North"].id]
    leaf = TensorDict({"start": torch.tensor([[p, v.leaf_bank.row(p, ())]] * 2), "reward": torch.tensor([-1.0, -3.0])},
                      batch_size=[2])
    V = float(v.leaf(h.by_name["North"].id, ()))
    assert float(loss(TensorDict(leaf=leaf, batch_size=[])).detach()["loss_V"]) == pytest.approx(
        0.5 * ((V + 1) ** 2 + (V + 3) ** 2) / 2, rel=1e-6)


@pytest.mark.parametrize("replay", [False, True])
def test_every_update_goes_through_the_loss(monkeypatch, replay):
    """Online (a batch of one per leaf sample and per visited state, in order) and replay
    (one batch per training step) both learn through MaxQLoss.losses (what forward computes
    too), one optimiser step each."""
    calls = []
    real = MaxQLoss.losses

    def losses(self, q_start=None, y=None, yt=None, weight=None, leaf_start=None, reward=None):
        calls.append({k: len(x) for k, x in (("q", q_start), ("leaf", leaf_start)) if x is not None})
        return real(self, q_start, y, yt, weight, leaf_start, reward)

    monkeypatch.setattr(MaxQLoss, "losses", losses)
    h = corridor_hierarchy(pseudo=-10.0)
    cfg = TABULAR_EQUIVALENT if not replay else NeuralConfig(hidden=(4,), batch_size=8, learning_starts=20)
    agent = NeuralMaxQ(h, features=exact_one_hot(h, range(CORRIDOR_STATES)), config=cfg, alpha=0.5, gamma=0.95,
                       epsilon=EpsilonSchedule(1.0, 0.1, 100), rng=np.random.default_rng(0))
    stepped = []
    monkeypatch.setattr(agent.backend.optimizer, "step", lambda *a, **k: stepped.append(1))
    steps = train_on_model(agent, corridor_model(slip=0.2), list(range(5)), 10, np.random.default_rng(1), cap=60)
    assert len(calls) == len(stepped) > 0
    if replay:
        assert len(calls) == agent.grad_steps == steps - 19
        assert all(c.get("leaf") == 8 and c.get("q", 8) % 8 == 0 for c in calls)
    else:
        assert all(sum(c.values()) == 1 for c in calls)  # batches of one
        assert sum(c.get("leaf", 0) for c in calls) == steps
    assert any("losses/Fetch" == k for k in agent.metrics())


def test_neural_backend_is_a_value_backend_for_any_maxqq():
    """NeuralMaxQ is MaxQQ with a NeuralBackend (and its default all_goals=False): built by hand, the same learner."""
    h = taxi_hierarchy()
    cfg = NeuralConfig(hidden=(8,), batch_size=8, learning_starts=30)
    a = NeuralMaxQ(h, features=taxi_features(h), config=cfg, alpha=1.0, epsilon=EpsilonSchedule(1.0, 0.1, 50),
                   rng=np.random.default_rng(2), seed=5)
    b = MaxQQ(h, epsilon=EpsilonSchedule(1.0, 0.1, 50), rng=np.random.default_rng(2), all_goals=False,
              backend=NeuralBackend(h, taxi_features(h), cfg, alpha=1.0, seed=5))
    from taxi_util import train_on_gym

    assert train_on_gym(a, 300, seed=0) == train_on_gym(b, 300, seed=0)
    for pa, pb in zip(a.values.net.parameters(), b.values.net.parameters()):
        assert torch.equal(pa, pb)
    assert a.metrics().keys() >= b.metrics().keys()
