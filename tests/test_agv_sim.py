"""The AGV simulator core: conservation, capacities, time, determinism, dynamics, errors, checkpoints.

The checks here are written from the public state and the Decisions, independently of the
simulator's own ``invariant_violations`` (which is checked as well).
"""

import json
import math
import random

import numpy as np
import pytest

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.layout import LAYOUT
from deepmaxq.envs.agv.sim import (
    BRANCH,
    FORWARD,
    GOTO,
    LOAD1,
    N_ACTIONS,
    OBS_LEN,
    UNLOAD,
    WAIT,
    AGVSim,
    Decision,
    assembly,
    goto,
    obs_nvec,
    part,
)
from deepmaxq.errors import EnvError

LD, UD = LAYOUT.LD, LAYOUT.UD


# ------------------------------------------------------------------------------------ helpers
def busy_policy(rng: random.Random, p_work: float = 0.9, p_wait: float = 0.05):
    """A random policy that loads/unloads when it can (so parts flow), else moves or waits."""

    def act(d: Decision) -> int:
        m = d.mask
        work = [a for a in range(LOAD1, UNLOAD + 1) if m[a]]
        if work and rng.random() < p_work:
            return rng.choice(work)
        if rng.random() < p_wait:
            return WAIT
        return BRANCH if m[BRANCH] and rng.random() < 0.5 else FORWARD

    return act


def shop_check(sim: AGVSim) -> None:
    """Conservation and capacities, recounted from the public state."""
    c = sim.config
    carried = sum(1 for j in range(sim.n_agents) if sim.load(j) != 0)
    waiting = sum(sim.wh_items) + sum(sim.wh_out)
    buffered = sum(sim.in_items) + sum(sim.out_items) + sum(sim.out_res)
    in_machines = sum(sim.busy)
    assert sim.arrived == waiting + carried + buffered + in_machines + sim.delivered + sim.lost
    for i in range(4):
        assert 0 <= sim.wh_items[i] + sim.wh_out[i] <= c.warehouse_capacity
        assert 0 <= sim.in_items[i] + sim.in_inc[i] <= c.buffer_capacity
        assert 0 <= sim.out_items[i] + sim.out_res[i] <= c.buffer_capacity
        assert min(sim.wh_items[i], sim.wh_out[i], sim.in_items[i], sim.in_inc[i], sim.out_items[i], sim.out_res[i]) >= 0
    assert sim.invariant_violations() == []


class DynamicsChecker:
    """Checks each agent's consecutive Decisions against the model: where it went, what it carries,
    how long the action took, what events it reported, and that time never goes back."""

    def __init__(self, sim: AGVSim):
        self.sim = sim
        self.c = sim.config
        self.last: dict[int, tuple] = {}  # agent -> (decision, action, time)
        self.t = 0.0
        self.n = 0
        self.loaded = [0] * 9
        self.unloaded = [0] * 9

    def see(self, d: Decision) -> None:
        sim, c = self.sim, self.c
        assert sim.time >= self.t - 1e-12, "time went back"
        self.t = sim.time
        assert isinstance(d.obs, tuple) and len(d.obs) == OBS_LEN and all(type(x) is int for x in d.obs)
        assert all(0 <= x < n for x, n in zip(d.obs, obs_nvec(c)))
        assert d.mask.dtype == np.int8 and d.mask.shape == (N_ACTIONS,) and d.mask[FORWARD] == 1 and d.mask[WAIT] == 1
        assert d.tau >= 0 and math.isclose(d.discount, math.exp(-c.beta * d.tau), rel_tol=1e-12)
        self.n += 1
        prev = self.last.get(d.agent)
        if prev is None or "horizon" in d.events:
            return
        p, a, t0 = prev
        assert abs(d.tau - (sim.time - t0)) < 1e-9
        loc0, ld0, loc, ld = p.obs[0], p.obs[1], d.obs[0], d.obs[1]
        tol = 1e-6 + 1e-9 * sim.time
        if a in (FORWARD, BRANCH) or a >= GOTO:
            want = LAYOUT.forward[loc0] if a == FORWARD else LAYOUT.branch[loc0] if a == BRANCH else a - GOTO
            assert loc == want and ld == ld0
            steps = 1 if a < GOTO else LAYOUT.dist[loc0][want]
            assert abs(d.tau - steps * c.travel_time) < tol
            assert d.events == {f"arrived:{LAYOUT.name(loc)}"}
        elif a == WAIT:
            assert loc == loc0 and ld == ld0
            assert d.tau <= c.wait_time + tol
            if d.events == {"woke"}:
                assert d.tau > 0
            else:
                assert d.events == frozenset() and abs(d.tau - c.wait_time) < tol
        elif LOAD1 <= a < LOAD1 + 4:
            i = a - LOAD1 + 1
            assert ld0 == 0 and loc == loc0 and abs(d.tau - c.load_time) < tol
            if loc0 == LD:
                assert ld == part(i) and d.events == {f"loaded_part:{i}"}
            else:
                assert loc0 == LAYOUT.pick[i - 1] and ld == assembly(i) and d.events == {f"loaded_assembly:{i}"}
        elif a == UNLOAD:
            assert ld == 0 and loc == loc0 and abs(d.tau - c.unload_time) < tol
            if ld0 <= 4:
                assert loc0 == LAYOUT.drop[ld0 - 1] and d.events == {f"unloaded_part:{ld0}"}
            else:
                assert loc0 == UD and d.events == {f"delivered_assembly:{ld0 - 4}"}

    def acted(self, d: Decision, a: int) -> None:
        self.last[d.agent] = (d, a, self.sim.time)


