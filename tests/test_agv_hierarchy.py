"""The Fig. 5 hierarchy: structure, availability, abstractions, and that it runs the simulator.

The executor below walks the compiled hierarchy the way a MAXQ agent does (a stack of tasks;
a task is popped when it or an ancestor is terminal or its ``ends_on`` event fired) with a
scripted choice of children, on four AGVs at once.
"""

import math
import random
from pathlib import Path

import pytest

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.hierarchy import NAV_TARGETS, TOP_LEVEL, agv_hierarchy, da_available, dm_available, idle
from deepmaxq.envs.agv.layout import LAYOUT
from deepmaxq.envs.agv.sim import AGVSim, assembly, part
from deepmaxq.errors import ConfigError, EnvError


def obs(loc=0, load=0, inn=(0, 0, 0, 0), out=(0, 0, 0, 0), wh=(0, 0, 0, 0)):
    return (loc, load, *inn, *out, *wh)


def test_structure_is_the_papers_figure_5():
    h = agv_hierarchy(AGVConfig())
    root = h.nodes[h.root]
    assert [s.label for s in root.slots] == list(TOP_LEVEL)
    for i in range(1, 5):
        assert [s.label for s in h.by_name[f"DM{i}"].slots] == ["NavLoad", f"Load{i}", f"NavPut{i}", "Unload"]
        assert [s.label for s in h.by_name[f"DA{i}"].slots] == [f"NavPick{i}", f"Load{i}", "NavUnload", "Unload"]
    for t in NAV_TARGETS:
        assert [s.label for s in h.by_name[f"Nav({t})"].slots] == ["Forward", "Branch"]
    assert sorted(n.name for n in h.primitives) == sorted(
        ["Forward", "Branch", "Unload", "Wait", "Load1", "Load2", "Load3", "Load4"]
    )
    assert {n.action for n in h.primitives} == set(range(8))


def test_availability_and_event_termination():
    h = agv_hierarchy(AGVConfig(buffer_capacity=3))
    dm1, da2 = h.by_name["DM1"], h.by_name["DA2"]
    assert dm1.terminal(obs())  # nothing to deliver
    assert not dm1.terminal(obs(wh=(1, 0, 0, 0)))  # a part 1 waits, room at D1
    assert dm1.terminal(obs(wh=(1, 0, 0, 0), inn=(3, 0, 0, 0)))  # ... but D1 is full
    assert not dm1.terminal(obs(load=part(1)))  # carrying part 1
    assert dm1.terminal(obs(load=part(2), wh=(1, 0, 0, 0)))  # carrying something else
    assert dm1.terminal(obs(load=part(1), inn=(3, 0, 0, 0)))
    assert da2.terminal(obs()) and not da2.terminal(obs(out=(0, 1, 0, 0)))
    assert not da2.terminal(obs(load=assembly(2))) and da2.terminal(obs(load=assembly(1), out=(0, 1, 0, 0)))
    s = obs(wh=(1, 0, 0, 0))
    assert dm1.ends(s, frozenset({"unloaded_part:1"})) and not dm1.ends(s, frozenset({"unloaded_part:2"}))
    assert da2.ends(obs(out=(0, 1, 0, 0)), frozenset({"delivered_assembly:2"}))
    nav = h.by_name["Nav(D3)"]
    assert nav.terminal(obs(loc=LAYOUT.drop[2], load=part(3))) and not nav.terminal(obs(loc=LAYOUT.LD, load=part(3)))
    assert nav.terminal(obs(loc=LAYOUT.LD))  # NavPut3 needs part 3 on board
    assert not h.by_name["Nav(LD)"].terminal(obs(loc=5)) and h.by_name["Nav(LD)"].terminal(obs(loc=5, load=part(1)))
    assert not h.by_name["Nav(UD)"].terminal(obs(loc=5, load=assembly(2))) and h.by_name["Nav(UD)"].terminal(obs(loc=5))
    assert not h.nodes[h.root].terminal(obs())
    # the capacity of the config enters DMi's availability
    assert agv_hierarchy(AGVConfig(buffer_capacity=1)).by_name["DM1"].terminal(obs(load=part(1), inn=(1, 0, 0, 0)))
    assert dm_available(obs(load=part(4), inn=(0, 0, 0, 2)), 4, 3) and not da_available(obs(load=part(4)), 4)


