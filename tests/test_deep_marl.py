"""Deep flat MARL baselines on AGV (envs/agv/deep_marl.py) and the TorchRL face."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.envs.utils import check_env_specs
from torchrl.modules import EGreedyModule

from deepmaxq.envs.agv.deep_marl import (
    AgentTransitions,
    DeepMARLConfig,
    evaluate,
    group_policy,
    make_loss,
    train,
)
from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.rules import evaluate_rule, select
from deepmaxq.envs.agv.torchrl_face import SUBTASK_WAIT, AGVTorchRLEnv
from deepmaxq.errors import EnvError

torch.set_num_threads(1)


@pytest.mark.parametrize("actions", ["primitive", "subtask"])
def test_face_passes_check_env_specs(actions):
    env = AGVTorchRLEnv(AGVConfig(), actions, horizon=50.0, seed=3)
    check_env_specs(env, seed=3)


def test_face_rejects_illegal_action_and_own_reward():
    env = AGVTorchRLEnv(AGVConfig(n_agvs=2), "subtask", seed=0)
    td = env.reset()
    # At time 0 nothing has arrived, so Wait is every AGV's only action and no epoch: the first
    # epoch is the first AGV with a choice, once a part is in the warehouse.
    legal = td["agents", "action_mask"][td["agents", "acting"]][0]
    assert float(td["time"]) > 0 and legal[SUBTASK_WAIT] and legal.sum() > 1
    illegal = int((~legal).nonzero()[0])
    td["agents", "action"] = torch.full((2,), illegal, dtype=torch.int64)
    with pytest.raises(EnvError, match="illegal"):
        env.step(td)
    with pytest.raises(EnvError, match="team"):
        AGVTorchRLEnv(AGVConfig(n_agvs=2, reward="own"))


def _fcfs_policy(env):
    """The FCFS rule's choice at every epoch, as a TensorDict policy over the subtask face."""
    L, cap = env.sim.layout, env.config.buffer_capacity

    def policy(td):
        j = int(td["agents", "acting"].float().argmax())
        p = select(0, env.sim, cap, env.sim.location(j), env.executor.claims, L.dist, L.LD, L.pick)
        a = td["agents", "action_mask"].float().argmax(-1)  # busy AGVs: their ongoing action
        a[j] = SUBTASK_WAIT if p < 0 else p
        td["agents", "action"] = a
        return td

    return policy


def test_subtask_face_runs_the_rules_navigation_exactly():
    """Choosing FCFS's subtask at every epoch gives FCFS's own run: same deliveries, to the unit;
    every epoch offers a choice."""
    cfg = AGVConfig()
    env = AGVTorchRLEnv(cfg, "subtask", horizon=400.0, seed=11)
    deliveries = []  # the simulated time of every delivery, read off the simulator as it steps
    sim_step = env.sim.step

    def logging_step(actions):
        before = env.sim.delivered
        out = sim_step(actions)
        deliveries.extend([env.sim.time] * (env.sim.delivered - before))
        return out

    env.sim.step = logging_step
    td = env.rollout(10**6, _fcfs_policy(env), break_when_any_done=True)
    ref = evaluate_rule(cfg, "fcfs", 400.0, 11)
    assert env.sim.delivered == ref["delivered"] > 30
    # An epoch is a choice: Waits with nothing else legal ran without one (FCFS waits there too).
    assert (td["agents", "action_mask"][td["agents", "acting"]].sum(-1) > 1).all()
    # Every epoch's reward is its deliveries discounted to the epoch start: with beta = 0 they add up.
    env0 = AGVTorchRLEnv(AGVConfig(beta=0.0), "subtask", horizon=400.0, seed=11)
    td0 = env0.rollout(10**6, _fcfs_policy(env0), break_when_any_done=True)
    assert td0["next", "reward"].sum().item() == env0.sim.delivered == ref["delivered"]
    # With beta > 0: sum over epochs of exp(-beta t_start) * reward = sum over deliveries of exp(-beta t_d).
    t_start = td["time"][:, 0].double()
    disc_total = (torch.exp(-cfg.beta * t_start) * td["next", "reward"][:, 0].double()).sum().item()
    assert len(deliveries) == env.sim.delivered
    assert disc_total == pytest.approx(sum(math.exp(-cfg.beta * t) for t in deliveries), rel=1e-5)