def drive(sim: AGVSim, act, n_steps: int, check_every: int = 1, checker: DynamicsChecker | None = None):
    ds = sim.reset()
    chk = checker or DynamicsChecker(sim)
    for k in range(n_steps):
        assert len(ds) == 1
        d = ds[0]
        chk.see(d)
        a = act(d)
        chk.acted(d, a)
        ds = sim.step({d.agent: a})
        if k % check_every == 0:
            shop_check(sim)
        if sim.done:
            break
    shop_check(sim)
    return chk


# ------------------------------------------------------------------------------------ the API
def test_reset_releases_every_agent_at_time_zero_one_at_a_time():
    sim = AGVSim(AGVConfig(), seed=0)
    with pytest.raises(EnvError, match="call reset"):
        sim.step({0: WAIT})
    ds = sim.reset()
    seen = []
    for _ in range(4):
        (d,) = ds
        assert isinstance(d, Decision) and sim.time == 0.0 and d.tau == 0.0 and d.reward == 0.0
        assert d.obs == (LD, 0) + (0,) * 12 and d.events == frozenset()
        assert d.mask.tolist() == [1, 0, 0, 0, 0, 0, 0, 1]
        seen.append(d.agent)
        ds = sim.step({d.agent: FORWARD})
    assert seen == [0, 1, 2, 3]
    assert sim.time == pytest.approx(0.1)


def test_random_runs_conserve_parts_respect_capacities_and_the_dynamics():
    total_events = 0
    for seed in range(4):
        cfg = AGVConfig(buffer_capacity=1 + seed % 3, warehouse_capacity=2 + seed, reward=("team", "own")[seed % 2])
        sim = AGVSim(cfg, seed=seed)
        drive(sim, busy_policy(random.Random(seed)), 6000, check_every=7)
        total_events += sim.n_events
        assert sim.delivered > 0 and sim.lost > 0  # parts flowed through and the warehouse overflowed
    assert total_events > 20_000


def test_rule_free_long_random_run_slow_regime():
    sim = AGVSim(AGVConfig.slow(), seed=11)
    drive(sim, busy_policy(random.Random(3)), 6000, check_every=50)
    assert sim.delivered > 0


@pytest.mark.slow
def test_random_runs_over_a_million_events():
    total = 0
    for seed in range(10):
        sim = AGVSim(AGVConfig(buffer_capacity=1 + seed % 3), seed=100 + seed)
        drive(sim, busy_policy(random.Random(seed)), 100_000, check_every=97)
        total += sim.n_events
    assert total > 1_000_000


