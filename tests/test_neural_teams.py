"""Neural mode for the multi-agent learners and for trash / AGV: traced feature maps, a
cooperative neural team equal to the tabular one on the real trash map, and neural team runs
through the CLI machinery (run directory, tags, resume)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.features import agv_features
from deepmaxq.envs.agv.hierarchy import agv_hierarchy
from deepmaxq.envs.agv.sim import obs_nvec
from deepmaxq.envs.trash.env import TrashWorld
from deepmaxq.envs.trash.features import trash_features
from deepmaxq.envs.trash.hierarchy import trash_hierarchy
from deepmaxq.errors import ConfigError
from deepmaxq.experiments import checkpoint, run
from deepmaxq.experiments.config import load_config
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.learners.multi import maxq_team
from deepmaxq.values.features import (Crossed, Joint, OneHot, Values, check_joint_features, context_vocab, exact_one_hot,
                                      joint_context_encoders, traced_cardinalities, traced_one_hot)
from test_neural_equivalence import TABULAR_EQUIVALENT, assert_same_values, run_lockstep
from test_resume import CONFIGS, _rows, _same_state

# ============================================================================ traced features


def test_traced_cardinalities_follow_the_abstraction():
    nvec = (103, 9, 4, 4, 2)
    assert traced_cardinalities(lambda s: (s[0], s[1], s[4]), nvec) == (103, 9, 2)
    assert traced_cardinalities(lambda s: s[2], nvec) == (4,)
    assert traced_cardinalities(lambda s: (s[0], s[1] == 3), nvec) == (103, 2)  # a computed bool
    assert traced_cardinalities(lambda s: (), nvec) == ()
    with pytest.raises(ConfigError, match="Q node Go/Nav: key component 1 cannot be traced"):
        traced_cardinalities(lambda s: (s[0], s[0] + 1), nvec, "Q node Go/Nav")


def test_derived_features_name_the_q_node_whose_key_they_cannot_encode():
    """A key with a negative component (a relative offset) is named when the features are
    built, not at the first gradient step."""
    from deepmaxq import Hierarchy, Primitive, Task
    from deepmaxq.values.features import infer_factored

    h = Hierarchy("Root", [Task("Root", ["Go"], terminal=lambda s: s == 0),
                           Task("Go", ["Left"], terminal=lambda s: s == 0, abstraction=lambda s: (s - 2,)),
                           Primitive("Left", 0)])
    with pytest.raises(ConfigError, match="Q node Go/Left: key component 0 takes the value -1"):
        infer_factored(h, range(5))


def test_agv_features_match_the_observation_space_and_encode_every_key_seen():
    config = AGVConfig(buffer_capacity=2)
    h = agv_hierarchy(config)
    fm = agv_features(h, config, joint_levels=1)
    nvec = obs_nvec(config)
    root = h.by_name["Root"]
    dm1 = fm.qnodes[(root.id, 0)]
    assert nvec[2] == 3  # buffer capacity 2 -> occupancies 0..2
    # each component's cardinality is that of an observation entry (traced, not written down)
    assert isinstance(dm1, Joint) and dm1.base.cards[:2] == (nvec[0], nvec[1]) and set(dm1.base.cards) <= set(nvec)
    assert isinstance(dm1.context, Values) and dm1.context.n == config.n_agvs - 1
    assert set(dm1.context.vocab) == {"", *(f"DM{i}" for i in range(1, 5)), *(f"DA{i}" for i in range(1, 5)), "Wait"}
    nav = h.by_name["Nav(LD)"]
    assert fm.qnodes[(nav.id, 0)].cards == (nvec[0],)
    # every key a short tabular coop run stores encodes without error
    team = maxq_team(h, config.n_agvs, kind="coop", alpha=0.5, epsilon=EpsilonSchedule(1.0, 0.1, 50),
                     rng=np.random.default_rng(0))
    from deepmaxq.envs.agv.faces import AGVAECEnv
    from deepmaxq.experiments.drivers import AECDriver

    driver = AECDriver(AGVAECEnv(config, horizon=300.0, seed=0), team, clock="sim_time")
    driver.reset()
    while not driver.step(auto_reset=False)[1]:
        pass
    n = 0
    for a in team.agents:
        for node in h.composites:
            for slot in node.slots:
                for key in a.values.C[node.id][slot.index]:
                    x = fm.qnodes[(node.id, slot.index)](key)
                    assert set(x.tolist()) <= {0.0, 1.0} and x.sum() >= 1
                    n += 1
        for node in h.primitives:
            for key in a.values.V[node.id]:
                assert fm.leaves[node.id](key).sum() == 2  # (location, load)
    assert n > 100


def test_trash_features_cardinalities():
    world = TrashWorld(n_robots=2)
    h = trash_hierarchy(world)
    fm = trash_features(h, world, joint_levels=1, n_agents=2)
    root = h.by_name["Root"]
    by_label = {s.label: fm.qnodes[(root.id, s.index)] for s in root.slots}
    assert by_label["NavT1"].base.cards == (4, 4) and by_label["Pick"].base.cards == (world.n_cells, 4, 4)
    assert by_label["Pick"].context.vocab == context_vocab(h, 0)
    nav = h.by_name["Nav(T1)"]
    assert isinstance(fm.qnodes[(nav.id, 0)], OneHot) and fm.qnodes[(nav.id, 0)].cards == (world.n_cells,)
    selfish = trash_features(h, world)
    assert isinstance(selfish.qnodes[(root.id, 0)], OneHot)  # no joint level: no context input


def test_crossed_features_one_input_per_whole_key_and_context():
    """``neural.features: crossed``: a Q node's key and context light one input of their
    own, a different one for every combination (a linear layer over it is a table); widths
    are the products; a map that does not fit the joint level or the context is refused."""
    h = trash_hierarchy()
    vocab = context_vocab(h, 0)
    fm = traced_one_hot(h, (124, 4, 4), joint_levels=1, crossed=True, context=joint_context_encoders(h, 1, 1))
    root, nav = h.by_name["Root"], h.by_name["Nav(T1)"]
    by_label = {s.label: fm.qnodes[(root.id, s.index)] for s in root.slots}
    nav_t1, pick = by_label["NavT1"], by_label["Pick"]
    assert (nav_t1.dim, pick.dim, fm.qnodes[(nav.id, 0)].dim) == (16 * len(vocab), 124 * 16 * len(vocab), 124)
    hot = {int(np.flatnonzero(nav_t1(((a, b), (c,))))[0]) for a in range(4) for b in range(4) for c in vocab}
    assert hot == set(range(nav_t1.dim))  # a bijection from (key, context) to inputs
    assert all(nav_t1(((1, 2), (c,))).sum() == 1.0 for c in vocab)
    check_joint_features(h, fm, 1)
    with pytest.raises(ConfigError, match="joint_levels=0"):
        check_joint_features(h, fm, 0)
    with pytest.raises(ConfigError, match="joint_context='same'"):
        check_joint_features(h, fm, 1, "same")
    with pytest.raises(ConfigError, match="at most"):
        Crossed(OneHot((1 << 12, 1 << 11)))
    with pytest.raises(ConfigError, match="neural.features"):  # Taxi gives its own encoders: refused at load
        load_config(CONFIGS / "taxi_maxq_neural.yaml", ["neural.features=crossed"])


# ============================================================================ team equivalence


def test_coop_neural_team_equals_tabular_team_on_the_real_trash_map():
    """maxq_team(mode="neural") with one-hot features of the full joint key, linear layers,
    SGD at lr = alpha, batch 1 and no replay makes the same choices as the tabular team and
    ends with the same C (joint Root keys included), C~ and V."""
    world = TrashWorld(n_robots=2, seed=0, max_steps=400)
    h = trash_hierarchy(world)
    states = [(c, a, b) for c in range(world.n_cells) for a in range(4) for b in range(4)]
    contexts = [(x,) for x in context_vocab(h, 0)]
    features = exact_one_hot(h, states, joint_levels=1, contexts=contexts)
    common = dict(kind="coop", joint_levels=1, alpha=0.5, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.1, 150),
                  all_goals=True)  # the sibling samples of all-goals updating reach both backends alike
    # the paper's tables: a joint entry never updated holds init, as an untrained one-hot row does
    tab = maxq_team(h, 2, rng=np.random.default_rng(5), joint_init="init", **common)
    neu = maxq_team(h, 2, rng=np.random.default_rng(5), mode="neural", features=features, neural=TABULAR_EQUIVALENT,
                    **common)
    steps = run_lockstep(world, tab, neu, episodes=6)
    assert steps > 500
    root = h.by_name["Root"]
    joint = 0
    for a, b in zip(tab.agents, neu.agents):
        assert assert_same_values(a, b) > 300
        joint += sum(len(t) for t in a.values.C[root.id])
    assert joint >= 8  # joint Root keys ((key, (other's subtask,))) learned and compared


@pytest.mark.parametrize("option, match", [(dict(root_average=0.01), "root_average"),
                                           (dict(joint_context="same"), "joint_context")])
def test_neural_team_refuses_tabular_only_options(option, match):
    h = trash_hierarchy()
    with pytest.raises(ConfigError, match=match):
        maxq_team(h, 2, mode="neural", features=trash_features(h, TrashWorld(n_robots=2)), **option)


def run_team(world, team, n: int) -> int:
    """Train ``team`` on ``world`` for ``n`` primitive steps (a new episode as one ends); returns n."""
    obs, _ = world.reset(seed=0)
    team.reset()
    for k in range(n):
        obs, r, term, trunc, info = world.step(team.act(obs))
        team.observe(r, obs, term, trunc, events=info["events"])
        if term or trunc:
            obs, _ = world.reset(seed=k + 1)
            team.reset()
    return n


def test_shared_neural_team_trains_one_set_of_networks_stored_once():
    """share_tables in neural mode: both agents hold the same parameter tensors, optimiser and
    replay buffer; both write that buffer and one gradient step moves what both read; the
    team's state dict keeps the backend once beside each agent's own decisions and generator,
    and loads back into a fresh team to the same parameters, replay and exploration."""
    world = TrashWorld(n_robots=2, seed=0, max_steps=60)
    h = trash_hierarchy(world)
    cfg = dict(hidden=(8,), batch_size=8, learning_starts=50, buffer_size=1000)

    def team(seed=0):
        return maxq_team(h, 2, kind="coop", share_tables=True, rng=np.random.default_rng(seed), mode="neural",
                         features=trash_features(h, world, joint_levels=1, n_agents=2), neural=cfg,
                         epsilon=EpsilonSchedule(1.0, 0.1, 100))

    t = team()
    a, b = t.agents
    assert a.backend is b.backend and a.values.net.q.weights[0] is b.values.net.q.weights[0]
    assert a.backend.optimizer is b.backend.optimizer and a.replay is b.replay
    steps = run_team(world, t, 300)
    assert len(a.leaf_buffer) == 2 * steps  # both agents' primitive samples in the one buffer
    assert a.grad_steps == 2 * steps - cfg["learning_starts"] + 1  # a step per agent observation, one backend
    sd = t.state_dict()
    assert set(sd) == {"backend", "machines"} and len(sd["machines"]) == 2
    assert all(set(m) == {"decisions", "rng"} for m in sd["machines"])
    assert sd["machines"][0]["decisions"] != sd["machines"][1]["decisions"]
    fresh = team(seed=7)
    fresh.load_state_dict(sd)
    for p, q in zip(fresh.agents[0].values.net.parameters(), a.values.net.parameters()):
        assert torch.equal(p, q)
    assert fresh.agents[1].backend is fresh.agents[0].backend and len(fresh.agents[1].leaf_buffer) == 2 * steps
    assert [f.rng.random() for f in fresh.agents] == [x.rng.random() for x in t.agents]
    assert fresh.num_values() == t.agents[0].num_values()


def test_neural_agv_values_follow_the_value_contract_at_every_node():
    """``value(task, s, context)`` of a neural coop AGV is the tabular contract: a primitive's
    V(a, s) (Wait included: it once raised KeyError), a composite's V through the graph, 0 for
    an ended task; so V(Root, s) = max over Root's runnable children j of V(j, s) + C(Root, s, j)
    (Root has no pseudo-reward: its greedy choice reads C)."""
    from deepmaxq.envs.agv.faces import AGVAECEnv
    from deepmaxq.experiments.drivers import AECDriver
    from deepmaxq.learners.base import hashable

    config = AGVConfig(n_agvs=3, buffer_capacity=2)
    h = agv_hierarchy(config)
    neural = {"hidden": [16], "batch_size": 16, "learning_starts": 50, "buffer_size": 2000, "train_every": 2}
    team = maxq_team(h, config.n_agvs, kind="coop", alpha=0.5, epsilon=EpsilonSchedule(1.0, 0.1, 50),
                     rng=np.random.default_rng(0), mode="neural", features=agv_features(h, config, joint_levels=1),
                     neural=neural)
    env = AGVAECEnv(config, horizon=100.0, seed=0)
    driver = AECDriver(env, team, clock="sim_time")
    driver.reset()
    seen, k = [], 0
    while not driver.step(auto_reset=False)[1]:
        k += 1
        if k % 25 == 0:
            for j, a in enumerate(team.agents):
                ctx = tuple(a.context(d) for d in range(a.joint_levels))
                seen.append((a, hashable(env.observe(f"agv_{j}")), ctx))
    assert team.agents[0].grad_steps > 0 and len(seen) > 20
    # so short a run delivers nothing (every value is still 0): perturb the networks, so that
    # the identities below compare distinct numbers
    gen = torch.Generator().manual_seed(0)
    for a in team.agents:
        with torch.no_grad():
            for p in a.values.net.parameters():
                p.add_(0.3 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
        a.backend.version += 1  # the parameters changed: the value caches and host copies are stale
    root, wait = h.by_name["Root"], h.by_name["Wait"]
    checked = 0
    for a, s, ctx in seen:
        assert a.value("Wait", s, ctx) == pytest.approx(a.values.leaf(wait.id, a.keys.leaf(wait.id, s)), abs=1e-6)
        for p in h.primitives:  # every primitive, runnable in s or not (as the tabular V(a, s))
            assert np.isfinite(a.value(p.name, s, ctx))
        for n in h.composites:
            if n.terminal(s):
                assert a.value(n.name, s, ctx) == 0.0
        if root.terminal(s):
            continue
        kids = [h.nodes[child].name for _, child, _ in a.keys.children(root.id, s)]
        best = max(a.value(c, s, ctx) + a.completion("Root", s, c, ctx) for c in kids)
        assert a.value("Root", s, ctx) == pytest.approx(best, rel=1e-5, abs=1e-5)
        checked += 1
    assert checked > 20
    assert len({round(a.value("Wait", s, ctx), 6) for a, s, ctx in seen}) > 3  # not one constant


# ============================================================================ runs

SMALL = [
    "neural.hidden=[16]", "neural.batch_size=16", "neural.learning_starts=100", "neural.buffer_size=2000",
    "neural.train_every=2",
]
# 60-step episodes: long enough that each robot completes a Root subtask (and takes a Root loss) in 600 steps
TRASH = ["budget.steps=600", "eval.every=300", "checkpoint.every=250", "env.kwargs.max_steps=60", *SMALL]


def _final_agent(run_dir):
    return checkpoint.load_latest(run_dir)[0]["agent"]


@pytest.mark.parametrize("shared", [False, True], ids=["own-networks", "shared-networks"])
def test_neural_coop_trash_run_resumes_exactly(tmp_path, shared):
    cfg = load_config(CONFIGS / "trash_coop_neural.yaml", [*TRASH, f"learner.share_tables={str(shared).lower()}"])
    ref = tmp_path / "ref"
    summary = run.train(cfg, ref, progress=False)
    assert summary["mode"] == "neural" and summary["learner"] == "coop" and summary["primitive_steps"] == 600
    rows = [json.loads(line) for line in (ref / "metrics.jsonl").read_text().splitlines()]
    assert [r["steps"] for r in rows] == [300, 600]
    last = rows[-1]
    assert "losses/Root/agent0" in last and "losses/Root/agent1" in last and last["charts/updates_per_s"] > 0
    assert last["charts/replay_size/primitives/agent1"] == 600 * (2 if shared else 1)  # shared: both agents' rows
    assert any((ref / "tb").iterdir())
    out = tmp_path / "run"
    with pytest.raises(run.Interrupted):
        run.train(cfg, out, progress=False, fault="sigint@350")
    assert [p.name for p in checkpoint.checkpoints(out)] == ["checkpoint-250.pt", "checkpoint-350.pt"]
    resumed = run.resume(out, progress=False)
    assert resumed["eval"] == summary["eval"] and resumed["primitive_steps"] == summary["primitive_steps"]
    strip = lambda rs: [{k: v for k, v in r.items() if "per_s" not in k} for r in rs]  # noqa: E731 (wall-clock rates)
    assert strip(_rows(out)) == strip(_rows(ref))
    _same_state(_final_agent(ref), _final_agent(out))


@pytest.mark.parametrize("learner", ["selfish", "maxq"])
def test_neural_selfish_and_single_runs_on_trash(tmp_path, learner):
    extra = ["learner.name=" + learner, "~learner.joint_levels", "budget.steps=300", "eval.every=300",
             "checkpoint.every=null"]
    if learner == "maxq":
        extra.append("env.kwargs.n_robots=1")
    cfg = load_config(CONFIGS / "trash_coop_neural.yaml", [*TRASH, *extra])
    summary = run.train(cfg, tmp_path / "run", progress=False)
    assert summary["mode"] == "neural" and summary["eval"]["start_states"] > 0


def test_neural_coop_agv_run(tmp_path):
    cfg = load_config(CONFIGS / "agv_coop_neural.yaml",
                      ["budget.sim_time=30", "eval.every=30", "eval.horizon=20", "checkpoint.every=null", *SMALL])
    summary = run.train(cfg, tmp_path / "run", progress=False)
    assert summary["mode"] == "neural" and summary["primitive_steps"] > 200
    agent = run.load(tmp_path / "run")
    assert len(agent.agents) == 4 and agent.agents[0].joint_levels == 1
    assert 0.0 <= summary["eval"]["throughput"]


def test_config_check_accepts_neural_maxq_learners_only():
    from deepmaxq.experiments.checks import check_config

    for name in ("trash_selfish.yaml", "agv_coop_neural.yaml"):
        check_config(load_config(CONFIGS / name, ["mode=neural"]))  # no error
    check_config(load_config(CONFIGS / "trash_coop.yaml", ["mode=neural", "~learner.joint_init"]))
    with pytest.raises(ConfigError, match="neural mode runs the MAXQ learners"):
        load_config(CONFIGS / "trash_flat.yaml", ["mode=neural"])
    check_config(load_config(CONFIGS / "agv_coop_neural.yaml", ["learner.share_tables=true"]))  # neural too
    check_config(load_config(CONFIGS / "agv_coop_neural.yaml", ["learner.joint_context=same"]))
    for option in ("learner.leaf_alpha=mean", "learner.init_tilde=80", "learner.root_average=0.01", "learner.joint_init=init"):
        # tabular-only: refused, never dropped
        with pytest.raises(ConfigError, match=f"config key '{option.split('=')[0]}'"):
            load_config(CONFIGS / "agv_coop_neural.yaml", [option])


def test_trash_neural_config_keeps_untried_nav_moves_optimistic(tmp_path):
    """configs/trash_coop_neural.yaml: linear Q nodes over one-hot keys and no target
    network. Nav(t)'s key is the cell alone, so its Q nodes are tables: a (cell, move) never
    replayed keeps exactly the optimistic init 0 (Adam moves no weight that never had a
    gradient), the exploration the trash configs rely on (epsilon ends at 0)."""
    cfg = load_config(CONFIGS / "trash_coop_neural.yaml",
                      ["budget.steps=1500", "eval.every=1500", "checkpoint.every=null", "env.kwargs.max_steps=300"])
    assert cfg.neural["hidden"] == [] and cfg.neural["target_every"] == 0
    run.train(cfg, tmp_path / "run", progress=False)
    team = run.load(tmp_path / "run")
    h = trash_hierarchy()
    cells = TrashWorld(n_robots=2).n_cells
    untried = learned = 0
    for agent in team.agents:
        v = agent.values
        assert v.target is v.net  # bootstraps from the online networks, as the table does
        for t in ("T1", "T2", "Dump"):
            nav = h.by_name[f"Nav({t})"].id
            stored = {tuple(x) for x in agent.buffers[nav][:]["start"].tolist()}
            for slot in range(4):
                q = v.qidx[(nav, slot)]
                replayed = {v.q_bank.keys[r][1] for qq, r in stored if qq == q}
                for c in range(cells):
                    value = v.completion(nav, slot, (c,))
                    if (c,) in replayed:
                        learned += value != 0.0
                    else:
                        assert value == 0.0
                        untried += 1
    assert untried > 100 and learned > 100


def test_nav_reach_counts_greedy_paths():
    """scripts/ablate_tabular_neural.py --nav-reach: with Nav's C set to minus the shortest
    distance left after each move (value iteration here), every cell's greedy path reaches
    the target on a shortest path; with the untouched init (all moves tie, North first) only
    the cells straight below the target do: rows 2-6 under T1 (1, 1) and T2 (1, 19), none
    under the Dump on the bottom row (18, 11)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from ablate_tabular_neural import nav_reach

    world = TrashWorld(n_robots=2)
    h = trash_hierarchy(world)
    team = maxq_team(h, 2, kind="coop", joint_levels=1, alpha=0.5, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 10))
    values = team.agents[0].values
    n = world.n_cells
    for t, target in world.targets.items():
        dist = [0 if c == target else n for c in range(n)]
        for _ in range(n):
            dist = [0 if c == target else 1 + min(dist[world.next_cell(c, a)] for a in range(4)) for c in range(n)]
        nav = h.by_name[f"Nav({t})"].id
        for a in range(4):
            values.C[nav][a].update({(c,): -float(dist[world.next_cell(c, a)]) for c in range(n)})
    for m in ("North", "South", "East", "West"):
        values.V[h.by_name[m].id][()] = -1.0
    trained, untrained = nav_reach(team, world)
    assert trained.count(f"{n - 1}/{n - 1} (length / shortest 1.00)") == 3
    counts = [int(part.split()[1].split("/")[0]) for part in untrained.split(": ", 1)[1].split(", ")]
    assert counts == [5, 5, 0]


def test_a_key_the_features_cannot_encode_names_its_q_node():
    """A key whose range depends on the data passes the trace; encoding it mid-run raises the
    encoder's error with a note naming the Q node and the key."""
    from deepmaxq import Hierarchy, Primitive, Task
    from deepmaxq.learners.neural_maxq import build_neural_maxq

    h = Hierarchy("Root", [Task("Root", ["Go"], terminal=lambda s: s == 0),
                           Task("Go", ["Left"], terminal=lambda s: s == 0, abstraction=lambda s: (s,)),
                           Primitive("Left", 0)])
    from deepmaxq.learners.maxq import EpsilonSchedule

    agent = build_neural_maxq(h, encoder={"Root/Go": (3,), "Go/Left": (3,), "Left": ()}, alpha=1.0, gamma=1.0,
                              epsilon=EpsilonSchedule(0.0, 0.0, 1.0), rng=np.random.default_rng(0), seed=0)
    agent.reset()  # greedy: acting reads the values, so it encodes the keys
    with pytest.raises(ValueError, match="outside 0..2") as err:
        agent.act(7)  # a state the cardinalities did not foresee
    assert err.value.__notes__ == ["deepmaxq: raised in the feature encoder of Q node Root/Go, key 7"]