def _linear_net(env, seed=0):
    """Q(e_i) = W[:, i] for one-hot inputs e_i: hand-computable values."""
    net = nn.Linear(env.encoder.size, env.n_act, bias=False)
    with torch.no_grad():
        net.weight.copy_(torch.randn(env.n_act, env.encoder.size, generator=torch.Generator().manual_seed(seed)))
    return net


def _onehot(n, i):
    x = torch.zeros(n)
    x[i] = 1.0
    return x


def test_iql_dqn_target_is_r_plus_gamma_pow_tau_times_masked_max():
    env = AGVTorchRLEnv(AGVConfig(), "subtask", seed=0)
    net = _linear_net(env)
    gamma = math.exp(-0.01)
    loss = make_loss("iql", net, env, gamma)
    F, A = env.encoder.size, env.n_act
    W = net.weight.detach()
    taus = [0.0, 0.5, 3.0, 40.0]
    rewards = [1.0, 0.0, 0.3, 2.0]
    actions = [0, 4, 8, 2]
    obs = torch.stack([_onehot(F, i) for i in range(4)])
    nobs = torch.stack([_onehot(F, 10 + i) for i in range(4)])
    nmask = torch.ones(4, A, dtype=torch.bool)
    for b in range(4):  # forbid the best next action: the target must use the best *legal* one
        nmask[b, int(W[:, 10 + b].argmax())] = False
    batch = TensorDict(
        {
            "observation": obs,
            "action_mask": torch.ones(4, A, dtype=torch.bool),
            "action": torch.tensor(actions),
            "next": {
                "observation": nobs,
                "action_mask": nmask,
                "reward": torch.tensor(rewards).unsqueeze(-1),
                "tau": torch.tensor(taus).unsqueeze(-1),
                "done": torch.zeros(4, 1, dtype=torch.bool),
                "terminated": torch.zeros(4, 1, dtype=torch.bool),
            },
        },
        batch_size=[4],
    )
    target = torch.tensor(
        [rewards[b] + gamma ** taus[b] * W[:, 10 + b][nmask[b]].max().item() for b in range(4)]
    )
    pred = torch.tensor([W[actions[b], b].item() for b in range(4)])
    got = loss(batch)["loss"].item()
    assert got == pytest.approx(((pred - target) ** 2).mean().item(), rel=1e-5)
    # Discounting by gamma (tau = 1 everywhere) would give a different loss: tau is really used.
    wrong = torch.tensor([rewards[b] + gamma * W[:, 10 + b][nmask[b]].max().item() for b in range(4)])
    assert abs(got - ((pred - wrong) ** 2).mean().item()) > 1e-3


def test_vdn_target_sums_agents_with_busy_ones_on_their_ongoing_action():
    env = AGVTorchRLEnv(AGVConfig(n_agvs=3), "subtask", seed=0)
    net = _linear_net(env, seed=1)
    gamma = math.exp(-0.01)
    loss = make_loss("vdn", net, env, gamma)
    F, A, n = env.encoder.size, env.n_act, 3
    W = net.weight.detach()
    obs = torch.stack([_onehot(F, j) for j in range(n)]).unsqueeze(0)
    nobs = torch.stack([_onehot(F, 20 + j) for j in range(n)]).unsqueeze(0)
    nmask = torch.zeros(1, n, A, dtype=torch.bool)
    nmask[0, 0] = True  # agent 0 decides next: any action
    nmask[0, 0, int(W[:, 20].argmax())] = False  # ...but its best one is illegal
    nmask[0, 1, 4] = True  # agents 1, 2 are busy on DA1 and Wait
    nmask[0, 2, SUBTASK_WAIT] = True
    act = torch.tensor([[3, 4, SUBTASK_WAIT]])
    r, tau = 0.7, 6.5
    batch = TensorDict(
        {
            "agents": TensorDict({"observation": obs, "action_mask": torch.ones(1, n, A, dtype=torch.bool), "action": act}, [1, n]),
            "next": {
                "agents": TensorDict({"observation": nobs, "action_mask": nmask}, [1, n]),
                "reward": torch.tensor([[r]]),
                "tau": torch.tensor([[tau]]),
                "done": torch.zeros(1, 1, dtype=torch.bool),
                "terminated": torch.zeros(1, 1, dtype=torch.bool),
            },
        },
        batch_size=[1],
    )
    q_tot = sum(W[act[0, j], j].item() for j in range(n))
    next_tot = W[:, 20][nmask[0, 0]].max().item() + W[4, 21].item() + W[SUBTASK_WAIT, 22].item()
    target = r + gamma**tau * next_tot
    assert loss(batch)["loss"].item() == pytest.approx((q_tot - target) ** 2, rel=1e-5)