def test_same_seed_same_trajectory_other_seed_other():
    def trace(seed, policy_seed):
        sim = AGVSim(AGVConfig(), seed=seed)
        act = busy_policy(random.Random(policy_seed))
        out = []
        ds = sim.reset()
        for _ in range(3000):
            d = ds[0]
            a = act(d)
            out.append((d.agent, d.obs, d.tau, d.reward, d.discount, tuple(sorted(d.events)), d.mask.tobytes(), a))
            ds = sim.step({d.agent: a})
        return out, sim.get_state()

    a, sa = trace(5, 1)
    b, sb = trace(5, 1)
    assert a == b and sa == sb
    c, _ = trace(6, 1)
    assert a != c
    # reset(seed) restarts the same run; reset() continues the generator (a different run)
    sim = AGVSim(AGVConfig(), seed=5)
    first = [sim.reset()[0].obs]
    sim.reset(seed=5)
    assert [sim.observe(0)] == first


def assert_mask_exact(sim: AGVSim, probe: AGVSim, d, n_actions: int) -> None:
    """Decision ``d``'s mask is exactly what ``step`` accepts: each action tried on ``probe``
    from ``sim``'s state."""
    state = sim.get_state()
    for a in range(n_actions):
        probe.set_state(state)
        try:
            probe.step({d.agent: a})
            ok = True
        except EnvError:
            ok = False
        assert ok == bool(d.mask[a]), (a, d.obs, d.mask)


def test_masks_are_exactly_the_legal_actions():
    """For many states: action k is accepted iff mask[k] == 1 (tried on a copy via set_state)."""
    cfg = AGVConfig(buffer_capacity=1)
    sim = AGVSim(cfg, seed=2)
    probe = AGVSim(cfg, seed=2)
    act = busy_policy(random.Random(0))
    ds = sim.reset()
    checked = 0
    for k in range(3000):
        d = ds[0]
        if k % 10 == 0:
            assert_mask_exact(sim, probe, d, N_ACTIONS)
            checked += 1
        ds = sim.step({d.agent: act(d)})
    assert checked == 300


def test_illegal_actions_raise_clear_errors_and_change_nothing():
    sim = AGVSim(AGVConfig(), seed=0)
    (d,) = sim.reset()
    before = sim.get_state()
    cases = [
        (LOAD1, r"agent 0 at LD carrying empty .*LOAD1 is illegal: no part 1 in the warehouse; legal now: FORWARD, WAIT"),
        (UNLOAD, "UNLOAD is illegal: the AGV is empty"),
        (BRANCH, r"BRANCH is illegal: not at a junction"),
        (goto(LD), r"GOTO\(0\) is illegal: the AGV is already there"),
        (GOTO + 500, "there is no location 500"),
        (-1, "unknown action code"),
        (1.5, "action must be an integer"),
        ("LOAD1", "action must be an integer"),
    ]
    for a, msg in cases:
        with pytest.raises(EnvError, match=msg):
            sim.step({0: a})
        assert sim.get_state() == before
    with pytest.raises(EnvError, match=r"actions must be \{0: action\}"):
        sim.step({1: FORWARD})
    with pytest.raises(EnvError, match=r"actions must be \{0: action\}"):
        sim.step({0: FORWARD, 1: FORWARD})
    with pytest.raises(EnvError, match=r"actions must be \{0: action\}"):
        sim.step([FORWARD])
    assert sim.get_state() == before
    sim.step({0: np.int64(FORWARD)})  # numpy integers are fine


def test_unloading_into_a_full_buffer_is_illegal():
    cfg = AGVConfig(n_agvs=1, buffer_capacity=1, part_mix=(1.0, 0.0, 0.0, 0.0), interarrival_mean=1.0,
                    interarrival_var=0.1, assembly_mean=(1000.0, 24, 24, 30))
    sim = AGVSim(cfg, seed=0)
    sim.reset()
    D1 = LAYOUT.drop[0]
    for _ in range(3):  # deliver part 1 twice; the machine holds one, the buffer the next
        while not sim.action_mask(0)[LOAD1]:
            sim.step({0: WAIT})
        sim.step({0: LOAD1})
        (d,) = sim.step({0: goto(D1)})
        if not d.mask[UNLOAD]:
            break
        sim.step({0: UNLOAD})
        sim.step({0: goto(LD)})
    assert sim.busy[0] and sim.in_items[0] == 1 and sim.load(0) == part(1) and sim.location(0) == D1
    with pytest.raises(EnvError, match="drop-off buffer of machine 1 is full"):
        sim.step({0: UNLOAD})


