"""The factory as data: the map format, generated loops, M machines, congestion, the 8-machine factory.

The paper's factory must come out of the new code exactly as before: its map is checked against
the polyline construction it was built with until now (copied below as the reference), its
bound against the four-machine formula it had, and its trajectories against the golden hashes
(``tests/test_agv_bench.py``). Congestion is checked from the public state after every step
(no two AGVs on one limited cell), by the simulator's own invariants (queues, no lost wake-up,
no wait-for cycle), and for liveness under the rules (every AGV keeps deciding).
"""

import json
import math
import random
from collections import deque
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deepmaxq.envs.agv.bound import capacity_bound, capacity_bound_details, transport_cost
from deepmaxq.envs.agv.config import FACTORY8, AGVConfig
from deepmaxq.envs.agv.hierarchy import agv_hierarchy, da_available, dm_available, nav_targets, top_level
from deepmaxq.envs.agv.layout import LAYOUT, PAPER_MAP, MapError, get_layout, loop_layout, loop_map, parse_map
from deepmaxq.envs.agv.rules import RULES, Claims, RuleDriver, evaluate_rule, run_rule, select
from deepmaxq.envs.agv.sim import (
    BRANCH,
    FORWARD,
    UNLOAD,
    WAIT,
    AGVSim,
    action_names,
    goto_base,
    load_action,
    n_actions,
    obs_index,
    obs_nvec,
)
from deepmaxq.errors import EnvError
from test_agv_sim import assert_mask_exact

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------ the reference map
def _legacy_paper_layout():
    """The paper's map as envs/agv/layout.py built it before the map format (git fb35b2c):
    polylines, the main loop numbered first, then spurs 1..4 and the cross-link."""
    loop_pts = [(0, 0), (21, 0), (21, 10), (0, 10), (0, 1)]
    spurs = [[(3, 0), (3, 3), (6, 3), (6, 0)], [(13, 0), (13, 3), (16, 3), (16, 0)],
             [(19, 10), (19, 7), (16, 7), (16, 10)], [(6, 10), (6, 7), (3, 7), (3, 10)]]
    cross = [(9, 0), (9, 10)]
    names = {(0, 0): "LD", (0, 10): "UD", (9, 0): "X", (9, 10): "Y"}
    for i, p in enumerate(spurs, 1):
        names[p[0]], names[p[1]], names[p[2]], names[p[3]] = f"J{i}", f"D{i}", f"P{i}", f"R{i}"

    def cells(points):
        out = [points[0]]
        for (x0, y0), (x1, y1) in zip(points, points[1:]):
            dx, dy = (x1 > x0) - (x1 < x0), (y1 > y0) - (y1 < y0)
            x, y = x0, y0
            while (x, y) != (x1, y1):
                x, y = x + dx, y + dy
                out.append((x, y))
        return out

    loop = cells(loop_pts)
    order = list(loop)
    ids = {c: k for k, c in enumerate(order)}
    fwd = {ids[a]: ids[b] for a, b in zip(loop, loop[1:] + loop[:1])}
    br = {}
    for pts in [*spurs, cross]:
        chain = cells(pts)
        for c in chain[1:-1]:
            ids[c] = len(order)
            order.append(c)
        seq = [ids[c] for c in chain]
        br[seq[0]] = seq[1]
        for a, b in zip(seq[1:-1], seq[2:]):
            fwd[a] = b
    n = len(order)
    forward = tuple(fwd[v] for v in range(n))
    branch = tuple(br.get(v, -1) for v in range(n))
    inf = 10**9
    dist = [[inf] * n for _ in range(n)]
    for a in range(n):  # BFS forwards from every cell (the layout module goes backwards)
        dist[a][a] = 0
        q = deque([a])
        while q:
            u = q.popleft()
            for v in (forward[u], branch[u]):
                if v >= 0 and dist[a][v] == inf:
                    dist[a][v] = dist[a][u] + 1
                    q.append(v)
    nm = tuple(names.get(c, "") for c in order)
    return tuple(order), nm, forward, branch, tuple(tuple(r) for r in dist)


def test_the_papers_map_in_the_format_is_exactly_todays_layout():
    coords, names, forward, branch, dist = _legacy_paper_layout()
    L = parse_map(PAPER_MAP)
    assert L == LAYOUT and L is not LAYOUT
    assert L.coords == coords and L.names == names  # the same cells, numbered the same way
    assert L.forward == forward and L.branch == branch  # the same successors
    assert L.dist == dist  # the same distances
    assert (L.n, L.n_stations, L.LD, L.UD) == (103, 4, 0, names.index("UD"))
    assert L.drop == tuple(names.index(f"D{i}") for i in range(1, 5))
    assert L.pick == tuple(names.index(f"P{i}") for i in range(1, 5))
    for a in range(L.n):  # next_move: forward preferred on ties, as before
        for b in range(L.n):
            if a != b:
                want = 0 if dist[forward[a]][b] == dist[a][b] - 1 else 1
                assert L.next_move[a][b] == want
    # writing and reading back is the identity, and so is the drawing
    assert parse_map(L.to_map()) == L
    assert L.to_map() == PAPER_MAP.split("\n", 1)[1]  # (PAPER_MAP starts with a comment line)
    assert get_layout("paper") is LAYOUT and AGVConfig().floor is LAYOUT


@pytest.mark.parametrize("k,gap,depth,cross", [(1, 2, 3, False), (2, 0, 1, False), (3, 1, 2, True), (5, 2, 3, True),
                                                (8, 2, 3, False), (8, 2, 3, True), (13, 3, 4, True), (32, 1, 1, False)])