def test_qmix_target_is_the_monotonic_state_mix_of_the_same_agent_values():
    """QMIX: Q_tot = QMixer(Q_j(h_j, a_j), state) and the target r + gamma^tau QMixer(masked max Q_j', state'),
    with the mixer (TorchRL's) reading the face's global state; increasing in every Q_j."""
    env = AGVTorchRLEnv(AGVConfig(n_agvs=3), "subtask", seed=0)
    torch.manual_seed(0)
    net = _linear_net(env, seed=1)
    gamma = math.exp(-0.01)
    loss = make_loss("qmix", net, env, gamma, mixing_embed_dim=8)
    F, A, n, S = env.encoder.size, env.n_act, 3, env.state_size
    W = net.weight.detach()
    obs = torch.stack([_onehot(F, j) for j in range(n)]).unsqueeze(0)
    nobs = torch.stack([_onehot(F, 20 + j) for j in range(n)]).unsqueeze(0)
    nmask = torch.zeros(1, n, A, dtype=torch.bool)
    nmask[0, 0] = True
    nmask[0, 0, int(W[:, 20].argmax())] = False  # the next decider's best action is illegal
    nmask[0, 1, 4] = True  # agents 1, 2 busy on DA1 and Wait
    nmask[0, 2, SUBTASK_WAIT] = True
    act = torch.tensor([[3, 4, SUBTASK_WAIT]])
    state, nstate = torch.rand(1, S), torch.rand(1, S)
    r, tau = 0.7, 6.5

    def batch(next_state):
        return TensorDict(
            {
                "agents": TensorDict({"observation": obs, "action_mask": torch.ones(1, n, A, dtype=torch.bool), "action": act}, [1, n]),
                "state": state,
                "next": {
                    "agents": TensorDict({"observation": nobs, "action_mask": nmask}, [1, n]),
                    "state": next_state,
                    "reward": torch.tensor([[r]]),
                    "tau": torch.tensor([[tau]]),
                    "done": torch.zeros(1, 1, dtype=torch.bool),
                    "terminated": torch.zeros(1, 1, dtype=torch.bool),
                },
            },
            batch_size=[1],
        )

    with loss.mixer_network_params.to_module(loss.mixer_network):  # target = online at construction
        mixer = loss.mixer_network.module
        q = torch.tensor([[[W[act[0, j], j].item()] for j in range(n)]], requires_grad=True)
        q_tot = mixer(q, state)
        nq = torch.tensor([[[W[:, 20][nmask[0, 0]].max().item()], [W[4, 21].item()], [W[SUBTASK_WAIT, 22].item()]]])
        target = r + gamma**tau * mixer(nq, nstate).item()
        q_tot.sum().backward()
        assert (q.grad >= 0).all()  # monotone in every agent's value
    assert loss(batch(nstate))["loss"].item() == pytest.approx((q_tot.item() - target) ** 2, rel=1e-4)
    assert abs(loss(batch(torch.rand(1, S)))["loss"].item() - (q_tot.item() - target) ** 2) > 1e-6  # the state is read