def test_wait_ends_on_a_change_or_after_wait_time():
    cfg = AGVConfig(n_agvs=1, wait_time=100.0)
    sim = AGVSim(cfg, seed=3)
    sim.reset()
    (d,) = sim.step({0: WAIT})  # the warehouse is empty: the first arrival wakes it
    lo, hi = cfg.interarrival_bounds
    assert d.events == {"woke"} and lo <= d.tau <= hi and sum(d.obs[10:]) == 1
    sim2 = AGVSim(AGVConfig(n_agvs=1, wait_time=0.5), seed=3)
    sim2.reset()
    (d,) = sim2.step({0: WAIT})
    assert d.events == frozenset() and d.tau == pytest.approx(0.5)


def test_rewards_are_discounted_within_the_interval_team_and_own():
    for mode in ("team", "own"):
        cfg = AGVConfig(reward=mode, beta=0.05)
        sim = AGVSim(cfg, seed=4, horizon=3000.0)
        act = busy_policy(random.Random(4))
        deliveries = []  # delivery times, read off the delivering agent's Decision
        intervals = []  # (agent, t0, t1, reward)
        last = {}
        ds = sim.reset()
        while True:
            for d in ds:
                t1 = sim.time
                if any(e.startswith("delivered_assembly") for e in d.events):
                    deliveries.append((t1, d.agent))
                if d.agent in last:
                    intervals.append((d.agent, last[d.agent], t1, d.reward))
                last[d.agent] = t1
            if sim.done:
                break
            d = ds[0]
            ds = sim.step({d.agent: act(d)})
        assert len(deliveries) == sim.delivered > 10
        for j, t0, t1, r in intervals:
            want = sum(
                math.exp(-cfg.beta * (tk - t0)) for tk, who in deliveries if t0 < tk <= t1 and (mode == "team" or who == j)
            )
            assert r == pytest.approx(want, abs=1e-9)
        total = sum(r for *_, r in intervals)
        assert total > 0


def test_undiscounted_team_reward_pays_every_agent_for_every_delivery():
    cfg = AGVConfig(beta=0.0)
    sim = AGVSim(cfg, seed=8, horizon=2000.0)
    act = busy_policy(random.Random(8))
    total = 0.0
    ds = sim.reset()
    while True:
        total += sum(d.reward for d in ds)
        if sim.done:
            break
        ds = sim.step({ds[0].agent: act(ds[0])})
    assert total == 4 * sim.delivered and sim.delivered > 0


def test_horizon_returns_every_agent_then_refuses_to_step():
    sim = AGVSim(AGVConfig(), seed=1, horizon=50.0)
    act = busy_policy(random.Random(1))
    ds = sim.reset()
    while not sim.done:
        ds = sim.step({ds[0].agent: act(ds[0])})
    assert sorted(d.agent for d in ds) == [0, 1, 2, 3]
    assert all(d.events == {"horizon"} for d in ds) and sim.time == 50.0
    with pytest.raises(EnvError, match="reached its horizon"):
        sim.step({0: WAIT})
    shop_check(sim)
    sim.reset()
    assert not sim.done and sim.time == 0.0
    with pytest.raises(EnvError, match="horizon"):
        AGVSim(AGVConfig(), horizon=-1)


def test_goto_is_the_sequence_of_shortest_path_moves():
    cfg = AGVConfig(n_agvs=1)
    for target in (LAYOUT.drop[2], LAYOUT.pick[0], UD, LAYOUT.loc("X"), 57):
        a, b = AGVSim(cfg, seed=0), AGVSim(cfg, seed=0)
        a.reset(), b.reset()
        (da,) = a.step({0: goto(target)})
        loc = LD
        while loc != target:
            (db,) = b.step({0: LAYOUT.next_move[loc][target]})
            loc = db.obs[0]
        assert a.time == b.time and da.obs == db.obs and da.events == db.events
        assert a.get_state()["wh_items"] == b.get_state()["wh_items"]