def test_abstractions_see_exactly_the_papers_variables():
    h = agv_hierarchy(AGVConfig())
    rng = random.Random(0)
    root = h.nodes[h.root]
    for _ in range(200):
        s = obs(rng.randrange(103), rng.randrange(9), [rng.randrange(4) for _ in range(4)],
                [rng.randrange(4) for _ in range(4)], [rng.randrange(2) for _ in range(4)])
        keys = {sl.label: sl.key(s) for sl in root.slots}
        for i in range(4):
            assert keys[f"DM{i + 1}"] == (s[0], s[1], s[2 + i], s[10 + i])
            assert keys[f"DA{i + 1}"] == (s[0], s[1], s[6 + i])
        assert keys["Wait"] == (s[0], s[1])
        nav = h.by_name["Nav(P2)"]
        assert {sl.key(s) for sl in nav.slots} == {s[0]}
        assert {sl.key(s) for sl in h.by_name["DM3"].slots} == {(s[0], s[1])}
    # sizes: 103 locations x 9 loads x 4 levels x 2 bits at the top, as the paper counts (~2^13)
    assert 103 * 9 * 4 * 2 == 7416


def test_primitive_availability_is_the_simulators_mask():
    """The hierarchy reads legality off the observation; it must agree with the simulator,
    except that Root offers Wait (always legal) only when no DMi / DAi can start."""
    cfg = AGVConfig(buffer_capacity=2)
    h = agv_hierarchy(cfg)
    prims = h.primitives
    sim = AGVSim(cfg, seed=5)
    rng = random.Random(5)
    ds = sim.reset()
    idles = 0
    for _ in range(4000):
        d = ds[0]
        for n in prims:
            if n.name == "Wait":
                assert d.mask[n.action] and n.can_start(d.obs) == idle(d.obs, 2)
                idles += idle(d.obs, 2)
            else:
                assert n.can_start(d.obs) == bool(d.mask[n.action]), (n.name, d.obs)
        legal = [a for a in range(8) if d.mask[a]]
        work = [a for a in legal if 2 <= a <= 6]
        ds = sim.step({d.agent: rng.choice(work) if work and rng.random() < 0.9 else rng.choice(legal)})
    assert 0 < idles < 4000  # both cases occur


def test_wait_is_offered_exactly_when_the_agv_has_nothing_to_do():
    """Without this an AGV could learn to idle while work waits: in a continuing task with the
    team reward, Wait's value bootstraps from the max over the others' noisy values at almost
    the same state, and greedy fast-regime fleets collapsed into waiting (measured: issue 9)."""
    h = agv_hierarchy(AGVConfig(buffer_capacity=3))
    wait = h.by_name["Wait"]
    assert wait.can_start(obs())  # empty shop, empty AGV
    assert not wait.can_start(obs(wh=(0, 1, 0, 0)))  # a part 2 to fetch
    assert not wait.can_start(obs(out=(0, 0, 0, 1)))  # an assembly 4 to fetch
    assert wait.can_start(obs(wh=(0, 1, 0, 0), inn=(0, 3, 0, 0)))  # ... but D2 is full
    assert wait.can_start(obs(load=part(1), inn=(3, 0, 0, 0), out=(1, 1, 1, 1)))  # loaded, D1 full
    assert not wait.can_start(obs(load=assembly(3)))  # carrying an assembly: deliver it
    for s in (obs(), obs(load=part(1), inn=(3, 0, 0, 0)), obs(wh=(1, 1, 1, 1))):
        root = h.nodes[h.root]
        assert any(h.nodes[sl.node(s)].can_start(s) for sl in root.slots)  # Root always has a choice


def _child_available(h, slot, s, mask):
    n = h.nodes[slot.node(s)]
    return bool(mask[n.action]) if n.primitive else not n.terminal(s)


def _choose(h, node, s, mask, rng, layout=LAYOUT):
    """Scripted choice: Root takes a random available DM/DA (else Wait); DM/DA take the child
    that makes progress; Nav(t) drives the shortest path."""
    avail = [sl for sl in node.slots if _child_available(h, sl, s, mask)]
    assert avail, f"no child of {node.name} is available in {s}"
    if node.name == "Root":
        work = [sl for sl in avail if sl.label != "Wait"]
        return rng.choice(work) if work else avail[0]
    if node.task == "Nav":
        t = layout.loc(node.param)
        want = "Branch" if layout.next_move[s[0]][t] else "Forward"
        return next(sl for sl in avail if sl.label == want)
    prim = [sl for sl in avail if h.nodes[sl.node(s)].primitive]
    return prim[0] if prim else avail[0]