def test_global_state_is_the_shop_and_the_fleets_fractions():
    env = AGVTorchRLEnv(AGVConfig.factory8(n_agvs=5), "subtask", horizon=300.0, seed=2)
    torch.manual_seed(0)

    def uniform(td):
        return td.set(("agents", "action"), torch.distributions.Categorical(td["agents", "action_mask"].float()).sample())

    td = env.rollout(10**6, uniform, break_when_any_done=True)
    m, cells, n_act = 8, env.sim.layout.n, env.n_act
    assert env.state_size == 4 * m + cells + 2 * m + 1 + n_act == AGVTorchRLEnv(AGVConfig.factory8(n_agvs=32)).state_size
    x = td["next", "state"][-1]
    s = env.sim
    assert x[:m].tolist() == pytest.approx([w / 10 for w in s.wh_items])
    assert x[3 * m : 4 * m].tolist() == [float(b) for b in s.busy]
    fleet = x[4 * m :]
    assert fleet[:cells].sum().item() == pytest.approx(1.0) and fleet[cells + s.load(0)] > 0
    assert fleet[cells + 2 * m + 1 :].sum().item() == pytest.approx(1.0)


def test_agent_transitions_discount_epoch_rewards_from_each_decision():
    """Two AGVs; epochs: 0 decides (tau 2, r 1), 1 decides (tau 3, r 2), 0 decides (tau 1, r 4), 1 decides."""
    beta = 0.1
    stitch = AgentTransitions(2, beta)
    acting = torch.tensor([[1, 0], [0, 1], [1, 0], [0, 1]], dtype=torch.bool)
    feats = torch.arange(4 * 2 * 3, dtype=torch.float32).reshape(4, 2, 3)
    batch = TensorDict(
        {
            "agents": TensorDict(
                {"observation": feats, "action_mask": torch.ones(4, 2, 2, dtype=torch.bool), "acting": acting,
                 "action": torch.tensor([[1, 0], [1, 0], [0, 1], [0, 1]])},
                [4, 2],
            ),
            "next": {"reward": torch.tensor([[1.0], [2.0], [4.0], [8.0]]), "tau": torch.tensor([[2.0], [3.0], [1.0], [5.0]])},
        },
        batch_size=[4],
    )
    out = stitch(batch)
    assert out.batch_size == torch.Size([2])
    # Agent 0: decided at epoch 0 (t=0), next at epoch 2 (t=5): r = 1 + e^{-0.2} 2, tau 5.
    assert out["next", "reward"][0, 0].item() == pytest.approx(1 + math.exp(-0.2) * 2)
    assert out["next", "tau"][0, 0].item() == pytest.approx(5.0)
    assert out["action"][0].item() == 1 and torch.equal(out["next", "observation"][0], feats[2, 0])
    # Agent 1: decided at epoch 1 (t=2), next at epoch 3 (t=6): r = 2 + e^{-0.3} 4, tau 4.
    assert out["next", "reward"][1, 0].item() == pytest.approx(2 + math.exp(-0.3) * 4)
    assert out["next", "tau"][1, 0].item() == pytest.approx(4.0)
    assert torch.equal(out["observation"][1], feats[1, 1])


@pytest.mark.parametrize("actions", ["primitive", "subtask"])
@pytest.mark.parametrize("eps", [0.0, 1.0])
def test_masked_actions_are_never_chosen(actions, eps):
    env = AGVTorchRLEnv(AGVConfig(), actions, horizon=40.0 if actions == "primitive" else 200.0, seed=5)
    net = _linear_net(env, seed=2)
    fav = 3  # LOAD2 / DM2: legal only while a part 2 waits (and, for DM2, D2 has a free slot)
    with torch.no_grad():  # the greedy choice is the favoured action whenever it is legal
        net.weight[fav] += 100.0
    explore = EGreedyModule(env.full_action_spec, eps_init=eps, eps_end=eps, action_key=("agents", "action"),
                            action_mask_key=("agents", "action_mask"))
    torch.manual_seed(0)
    td = env.rollout(10**6, TensorDictSequential(group_policy(net, env), explore), break_when_any_done=True)
    assert td.shape[0] > 100
    chosen = td["agents", "action_mask"].gather(-1, td["agents", "action"].unsqueeze(-1)).squeeze(-1)
    assert chosen.all()  # acting AGVs pick legal actions, busy ones keep their ongoing action
    acting = td["agents", "acting"]
    legal = td["agents", "action_mask"][acting]
    acted = td["agents", "action"][acting]
    assert legal[:, fav].any()
    if eps == 0.0:
        assert (acted[legal[:, fav]] == fav).all() and (acted[~legal[:, fav]] != fav).all()