def test_generated_loops_round_trip_and_have_the_stated_shape(k, gap, depth, cross):
    L = loop_layout(k, gap, depth, cross)
    assert parse_map(L.to_map()) == L and parse_map(loop_map(k, gap, depth, cross)) == L
    assert L.n_stations == k and L.limited_cycle() is None and L.LD == 0
    h, pitch = 2 * depth + 4, 4 + gap
    w = max(x for x, _ in L.coords) + 1
    n_cross = h - 1 if cross else 0
    assert L.n == 2 * (w - 1) + 2 * h + k * (2 * depth + 2) + n_cross
    if not cross:
        assert w == 9 + ((k + 1) // 2 - 1) * pitch
    for i in range(1, k + 1):
        J, R, D, P = (L.loc(f"{c}{i}") for c in "JRDP")
        assert L.branch[J] >= 0 and L.dist[D][P] == 3 and L.dist[J][R] == 3
        assert L.path(J, D)[0] == L.branch[J] and len(L.path(J, D)) == depth  # the spur's way in
    assert all(max(row) < 10**9 for row in L.dist)  # strongly connected
    assert L.dist[L.UD][L.LD] == h


def test_loop_map_of_8_stations_is_drawn_in_the_layout_docstring():
    from deepmaxq.envs.agv import layout as layout_module

    for line in loop_layout(8).ascii_map().splitlines():
        assert "    " + line in layout_module.__doc__
    assert loop_layout(8).n == 136 and loop_layout(8, cross=True).n == 145


SMALL = """\
# a ring with one station
LD>  >    J1>v >    R1>  v
^    .    v    .    ^    v
^    .    D1>  >    P1^  v
^    .    .    .    .    v
UD^  <    <    <    <    <
"""


def test_a_hand_written_map_and_its_numbering():
    L = parse_map(SMALL)
    assert L.n_stations == 1 and L.n == 18 + 5
    assert [L.name(v) for v in range(6)] == ["LD", "c1", "J1", "c3", "R1", "c5"]  # the loop first, from LD
    assert L.name(14) == "UD" and L.coords[17] == (0, 1)
    assert [L.name(v) for v in range(18, 23)] == ["c18", "D1", "c20", "P1", "c22"]  # then the spur
    assert L.dist[L.LD][L.drop[0]] == 4 and L.dist[L.drop[0]][L.pick[0]] == 2 and L.dist[L.pick[0]][L.UD] == 12
    cfg = AGVConfig(layout=SMALL, part_mix=[1.0], assembly_mean=[5.0], assembly_var=[1.0], congestion=True, n_agvs=3)
    assert cfg.n_machines == 1 and cfg.floor == L
    r = evaluate_rule(cfg, "fcfs", 500.0, seed=0)
    assert r["delivered"] > 10


@pytest.mark.parametrize("text,message", [
    ("LD> x\n", "is not a map token"),
    ("LD> >\n", "points at row 0, column 2, which is not a path cell"),
    ("LD> v\n", "'v' of a plain cell points at row 1"),
    (">\n", "'>' of a plain cell points at row 0, column 1, which is not a path cell"),
    ("> <\n", "the map has no LD"),
    ("LD> UD> D1> P1<\n", "must lead back to LD"),
    ("LD>>\n", "needs two different"),
    ("LD> D1v\n^   P1<\n", "the map has no UD"),
    ("LD> UDv\n^   D1<\n", "one D<i> and one P<i> each"),
    ("LD> UD> D2> P2v\n^   <   <   <\n", "numbered 1..M"),
    ("LD> UD> D1> P1v\n^   <   <   <\nD1\n", "D1 must be a cell"),
    ("LD> UD> D1> P1v\n^   <   <   <\n.   X>  X<\n", "used twice"),
    ("LD> UD> D1> P1v\n^   <   <   <\n.   >   <\n", "cannot be reached from LD"),
    ("LD> UD> D1v P1<\n^   .   >   ^\n", "must lead back to LD"),
    ("LD> UD> D1> P1v\n^   <   <   <v  v\n.   .   .   >   ^\n", "not strongly connected"),
])
def test_bad_maps_say_where_and_why(text, message):
    with pytest.raises(MapError, match=message):
        parse_map(text)
    with pytest.raises(EnvError, match="AGVConfig.layout"):
        AGVConfig(layout=text, part_mix=[1.0], assembly_mean=[1.0], assembly_var=[0.0])


def test_map_errors_name_row_column_and_text_line():
    """Rows skip comments and blank lines, so each error names the text line as well, the
    connectivity error too (it gave an unlabelled (column, row) pair)."""
    with pytest.raises(MapError, match=r"^row 0, column 1 \(line 3\): 'x' is not a map token"):
        parse_map("# my factory\n\nLD> x\n")
    with pytest.raises(MapError, match=r"no way from row 2, column 3 \(line 4\) to LD$"):
        parse_map("# a trap after P1\nLD> UD> D1> P1v\n^   <   <   <v  v\n.   .   .   >   ^\n")


@pytest.mark.parametrize("style", [">", ">-"])
def test_a_map_folded_into_one_line_says_so(style):
    """YAML's folded ``>`` joins a map's rows into one line; no guide path fits in one row."""
    folded = yaml.safe_load("layout: " + style + "\n" + "".join("  " + r + "\n" for r in PAPER_MAP.splitlines()))["layout"]
    with pytest.raises(MapError, match=r"the map is one line: in YAML write it as a \| block, not >"):
        get_layout(folded)


def test_layout_specs():
    assert get_layout("loop:8") is get_layout("loop:8") and get_layout("loop:8:cross:gap=2").n == 145
    assert get_layout("loop:3:depth=1:gap=0") == loop_layout(3, 0, 1)
    for bad in ("loop", "loop:x", "ring:4", "loop:4:wide", "Paper"):
        with pytest.raises(EnvError, match="unknown layout"):
            AGVConfig(layout=bad)
    with pytest.raises(EnvError, match="at most 64 stations"):
        AGVConfig(layout="loop:65")
    with pytest.raises(EnvError, match="AGVConfig.layout must be"):
        AGVConfig(layout=4)


# ------------------------------------------------------------------------------ config
def test_new_fields_default_to_the_papers_factory_and_stay_out_of_to_dict():
    c = AGVConfig()
    assert (c.layout, c.congestion, c.n_machines) == ("paper", False, 4)
    d = c.to_dict()
    assert "layout" not in d and "congestion" not in d  # states and checkpoints read as before
    assert AGVConfig(layout="paper", congestion=False) == c
    f = AGVConfig.factory8()
    assert f.to_dict()["layout"] == "loop:8:cross" and f.to_dict()["congestion"] is True
    assert AGVConfig.from_dict(f.to_dict()) == f
    assert AGVConfig.from_dict(json.loads(json.dumps(f.to_dict()))) == f


def test_vectors_have_one_entry_per_machine_of_the_layout():
    with pytest.raises(EnvError, match=r"AGVConfig.part_mix must be a list of 8 numbers \(one per part type / machine of layout 'loop:8'\)"):
        AGVConfig(layout="loop:8")
    c = AGVConfig(layout="loop:3", part_mix=[0.5, 0.25, 0.25], assembly_mean=[10, 20, 30], assembly_var=1.5)
    assert c.assembly_var == (1.5,) * 3 and c.n_machines == 3
    with pytest.raises(EnvError, match="AGVConfig.assembly_mean must be a list of 3"):
        AGVConfig(layout="loop:3", part_mix=[0.5, 0.25, 0.25], assembly_mean=[10, 20, 30, 40])
    with pytest.raises(EnvError, match="AGVConfig.congestion must be true or false"):
        AGVConfig(congestion="yes")
    with pytest.raises(EnvError, match="n_agvs must be an integer in"):
        AGVConfig(n_agvs=257)
    assert AGVConfig(n_agvs=256).n_agvs == 256


CYCLIC = """\
LD>  >    J1>v >    >    v
^    .    v    .    .    v
^    .    >    >    v    v
^    .    ^    .    v    v
^    .    ^    <    Q<v  v
^    .    .    .    D1>  P1v
UD^  <    <    <    <    <
"""


def test_congestion_is_refused_on_a_map_whose_path_cells_form_a_cycle():
    """A loop of ordinary cells that passes no deck or dock could fill up with AGVs that all
    wait for each other; such a map runs without congestion, not with."""
    L = parse_map(CYCLIC)
    cyc = L.limited_cycle()
    assert cyc and all(not L.unlimited[v] for v in cyc)
    assert all(L.forward[a] == b or L.branch[a] == b for a, b in zip(cyc, cyc[1:] + cyc[:1]))
    kw = dict(layout=CYCLIC, part_mix=[1.0], assembly_mean=[5.0], assembly_var=[1.0])
    AGVConfig(**kw)  # fine without congestion
    with pytest.raises(EnvError, match="AGVConfig.layout cannot be congested: its cells .* form a cycle"):
        AGVConfig(congestion=True, **kw)
    assert LAYOUT.limited_cycle() is None


def test_factory8_configs_are_the_factory8_config():
    from deepmaxq.domain import get_domain
    from deepmaxq.experiments.config import load_config

    dom = get_domain("agv")
    for rule in RULES:
        path = ROOT / "configs" / f"factory8_n16_congestion_{rule}.yaml"
        cfg = load_config(path)
        assert dom.parse_kwargs(cfg.env.kwargs).config == AGVConfig.factory8()
        raw = yaml.safe_load(path.read_text())
        assert raw["learner"] == {"name": "rule", "rule": rule} and raw["budget"] == {"sim_time": 5000}
    f = AGVConfig.factory8()
    assert all(getattr(f, k) == (tuple(v) if isinstance(v, tuple) else v) or k == "assembly_var" for k, v in FACTORY8.items())


def test_factory8_parameters_are_what_the_docstring_derives():
    f = AGVConfig.factory8()
    lam = [p / f.interarrival_mean for p in f.part_mix]
    mu = [1 / f.assembly_time_mean(i) for i in range(1, 9)]
    assert [x / y for x, y in zip(lam, mu)] == pytest.approx([0.9] * 8)  # every machine at 90 %
    lo, hi = f.interarrival_bounds
    assert (hi - lo) / math.sqrt(12) / f.interarrival_mean == pytest.approx(0.25)  # the paper's CV
    c = transport_cost(f)
    assert c == pytest.approx([32.8, 32.8, 43.2, 43.2, 43.2, 43.2, 32.8, 32.8])
    k_star = sum(a * b for a, b in zip(lam, c))
    assert k_star == pytest.approx(12.6667, abs=1e-4)
    bounds = {n: capacity_bound(AGVConfig.factory8(n_agvs=n)) for n in (4, 8, 12, 13, 16, 32)}
    assert bounds[4] == pytest.approx(4 / 32.8) and bounds[8] == pytest.approx(1 / 6 + (8 - 32.8 / 6) / 43.2)
    assert bounds[12] < 1 / 3 and bounds[13] == bounds[16] == bounds[32] == pytest.approx(1 / 3)
    L = f.floor
    trip = sum(p * L.dist[L.LD][d] for p, d in zip(f.part_mix, L.drop))
    assert trip == pytest.approx(25.4)
    mean_asm = sum(p * m for p, m in zip(f.part_mix, f.assembly_mean))
    assert (trip * f.travel_time + f.load_time + f.unload_time) / mean_asm == pytest.approx(0.75, abs=0.01)


# ------------------------------------------------------------------------------ M machines
def test_action_codes_keep_the_papers_meaning_for_any_number_of_machines():
    assert [n_actions(m) for m in (1, 4, 5, 8, 32)] == [8, 8, 9, 12, 36]
    assert [load_action(i) for i in range(1, 9)] == [2, 3, 4, 5, 8, 9, 10, 11]
    assert action_names(8)[:8] == ("FORWARD", "BRANCH", "LOAD1", "LOAD2", "LOAD3", "LOAD4", "UNLOAD", "WAIT")
    assert action_names(8)[8:] == ("LOAD5", "LOAD6", "LOAD7", "LOAD8")
    assert goto_base(4) == 8 and goto_base(8) == 12 and obs_index(8) == (2, 10, 18, 26)
    sim = AGVSim(AGVConfig.factory8(), seed=0)
    assert sim.n_actions == 12 and sim.goto(5) == 17 and sim.load_code(6) == 9
    two = AGVSim(AGVConfig(layout="loop:2", part_mix=[0.5, 0.5], assembly_mean=[5, 5], assembly_var=0.0), seed=0)
    two.reset()
    with pytest.raises(EnvError, match=r"LOAD3 is illegal: there is no machine 3 \(this factory has 2\)"):
        two.step({0: load_action(3)})


def _factory(k, rng, **kw):
    w = [rng.uniform(0.1, 1.0) for _ in range(k)]
    base = dict(layout=f"loop:{k}" + (":cross" if rng.random() < 0.5 else ""), part_mix=[x / sum(w) for x in w],
                assembly_mean=[rng.uniform(2.0, 20.0) for _ in range(k)], assembly_var=rng.uniform(0, 2),
                interarrival_mean=(mean := rng.uniform(0.5, 4.0)), interarrival_var=mean * mean / 12, buffer_capacity=rng.randint(1, 3), travel_time=rng.uniform(0.05, 0.5),
                load_time=rng.uniform(0.1, 3.0), unload_time=rng.uniform(0.1, 3.0), warehouse_capacity=rng.randint(2, 6))
    base.update(kw)
    return AGVConfig(**base)


def recount(sim):
    """Conservation and capacities from the public state (independently of invariant_violations)."""
    c, m = sim.config, sim.n_machines
    carried = sum(1 for j in range(sim.n_agents) if sim.load(j) != 0)
    waiting = sum(sim.wh_items) + sum(sim.wh_out)
    buffered = sum(sim.in_items) + sum(sim.out_items) + sum(sim.out_res)
    assert sim.arrived == waiting + carried + buffered + sum(sim.busy) + sim.delivered + sim.lost
    assert sum(sim.arrived_by_type) == sim.arrived and len(sim.wh_items) == m
    for i in range(m):
        assert 0 <= sim.wh_items[i] + sim.wh_out[i] <= c.warehouse_capacity
        assert 0 <= sim.in_items[i] + sim.in_inc[i] <= c.buffer_capacity
        assert 0 <= sim.out_items[i] + sim.out_res[i] <= c.buffer_capacity
    assert sim.invariant_violations() == []


def busy_random(rng, sim):
    """Loads/unloads when it can, else moves (branching half the time) or waits."""
    work_codes = [load_action(i) for i in range(1, sim.n_machines + 1)] + [UNLOAD]

    def act(d):
        work = [a for a in work_codes if d.mask[a]]
        if work and rng.random() < 0.9:
            return rng.choice(work)
        if rng.random() < 0.05:
            return WAIT
        if rng.random() < 0.1:
            return sim.goto(rng.choice([t for t in range(sim.layout.n) if t != d.obs[0]]))
        return BRANCH if d.mask[BRANCH] and rng.random() < 0.5 else FORWARD

    return act


@pytest.mark.parametrize("k", [1, 2, 3, 5, 8, 11])
def test_random_runs_on_generated_factories_conserve_and_masks_are_exact(k):
    rng = random.Random(k)
    cfg = _factory(k, rng, n_agvs=rng.randint(1, 6))
    sim, probe = AGVSim(cfg, seed=k), AGVSim(cfg, seed=k)
    act = busy_random(rng, sim)
    nvec = obs_nvec(cfg)
    ds = sim.reset()
    t = 0.0
    for step in range(3000):
        d = ds[0]
        assert len(d.obs) == 2 + 3 * k and all(0 <= x < n for x, n in zip(d.obs, nvec))
        assert d.mask.shape == (n_actions(k),) and sim.time >= t
        t = sim.time
        if step % 150 == 0:  # the mask is exactly what step accepts
            assert_mask_exact(sim, probe, d, n_actions(k))
        ds = sim.step({d.agent: act(d)})
        if step % 50 == 0:
            recount(sim)
    recount(sim)
    assert sim.delivered > 0 and set(sim.delivered_by_type) != {0}


def test_the_hierarchy_over_m_machines():
    for m in (1, 3, 8):
        cfg = AGVConfig.factory8() if m == 8 else _factory(m, random.Random(m))
        h = agv_hierarchy(cfg)
        root = h.nodes[h.root]
        drive_on = ["DriveOn"] if cfg.congestion else []  # an idle AGV on a congested lane drives on
        assert [s.label for s in root.slots] == list(top_level(m)) + drive_on and len(root.slots) == 2 * m + 1 + len(drive_on)
        assert {n.action for n in h.primitives} == {FORWARD, BRANCH, UNLOAD, WAIT} | {load_action(i) for i in range(1, m + 1)}
        for t in nav_targets(m):
            assert h.by_name[f"Nav({t})"].slots[0].label == "Forward"
        assert [s.label for s in h.by_name[f"DM{m}"].slots] == ["NavLoad", f"Load{m}", f"NavPut{m}", "Unload"]
    assert top_level(4) == ("DM1", "DM2", "DM3", "DM4", "DA1", "DA2", "DA3", "DA4", "Wait")
    s = (0, 0) + (0,) * 8 + (0,) * 8 + (0,) * 7 + (1,)  # 8 machines: a part 8 in the warehouse
    assert dm_available(s, 8, 3) and not dm_available(s, 7, 3) and not da_available(s, 8)
    assert da_available((0, 16) + (0,) * 24, 8)  # carrying assembly 8 (load code 8 + 8)


@pytest.mark.parametrize("congestion", [False, True])
def test_hierarchy_primitives_are_the_simulators_mask_with_8_machines(congestion):
    cfg = AGVConfig.factory8(congestion=congestion, n_agvs=6)
    h = agv_hierarchy(cfg)
    sim = AGVSim(cfg, seed=3)
    rng = random.Random(3)
    act = busy_random(rng, sim)
    ds = sim.reset()
    free = cfg.floor.unlimited
    for _ in range(3000):
        d = ds[0]
        for n in h.primitives:
            if n.name in ("Wait", "DriveOn"):  # Root's choices for an idle AGV (test_agv_hierarchy)
                if n.can_start(d.obs):
                    assert d.mask[n.action] and (n.name == "Wait") == (free[d.obs[0]] or not congestion)
            else:
                assert n.can_start(d.obs) == bool(d.mask[n.action]), (n.name, d.obs)
        ds = sim.step({d.agent: act(d)})


def test_faces_over_8_machines():
    import warnings

    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import api_test

    from deepmaxq.envs.agv.faces import AGVAECEnv, AGVGymEnv

    env = AGVAECEnv(AGVConfig.factory8(n_agvs=5), horizon=60.0, seed=0)
    assert env.observation_space("agv_0").shape == (26,) and env.action_space("agv_0").n == 12
    assert list(env.observation_space("agv_0").nvec[:2]) == [145, 17]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        api_test(env, num_cycles=300)
        check_env(AGVGymEnv(AGVConfig.factory8(n_agvs=1), horizon=100.0, illegal_action="wait"))
    env.reset(seed=1)
    assert env.state().shape == (2 * 5 + 24,)


def test_torchrl_face_over_8_machines():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from deepmaxq.envs.agv.torchrl_face import AGVTorchRLEnv

    for actions, n in (("subtask", 17), ("primitive", 12)):
        env = AGVTorchRLEnv(AGVConfig.factory8(n_agvs=3), actions=actions, horizon=80.0)
        assert env.n_act == n
        check_env_specs(env)


# ------------------------------------------------------------------------------ the bound
def _legacy_bound(cfg):
    """The capacity bound as bound.py computed it for four machines on the paper's map (git fb35b2c)."""
    d, L = LAYOUT.dist, LAYOUT
    loads = [L.LD, *L.pick]
    c = [2 * (cfg.load_time + cfg.unload_time) + cfg.travel_time * (d[L.LD][L.drop[i]] + min(d[L.drop[i]][y] for y in loads)
                                                                     + d[L.pick[i]][L.UD] + min(d[L.UD][y] for y in loads))
         for i in range(4)]
    cap = [min(p / cfg.interarrival_mean, 1.0 / cfg.assembly_time_mean(i + 1)) for i, p in enumerate(cfg.part_mix)]
    budget, x = float(cfg.n_agvs), [0.0] * 4
    for i in sorted(range(4), key=lambda k: (c[k], k)):
        x[i] = min(cap[i], budget / c[i])
        budget -= x[i] * c[i]
    return sum(x)


@settings(max_examples=60, deadline=None)
@given(regime=st.sampled_from(["fast", "slow"]), n=st.integers(1, 40), tt=st.floats(0.01, 2.0),
       load=st.floats(0.01, 10.0), mean=st.floats(0.5, 10.0), mix=st.lists(st.floats(0.01, 1.0), min_size=4, max_size=4))
def test_the_bound_for_m_machines_is_todays_on_the_papers_map(regime, n, tt, load, mean, mix):
    cfg = AGVConfig(regime=regime, n_agvs=n, travel_time=tt, load_time=load, interarrival_mean=mean,
                    interarrival_var=mean * mean / 12, part_mix=[x / sum(mix) for x in mix])
    assert capacity_bound(cfg) == _legacy_bound(cfg)
    assert capacity_bound(cfg.__class__(**{**cfg.__dict__, "congestion": True})) == capacity_bound(cfg)


def test_the_bound_honours_an_explicit_layout():
    """``layout=`` bounds the config on that guide path, the paper's map included (passing it was
    read as "the config's own"); None is the config's own; a station count that differs is refused."""
    loop = AGVConfig.slow(layout="loop:4", n_agvs=2)
    assert capacity_bound(loop, layout=LAYOUT) == capacity_bound(AGVConfig.slow(n_agvs=2)) != capacity_bound(loop)
    assert capacity_bound(loop, layout=None) == capacity_bound(loop) == capacity_bound(AGVConfig.slow(n_agvs=2), get_layout("loop:4"))
    with pytest.raises(ValueError, match="layout has 3 stations but the config 4 machines"):
        capacity_bound(AGVConfig.slow(), layout=get_layout("loop:3"))


def test_the_bound_on_a_loop_is_tight_for_one_agv_cycling_one_type():
    cfg = AGVConfig(layout="loop:5:cross", n_agvs=1, part_mix=[1.0, 0, 0, 0, 0], interarrival_mean=0.5,
                    interarrival_var=0.01, assembly_mean=[0.2, 9, 9, 9, 9], assembly_var=0.0, assembly_min=0.1)
    L = cfg.floor
    c1 = transport_cost(cfg)[0]
    moves = L.dist[L.LD][L.drop[0]] + 3 + L.dist[L.pick[0]][L.UD] + L.dist[L.UD][L.LD]
    assert c1 == pytest.approx(2 * (cfg.load_time + cfg.unload_time) + cfg.travel_time * moves)
    sim = AGVSim(cfg, seed=0, horizon=3000.0)
    plan = [load_action(1), sim.goto(L.drop[0]), UNLOAD, sim.goto(L.pick[0]), load_action(1), sim.goto(L.UD), UNLOAD, sim.goto(L.LD)]
    k = iter(range(10**9))
    sim.reset()
    sim.step({0: WAIT})
    sim.run_policy(lambda j, loc, ld: plan[next(k) % len(plan)])
    assert abs(sim.delivered - 3000.0 / c1) <= 1 and sim.throughput() <= capacity_bound(cfg) + 1e-12


def test_the_bound_is_monotone_in_the_fleet_on_factory8_and_reports_congestion():
    b = [capacity_bound_details(AGVConfig.factory8(n_agvs=n)) for n in range(1, 20)]
    assert all(x["capacity_bound"] <= y["capacity_bound"] + 1e-15 for x, y in zip(b, b[1:]))
    assert b[0]["congestion"] and b[3]["transport_binds"] and not b[15]["transport_binds"]


# ------------------------------------------------------------------------------ rules over M machines
@pytest.mark.parametrize("k,rule", [(1, "fcfs"), (3, "hqf"), (6, "nsf"), (8, "fcfs"), (10, "hqf"), (12, "nsf")])
def test_rules_on_generated_factories(k, rule):
    rng = random.Random(10 * k)
    cfg = _factory(k, rng, n_agvs=rng.randint(1, 8))
    sim = AGVSim(cfg, seed=k, horizon=1500.0)
    drv = RuleDriver(sim, rule)
    ds = sim.reset()
    cap = cfg.buffer_capacity
    while not sim.done:
        d = ds[0]
        was_idle = drv.plan[d.agent] < 0
        a = drv.act(d)
        p = drv.plan[d.agent]
        if was_idle and p >= 0:
            assert dm_available(d.obs, p + 1, cap) if p < k else da_available(d.obs, p - k + 1)
        assert a >= sim.goto(0) or d.mask[a]
        ds = sim.step({d.agent: a})
    recount(sim)
    noise = 4 * math.sqrt(1500.0 / cfg.interarrival_mean) / 1500.0
    assert 0 < sim.throughput() <= capacity_bound(cfg) + noise
    assert drv.subtask(0) is None or drv.subtask(0)[:2] in ("DM", "DA")


@pytest.mark.parametrize("rule", RULES)
def test_run_policy_is_the_step_loop_under_congestion(rule):
    cfg = AGVConfig.factory8(n_agvs=12)
    states = []
    for fast in (True, False):
        sim = AGVSim(cfg, seed=4, horizon=800.0)
        run_rule(sim, rule, macro=True, fast=fast)
        states.append(sim.get_state())
    assert states[0] == states[1]
    sim = AGVSim(cfg, seed=4, horizon=800.0)
    run_rule(sim, rule, macro=False)
    recount(sim)
    assert sim.delivered > 50


def test_nsf_counts_the_queues_on_a_route_only_with_congestion():
    """select() on a hand-made shop: assemblies wait at P1 (2 moves away) and P2 (3 moves); NSF
    takes P1 -- unless AGVs queue on the way to it (2 moves each)."""
    from types import SimpleNamespace

    shop = SimpleNamespace(wh_items=[0, 0], wh_times=[deque(), deque()], in_items=[0, 0], in_inc=[0, 0],
                           out_items=[1, 1], out_times=[deque([5]), deque([9])])
    dist = [[0, 2, 3], [0, 0, 0], [0, 0, 0]]  # from cell 0: P1 = cell 1 is 2 moves away, P2 = cell 2 is 3
    args = (2, shop, 3, 0, Claims(2), dist, 0, (1, 2))
    assert select(*args) == 2  # DA1
    assert select(*args, queued=lambda a, b: 3 if b == 1 else 0) == 3  # DA2
    assert select(0, *args[1:], queued=lambda a, b: 3 if b == 1 else 0) == 2  # FCFS: the older request
    # the driver's count is the AGVs standing on the route that wait for their next cell
    cfg = AGVConfig.factory8(n_agvs=32)
    sim = AGVSim(cfg, seed=0, horizon=400.0)
    drv = RuleDriver(sim, "nsf")
    ds = sim.reset()
    seen = 0
    L = sim.layout
    while not sim.done:
        d = ds[0]
        for b in (L.LD, L.pick[2]):
            cells = set(L.path(d.obs[0], b))
            want = sum(1 for j in range(32) if sim.held_cell(j) in cells and sim.waiting_for_cell(j) is not None)
            assert drv._queued_on_route(d.obs[0], b) == 2 * want
            seen += want
        ds = sim.step({d.agent: drv.act(d)})
    assert seen > 0
    assert RuleDriver(AGVSim(AGVConfig.factory8(congestion=False)), "nsf")._queued is None


# ------------------------------------------------------------------------------ congestion
def _cfg1(**kw):
    """One machine, no arrivals for 1000 s, so nothing but the AGVs changes."""
    return AGVConfig(layout="loop:1", part_mix=[1.0], assembly_mean=[5.0], assembly_var=0.0, interarrival_mean=1000.0,
                     interarrival_var=0.0, travel_time=0.5, wait_time=2.0, congestion=True, **kw)


def test_an_agv_behind_another_waits_until_the_cell_is_left():
    sim = AGVSim(_cfg1(n_agvs=3), seed=0)
    (d,) = sim.reset()
    L = sim.layout
    c1 = L.forward[L.LD]
    c2, c3 = L.forward[c1], L.forward[L.forward[c1]]
    for j in range(3):  # all three leave LD forward at t = 0: one sets off into c1, two queue for it
        assert d.agent == j and sim.time == 0.0
        (d,) = sim.step({j: FORWARD})
    assert d.agent == 0 and d.obs[0] == c1 and d.tau == 0.5  # the first arrives after one move
    assert sim.waiting_for_cell(1) == c1 == sim.waiting_for_cell(2) and sim.held_cell(1) == L.LD
    assert sim.held_cells(0) == (c1,) and sim.held_cells(1) == ()  # (LD is unlimited: not held)
    (d,) = sim.step({0: WAIT})  # it parks on c1 for wait_time: the others keep waiting
    assert "waiting to enter" in sim.render()
    assert d.agent == 0 and sim.time == 2.5 and d.events == frozenset()
    (d,) = sim.step({0: FORWARD})  # it drives on: c1 is free only once it is fully in c2
    assert d.agent == 0 and sim.time == 3.0
    assert sim.waiting_for_cell(1) is None and sim.held_cell(1) == c1 and sim.waiting_for_cell(2) == c1
    (d,) = sim.step({0: FORWARD})
    assert d.agent == 0 and sim.time == 3.5  # AGV 1 reaches c1 at the same instant, released after AGV 0
    assert sim.held_cells(0) == (c3,) and sim.held_cells(1) == (c1,)
    (d,) = sim.step({0: FORWARD})
    assert sim.held_cells(0) == (c3, L.forward[c3])  # driving: the cell it leaves and the one it enters
    lines, width = sim.render().splitlines(), len(L.grid()[0][0]) + 1
    x, y = L.coords[c3]  # the map draws it where its status line says it is
    assert lines[y][x * width:].startswith("@0") and f"AGV 0  at {L.name(c3)} " in sim.render()
    assert d.agent == 1 and sim.time == 3.5 and d.tau == 3.5 and d.events == {f"arrived:{L.name(c1)}"}
    assert sim.waiting_for_cell(2) == c1  # AGV 1 stands on c1 now
    recount(sim)


def test_a_lane_keeps_one_free_cell_between_agvs_and_a_goto_is_driven_cell_by_cell():
    sim = AGVSim(_cfg1(n_agvs=4), seed=0, horizon=100.0)
    L = sim.layout
    target = L.drop[0]
    ds = sim.reset()
    arrived = {}
    while not sim.done:
        d = ds[0]
        if d.obs[0] == target:
            arrived.setdefault(d.agent, sim.time)
            ds = sim.step({d.agent: WAIT})
        else:
            ds = sim.step({d.agent: sim.goto(target)})
        assert sim.invariant_violations() == []
    moves = L.dist[L.LD][target] * 0.5
    # one behind the other, two travel times apart: a cell is free once the AGV ahead is in the next
    assert [arrived[j] for j in range(4)] == pytest.approx([moves + 1.0 * j for j in range(4)])


def test_unlimited_cells_hold_any_number_and_congestion_off_lets_agvs_share():
    for congestion in (True, False):
        sim = AGVSim(AGVConfig.factory8(n_agvs=32, congestion=congestion), seed=0, horizon=30.0)
        run_rule(sim, "fcfs")
        held = [sim.held_cell(j) for j in range(32)]
        limited = [c for j in range(32) for c in sim.held_cells(j)]
        assert len(limited) == len(set(limited)) and (limited or not congestion)
        assert len(held) > len(set(held))  # some share: the decks (and any cell without congestion)
        recount(sim)


def test_a_wait_for_cycle_would_be_reported():
    """The checker is not vacuous: two AGVs made to wait for each other's cells (a state the
    simulator cannot reach) are reported as a deadlock."""
    sim = AGVSim(_cfg1(n_agvs=2), seed=0)
    sim.reset()
    a = sim.layout.forward[sim.layout.LD]
    b = sim.layout.forward[a]
    sim._cell[:] = [a, b]
    sim._tail[:] = [-1, -1]
    sim._loc[:] = [a, b]
    sim._occ[a], sim._occ[b] = 0, 1
    sim._hop[:] = [b, a]
    sim._op[:] = [1, 1]
    sim._ready.clear()
    sim._queue[b].append(0)
    sim._queue[a].append(1)
    sim._nblk[a] = sim._nblk[b] = 1
    assert sim.wait_for_cycle() == [0, 1]
    assert any("deadlock" in v for v in sim.invariant_violations())


def test_congested_checkpoints_resume_exactly():
    cfg = AGVConfig.factory8(n_agvs=20)
    sim = AGVSim(cfg, seed=2, horizon=1500.0)
    ds = sim.reset()
    drv = RuleDriver(sim, "nsf")
    k = 0
    while k < 1000 or not any(sim.waiting_for_cell(j) is not None for j in range(20)):  # a moment with queues
        ds = sim.step({ds[0].agent: drv.act(ds[0])})
        k += 1
    state = json.loads(json.dumps(sim.get_state()))
    assert "_queue" in state and "_queue" not in AGVSim(AGVConfig(), seed=0).get_state()
    twin = AGVSim(cfg, seed=99, horizon=1500.0)
    twin.set_state(state)
    rng_a, rng_b = random.Random(1), random.Random(1)
    da, db = ds[0], ds[0]
    for _ in range(2000):
        if sim.done:
            break
        a = busy_random(rng_a, sim)(da)
        assert busy_random(rng_b, twin)(db) == a
        (da,), (db,) = sim.step({da.agent: a})[:1], twin.step({db.agent: a})[:1]
        assert da.obs == db.obs and da.tau == db.tau
    assert sim.get_state() == twin.get_state()


def _liveness_run(cfg, seed, rule, horizon, check_every=25, max_events=None):
    """A rule-driven congested run, checked after every step; returns its events. Liveness: every
    AGV keeps deciding (a deadlocked one would stop for the rest of the run): no AGV goes a third
    of the run without a decision. ``max_events``: stop there (bounds a test's time whatever
    the draw); a run so cut is checked over the time it ran, and a deadlock would also show as
    a wait-for cycle (``invariant_violations``) before that."""
    sim = AGVSim(cfg, seed=seed, horizon=horizon)
    drv = RuleDriver(sim, rule, macro=seed % 3 != 0)
    last = [0.0] * cfg.n_agvs
    gap = 0.0
    ds = sim.reset()
    k = 0
    while True:
        for d in ds:
            gap = max(gap, sim.time - last[d.agent])
            last[d.agent] = sim.time
        if sim.done or (max_events is not None and sim.n_events >= max_events):
            break
        limited = [c for j in range(cfg.n_agvs) for c in sim.held_cells(j)]
        assert len(limited) == len(set(limited)), "two AGVs on one path cell"
        k += 1
        if k % check_every == 0:
            assert sim.invariant_violations() == []
        d = ds[0]
        ds = sim.step({d.agent: drv.act(d)})
    recount(sim)
    gap = max(gap, *(sim.time - t for t in last))  # and since each AGV's last decision
    span = horizon if sim.done else max(sim.time, 300.0)  # a cut run: at least 100 s (gaps of 59 s were seen in 600 s runs)
    assert gap < span / 3, f"an AGV went {gap:.0f} s of {sim.time:.0f} without deciding"
    return sim.n_events


@st.composite
def congested_factories(draw, max_agvs: int = 40, factory8: bool = False):
    """Congested factories: the paper's map or a generated loop (``factory8``: or the scaled
    factory itself), random fleets and shop parameters."""
    spec = draw(st.sampled_from(["paper", "loop", "factory8"] if factory8 else ["paper", "loop"]))
    if spec == "factory8":
        return AGVConfig.factory8(n_agvs=draw(st.integers(1, max_agvs)))
    if spec == "loop":
        k = draw(st.integers(1, 10))
        spec = f"loop:{k}:gap={draw(st.integers(0, 3))}:depth={draw(st.integers(1, 4))}" + (":cross" if draw(st.booleans()) else "")
    else:
        k = 4
    w = [draw(st.floats(0.05, 1.0)) for _ in range(k)]
    mean = draw(st.floats(0.3, 5.0))
    return AGVConfig(
        layout=spec, congestion=True, n_agvs=draw(st.integers(1, max_agvs)), part_mix=[x / sum(w) for x in w],
        assembly_mean=[draw(st.floats(0.5, 30.0)) for _ in range(k)], assembly_var=draw(st.floats(0.0, 3.0)),
        interarrival_mean=mean, interarrival_var=draw(st.floats(0.0, 1.0)) * mean * mean / 3,
        buffer_capacity=draw(st.integers(1, 3)), warehouse_capacity=draw(st.integers(1, 8)),
        travel_time=draw(st.floats(0.05, 1.0)), load_time=draw(st.floats(0.05, 4.0)), unload_time=draw(st.floats(0.05, 4.0)),
        wait_time=draw(st.floats(0.1, 3.0)),
    )


def _random_run(cfg, seed, n, check_every=20):
    """Random moves, gotos and waits for ``n`` decisions, checked after every one (AGVs parked
    on path cells block those behind them -- the policy's choice -- but never into a cycle:
    ``invariant_violations`` runs the wait-for-cycle check); returns its events."""
    sim = AGVSim(cfg, seed=seed, horizon=2000.0)
    act = busy_random(random.Random(seed), sim)
    ds = sim.reset()
    for k in range(n):
        if sim.done:
            break
        limited = [c for j in range(cfg.n_agvs) for c in sim.held_cells(j)]
        assert len(limited) == len(set(limited)), "two AGVs on one path cell"
        if k % check_every == 0:
            assert sim.invariant_violations() == []
        ds = sim.step({ds[0].agent: act(ds[0])})
    recount(sim)  # nothing created or lost, every store within capacity
    return sim.n_events


def _count_property(body, max_examples: int, **strategies) -> tuple[int, int]:
    """Hypothesis over ``strategies``: ``body(**example)`` checks one run and returns the
    simulator events it covered; returns (examples run, events covered in all)."""
    seen = {"runs": 0, "events": 0}

    @settings(max_examples=max_examples, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(**strategies)
    def prop(**example):
        seen["events"] += body(**example)
        seen["runs"] += 1

    prop()
    return seen["runs"], seen["events"]


SEEDS = st.integers(0, 2**31)


def test_congestion_never_shares_a_cell_nor_deadlocks_under_the_rules():
    """25 hypothesis draws of layout, fleet, shop and seed, each a 600 s rule-driven run (cut at
    10,000 events, so that a draw of 40 AGVs on fast travel cannot take a minute) checked after
    every decision (no shared path cell; every 25: conservation, capacities, no wait-for cycle or
    lost wake-up; at the end: recount, and every AGV kept deciding). The events covered are
    counted; the floor is well below what 25 draws give -- the slow test below asserts 1e5+."""
    runs, events = _count_property(lambda cfg, seed, rule: _liveness_run(cfg, seed, rule, 600.0, max_events=10_000), 25,
                                   cfg=congested_factories(), seed=SEEDS, rule=st.sampled_from(RULES))
    print(f"rules: {runs} draws, {events:,} events")
    assert runs >= 20 and events >= 10_000, (runs, events)


def test_congestion_never_shares_a_cell_nor_forms_a_cycle_under_random_policies():
    runs, events = _count_property(_random_run, 25, cfg=congested_factories(), seed=SEEDS, n=st.integers(100, 1500))
    print(f"random policies: {runs} draws, {events:,} events")
    assert runs >= 20 and events >= 2_500, (runs, events)


@pytest.mark.slow
def test_congestion_properties_over_1e5_events_of_hypothesis_draws():
    """The two properties above at 1e5+ events each, counted: hypothesis over the paper's map,
    generated loops and factory8 itself, fleets of 1-48 AGVs, shop parameters and seeds."""
    runs, events = _count_property(lambda cfg, seed, rule: _liveness_run(cfg, seed, rule, 1500.0, max_events=50_000), 120,
                                   cfg=congested_factories(max_agvs=48, factory8=True), seed=SEEDS,
                                   rule=st.sampled_from(RULES))
    print(f"rules: {runs} draws, {events:,} events")
    assert runs >= 100 and events >= 100_000, (runs, events)
    runs, events = _count_property(_random_run, 120, cfg=congested_factories(max_agvs=48, factory8=True), seed=SEEDS,
                                   n=st.integers(1000, 5000))
    print(f"random policies: {runs} draws, {events:,} events")
    assert runs >= 100 and events >= 100_000, (runs, events)


def test_congested_runs_of_over_1e5_events_on_generated_factories():
    rng = random.Random(2024)
    total = 0
    for i in range(12):
        k = rng.randint(1, 10)
        cfg = _factory(k, rng, n_agvs=rng.randint(2, 36), congestion=True)
        total += _liveness_run(cfg, i, RULES[i % 3], horizon=1500.0, check_every=100)
    assert total > 100_000


@pytest.mark.slow
def test_congested_runs_of_over_a_million_events():
    rng = random.Random(7)
    total = 0
    for i in range(40):
        k = rng.choice([1, 2, 4, 8, 12, 16])
        cfg = _factory(k, rng, n_agvs=rng.choice([4, 8, 16, 32, 48]), congestion=True)
        total += _liveness_run(cfg, 100 + i, RULES[i % 3], horizon=5000.0, check_every=200)
    for seed in range(6):
        cfg = AGVConfig.factory8(n_agvs=(8, 16, 32)[seed % 3])
        total += _liveness_run(cfg, seed, RULES[seed % 3], horizon=20000.0, check_every=500)
    assert total > 1_000_000


def test_the_papers_factory_runs_as_before_with_the_new_fields_spelled_out():
    """(The golden hashes of tests/test_agv_bench.py pin it bit for bit; this pins the equality.)"""
    a = AGVSim(AGVConfig.slow(), seed=3, horizon=1000.0)
    b = AGVSim(AGVConfig.slow(layout="paper", congestion=False), seed=3, horizon=1000.0)
    for s in (a, b):
        run_rule(s, "nsf")
    assert a.get_state() == b.get_state()
    assert np.array_equal(a.action_mask(0), b.action_mask(0))