@pytest.mark.parametrize(
    "seed,cfg",
    [(0, AGVConfig(buffer_capacity=2)), (1, AGVConfig(buffer_capacity=2)),
     (2, AGVConfig.factory8(n_agvs=8)), (3, AGVConfig.factory8(n_agvs=3, congestion=False, layout="loop:8"))],
    ids=["paper-0", "paper-1", "factory8-congested", "loop8"],
)
def test_the_hierarchy_drives_the_simulator(seed, cfg):
    h = agv_hierarchy(cfg)
    sim = AGVSim(cfg, seed=seed, horizon=1500.0)
    rng = random.Random(seed)
    stacks = {j: [h.root] for j in range(cfg.n_agvs)}
    ended = {"DM": 0, "DA": 0}
    ds = sim.reset()
    while not sim.done:
        d = ds[0]
        s, stack = d.obs, stacks[d.agent]
        # pop: the first task (from the root) that is terminal or whose event fired ends, with all below it
        for k in range(1, len(stack)):
            node = h.nodes[stack[k]]
            if node.ends(s, d.events):
                if node.name[:2] in ended:
                    i = node.name[2:]
                    want = f"unloaded_part:{i}" if node.name[:2] == "DM" else f"delivered_assembly:{i}"
                    ended[node.name[:2]] += want in d.events
                del stack[k:]
                break
        for nid in stack[1:]:  # no surviving task has just seen its own terminating event
            n = h.nodes[nid]
            assert not (n.name.startswith("DM") and f"unloaded_part:{n.name[2:]}" in d.events)
            assert not (n.name.startswith("DA") and f"delivered_assembly:{n.name[2:]}" in d.events)
        while True:
            node = h.nodes[stack[-1]]
            slot = _choose(h, node, s, d.mask, rng, sim.layout)
            child = h.nodes[slot.node(s)]
            if child.primitive:
                a = child.action
                break
            stack.append(child.id)
        assert d.mask[a]
        ds = sim.step({d.agent: a})
    assert sim.delivered > 5 and ended["DM"] > 5 and ended["DA"] > 5
    assert sim.invariant_violations() == []


@pytest.mark.parametrize("config", [AGVConfig.fast(), AGVConfig.slow(), AGVConfig.slow(n_agvs=2), AGVConfig.fast(beta=0.05)])
def test_pseudo_reward_outweighs_the_team_reward_a_dawdling_subtask_collects(config):
    """A Nav(t) that never arrives collects the others' deliveries, r / beta at team rate r;
    arriving after T seconds is worth (P - r / beta) exp(-beta T) + r / beta, which falls with
    T only when P > r / beta. With P = 1 that failed in the slow regime (r ~ 0.03/s, beta =
    0.01/s) and greedy AGVs circled for ever; P must beat even the bound's rate."""
    from deepmaxq.envs.agv.bound import capacity_bound
    from deepmaxq.envs.agv.hierarchy import pseudo_reward

    h = agv_hierarchy(config)
    p = pseudo_reward(config)
    assert p > 5 * capacity_bound(config) / config.beta
    for t in NAV_TARGETS:
        assert h.by_name[f"Nav({t})"].pseudo_reward(obs()) == p
    for i in range(1, 5):  # success of DMi / DAi, paid to C~ only
        s = obs(wh=(1, 1, 1, 1), out=(1, 1, 1, 1))
        assert h.by_name[f"DM{i}"].pseudo_reward(s, frozenset({f"unloaded_part:{i}"})) == p
        assert h.by_name[f"DA{i}"].pseudo_reward(s, frozenset({f"delivered_assembly:{i}"})) == p
    r = capacity_bound(config)
    arrive = [(p - r / config.beta) * math.exp(-config.beta * T) + r / config.beta for T in (5.0, 50.0, 500.0)]
    assert arrive[0] > arrive[1] > arrive[2] > 0
    assert pseudo_reward(AGVConfig(beta=0.0)) == 1.0