def test_quick_iql_on_one_agv_learns():
    """1 AGV, subtask actions, 2,000 simulated s (~1 s wall): the greedy policy beats doing
    nothing (0) and a uniformly random legal subtask policy (0.058 on this horizon; seeds 0-3
    of this run end at 0.064-0.080; the single-AGV bound is 0.111)."""
    cfg1 = AGVConfig(n_agvs=1)

    def wait_only(td):
        return td.set(("agents", "action"), torch.full((1,), SUBTASK_WAIT))

    def uniform(td):
        return td.set(("agents", "action"), torch.distributions.Categorical(td["agents", "action_mask"].float()).sample())

    torch.manual_seed(0)
    assert evaluate(wait_only, cfg1, "subtask", seed=0, horizon=500.0)["throughput"] == 0.0
    random_tp = evaluate(uniform, cfg1, "subtask", seed=0, horizon=500.0)["throughput"]
    run = DeepMARLConfig(
        algo="iql", sim_time=2000.0, eval_every=2000.0, eval_horizon=500.0, explore_time=1000.0,
        warmup=64, frames_per_batch=16, updates_per_batch=4,
    )
    res = train(run, cfg1)
    assert res["final"]["sim_time"] >= 2000.0 and res["final"]["updates"] > 50
    assert res["final"]["throughput"] > max(0.06, random_tp + 0.005)


@pytest.mark.parametrize("algo", ["vdn", "qmix"])
def test_quick_mixer_runs_learn_and_count_their_parameters(algo):
    """Two AGVs on the 8-machine factory, 300 simulated s: the loop trains, evaluates and counts
    the Q network's weights plus the mixer's (VDN's sum has none; QMIX's hyper-networks read the state)."""
    cfg = AGVConfig.factory8(n_agvs=2)
    run = DeepMARLConfig(algo=algo, sim_time=300.0, eval_every=300.0, eval_horizon=100.0, explore_time=200.0,
                         warmup=16, frames_per_batch=8, updates_per_batch=4, hidden=16, mixing_embed_dim=4)
    res = train(run, cfg)
    assert res["final"]["updates"] > 10 and 0.0 <= res["final"]["throughput"]
    env = AGVTorchRLEnv(cfg, "subtask")
    F, A, S, E = env.encoder.size, env.n_act, env.state_size, 4
    q_net = (F * 16 + 16) + (16 * 16 + 16) + (16 * A + A)
    mixer = 0 if algo == "vdn" else (S * E * 2 + E * 2) + (S * E + E) + (S * E + E) + (S * E + E) + (E + 1)
    assert res["parameters"] == q_net + mixer


def test_compare_script_quick(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "cmp"
    subprocess.run(
        [sys.executable, str(root / "scripts" / "compare_deep_marl.py"), "--quick", "--out", str(out)],
        check=True, capture_output=True, cwd=tmp_path,
    )
    res = json.loads((out / "results.json").read_text())
    assert set(res["learners"]) == {"IQL-primitive", "VDN-primitive", "QMIX-primitive", "IQL-subtask", "VDN-subtask",
                                    "QMIX-subtask", "coop MAXQ (tabular)", "coop MAXQ (neural)"}
    assert all(len(runs) == 1 and len(runs[0]["curve"]) == 2 for runs in res["learners"].values())
    assert "| capacity bound | 0.1667" in (out / "table.md").read_text()
    assert (out / "agv_deep_marl.png").stat().st_size > 10_000