def test_checkpoint_round_trip_resumes_exactly():
    cfg = AGVConfig(buffer_capacity=2)
    sim = AGVSim(cfg, seed=9)
    act = busy_policy(random.Random(9))
    ds = sim.reset()
    for _ in range(2500):
        ds = sim.step({ds[0].agent: act(ds[0])})
    state = json.loads(json.dumps(sim.get_state()))  # plain python, JSON-safe

    def cont(s, d0, n=2000):
        r = random.Random(77)
        pol = busy_policy(r)
        out, ds = [], [d0]
        for _ in range(n):
            d = ds[0]
            a = pol(d)
            out.append((d.agent, d.obs, d.tau, d.reward, tuple(sorted(d.events))))
            ds = s.step({d.agent: a})
        return out, s.get_state()

    ref = cont(sim, ds[0])
    other = AGVSim(cfg, seed=12345)
    other.set_state(state)
    assert other.pending == ds[0].agent
    j = ds[0].agent
    d0 = ds[0]._replace(obs=other.observe(j), mask=other.action_mask(j))
    assert d0.obs == ds[0].obs and (d0.mask == ds[0].mask).all()
    assert cont(other, d0) == ref
    with pytest.raises(EnvError, match="different AGVConfig"):
        AGVSim(AGVConfig(), seed=0).set_state(state)
    with pytest.raises(EnvError, match="not a state"):
        other.set_state({"format": "other"})
    bad = dict(state)
    del bad["_heap"]
    with pytest.raises(EnvError, match="malformed state"):
        AGVSim(cfg).set_state(bad)


def test_checkpoint_survives_torch_weights_only():
    torch = pytest.importorskip("torch")
    import io

    sim = AGVSim(AGVConfig(), seed=3)
    act = busy_policy(random.Random(3))
    ds = sim.reset()
    for _ in range(500):
        ds = sim.step({ds[0].agent: act(ds[0])})
    buf = io.BytesIO()
    torch.save(sim.get_state(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    other = AGVSim(AGVConfig())
    other.set_state(state)
    assert other.get_state() == sim.get_state()


def test_render_shows_the_map_agvs_loads_and_buffers():
    sim = AGVSim(AGVConfig(), seed=0)
    act = busy_policy(random.Random(0))
    ds = sim.reset()
    for _ in range(400):
        ds = sim.step({ds[0].agent: act(ds[0])})
    text = sim.render()
    assert "@" in text and "machine 4" in text and "warehouse" in text and "AGV 3" in text and "t = " in text
    assert text.splitlines()[0].startswith(("LD", "@"))
    assert "D1" in text or "@" in text


def test_layout_is_as_documented():
    L = LAYOUT
    assert L.n == 103
    assert sorted(L.name(j) for j in L.junctions) == ["J1", "J2", "J3", "J4", "X"]
    assert [L.dist[L.LD][d] for d in L.drop] == [6, 16, 36, 25]
    assert [L.dist[p][L.UD] for p in L.pick] == [25, 39, 19, 6]
    assert [L.dist[d][p] for d, p in zip(L.drop, L.pick)] == [3, 3, 3, 3]
    assert L.dist[L.UD][L.LD] == 10
    for a in range(L.n):  # next_move follows a shortest path
        for b in (L.LD, L.UD, *L.drop, *L.pick):
            if a != b:
                nxt = L.branch[a] if L.next_move[a][b] else L.forward[a]
                assert nxt >= 0 and L.dist[nxt][b] == L.dist[a][b] - 1
    # the module docstring's map is the real one
    from deepmaxq.envs.agv import sim as sim_module

    from deepmaxq.envs.agv import layout as layout_module

    for line in L.ascii_map().splitlines():
        assert "    " + line in sim_module.__doc__
        assert line in layout_module.__doc__