def test_full_root_state_keys_root_by_the_whole_observation_and_nothing_else_changes():
    paper, full = agv_hierarchy(AGVConfig()), agv_hierarchy(AGVConfig(), root_state="full")
    rng = random.Random(0)
    states = [obs(rng.randrange(LAYOUT.n), rng.randrange(9), *(tuple(rng.randrange(4) for _ in range(4)) for _ in range(2)),
                  tuple(rng.randrange(2) for _ in range(4))) for _ in range(50)]
    for s in states:
        for a, b in zip(paper.nodes, full.nodes):
            assert a.name == b.name and a.can_start(s) == b.can_start(s) and a.terminal(s) == b.terminal(s)
            if a.primitive:
                assert a.key(s) == b.key(s)
                continue
            for sa, sb in zip(a.slots, b.slots):
                assert sb.key(s) == (s if a.id == paper.root else sa.key(s)), (a.name, sa.label)
        assert len({sl.key(s) for sl in paper.nodes[paper.root].slots}) > 1  # the paper's keys differ per Q node
    with pytest.raises(EnvError, match="root_state"):
        agv_hierarchy(AGVConfig(), root_state="everything")


def test_root_state_is_an_env_kwarg_checked_when_the_config_loads():
    from deepmaxq.experiments.config import load_config
    from deepmaxq.domain import get_domain

    root = Path(__file__).resolve().parent.parent
    cfg = load_config(root / "configs" / "agv_coop.yaml", ["env.kwargs.root_state=full"])
    dom = get_domain("agv")
    h = dom.hierarchy(dom.parse_kwargs(cfg.env.kwargs))
    assert h.nodes[h.root].slots[0].key(obs(loc=5)) == obs(loc=5)
    with pytest.raises(ConfigError, match="env.kwargs.root_state"):
        load_config(root / "configs" / "agv_coop.yaml", ["env.kwargs.root_state=all"])


def test_with_congestion_an_idle_agv_waits_only_where_any_number_may_stand():
    """On a path cell an idle AGV drives on (DriveOn = FORWARD) instead of parking on the lane."""
    from deepmaxq.envs.agv.sim import FORWARD

    cfg = AGVConfig.factory8(n_agvs=4)
    h = agv_hierarchy(cfg)
    wait, drive = h.by_name["Wait"], h.by_name["DriveOn"]
    free = cfg.floor.unlimited
    path = next(c for c in range(cfg.floor.n) if not free[c])
    idle_at = lambda loc, wh=0: (loc, 0, *[0] * 16, wh, *[0] * 7)  # noqa: E731 (empty AGV, empty shop)
    assert drive.action == FORWARD and "DriveOn" in [s.label for s in h.nodes[h.root].slots]
    for c in range(cfg.floor.n):
        assert (wait.can_start(idle_at(c)), drive.can_start(idle_at(c))) == ((True, False) if free[c] else (False, True))
    assert not wait.can_start(idle_at(path, wh=1)) and not drive.can_start(idle_at(path, wh=1))  # work to do: neither
    plain = agv_hierarchy(AGVConfig.factory8(congestion=False))
    assert "DriveOn" not in plain.by_name and plain.by_name["Wait"].can_start(idle_at(path))


def test_a_learning_coop_fleet_keeps_the_congested_factory_moving():
    """16 learning AGVs on factory8: with Wait allowed on path cells this run stopped delivering
    for good after ~1,000 s (an idle AGV parked in front of the AGVs that would have given it work)."""
    import numpy as np

    from deepmaxq.domain import get_domain
    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.drivers import AECDriver
    from deepmaxq.experiments.run import build_agent

    cfg = load_config(Path(__file__).resolve().parent.parent / "configs" / "factory8_n16_congestion_coop.yaml")
    dom = get_domain("agv")
    env = dom.make_env(dom.parse_kwargs(cfg.env.kwargs), 3000.0, 0)
    driver = AECDriver(env, build_agent(cfg, np.random.default_rng(0)), clock="sim_time")
    driver.reset()
    at_2000 = None
    while not driver.step(auto_reset=False)[1]:
        if at_2000 is None and env.sim.time >= 2000.0:
            at_2000 = env.sim.delivered
    assert env.sim.delivered - at_2000 > 50 and env.sim.invariant_violations() == []
