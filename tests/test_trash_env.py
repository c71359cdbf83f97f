"""The trash-collection simulator: map, dynamics against an independent reference, invariants
under random play, seeding, bad input, the exact one-robot model, and the optimal route."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deepmaxq.envs.trash import env as trash
from deepmaxq.envs.trash.env import (
    AT_CAN,
    DEFAULT_MAP,
    EAST,
    IN_DUMP,
    NORTH,
    PICK,
    PUT,
    SOUTH,
    WEST,
    TrashWorld,
    transition_model,
)
from deepmaxq.errors import EnvError

TINY_MAP = """\
#######
#1.D.2#
#a...b#
#######"""

N, S, E, W = NORTH, SOUTH, EAST, WEST


# --------------------------------------------------------------------------- an independent reference
# Written from the module docstring, in (row, col) coordinates read straight off the map text,
# with item places as strings. It shares nothing with TrashWorld but the map text.


def floor_of(text: str) -> set[tuple[int, int]]:
    return {(r, c) for r, line in enumerate(text.split("\n")) for c, ch in enumerate(line) if ch not in "# "}


def mark(text: str, ch: str) -> tuple[int, int]:
    (rc,) = [(r, c) for r, line in enumerate(text.split("\n")) for c, x in enumerate(line) if x == ch]
    return rc


def reference_step(text, robots, places, actions):
    """robots: list of (row, col); places: [place of T1, place of T2], each 'can', 'dump' or
    a robot index. Returns the new (robots, places)."""
    floor = floor_of(text)
    cans = [mark(text, "1"), mark(text, "2")]
    dump = mark(text, "D")
    robots, places = list(robots), list(places)
    for k, a in enumerate(actions):
        r, c = robots[k]
        if a in (N, S, E, W):
            dr, dc = {N: (-1, 0), S: (1, 0), E: (0, 1), W: (0, -1)}[a]
            if (r + dr, c + dc) in floor:
                robots[k] = (r + dr, c + dc)
        elif a == PICK:
            if k not in places:
                for j in (0, 1):
                    if robots[k] == cans[j] and places[j] == "can":
                        places[j] = k
                        break
        elif a == PUT:
            if k in places and robots[k] == dump:
                places[places.index(k)] = "dump"
    return robots, places


def as_reference(world: TrashWorld, state):
    n = world.n_robots
    robots = [world.cell_coords[c] for c in state[:n]]
    places = [{AT_CAN: "can", IN_DUMP: "dump"}.get(code, code - 1) for code in state[n:]]
    return robots, places


# --------------------------------------------------------------------------- the map


def test_default_map_matches_the_docstring():
    w = TrashWorld()
    assert w.n_cells == 124 == len(floor_of(DEFAULT_MAP))
    assert w.n_states == 124 * 8 == 992
    assert TrashWorld(n_robots=2).n_states == 124 * 124 * 14 == 215_264
    assert w.n_obs == 124 * 16
    assert w.cell_coords[w.T1] == (1, 1)
    assert w.cell_coords[w.T2] == (1, 19)
    assert w.cell_coords[w.dump] == (18, 11)
    assert w.region(w.T1) == "Room1" and w.region(w.T2) == "Room2" and w.region(w.dump) == "Room3"
    regions = [w.region(c) for c in range(w.n_cells)]
    assert {r: regions.count(r) for r in set(regions)} == {"Room1": 36, "Room2": 36, "Room3": 36, "Corridor": 16}
    assert w.targets == {"T1": w.T1, "T2": w.T2, "Dump": w.dump}
    assert w.cell_index(3, 3) == w.standard_start()[0]
    assert TrashWorld(n_robots=2).standard_start() == (w.cell_index(3, 3), w.cell_index(3, 17), 0, 0)
    assert w.region(w.cell_index(3, 17)) == "Room2"
    # cell_coords is row-major over the map
    assert list(w.cell_coords) == sorted(w.cell_coords)
    with pytest.raises(EnvError, match="not a floor cell"):
        w.cell_index(0, 0)


def test_next_cell_moves_one_step_or_bumps():
    w = TrashWorld()
    floor = floor_of(DEFAULT_MAP)
    for cell, (r, c) in enumerate(w.cell_coords):
        for a, (dr, dc) in zip((N, S, E, W), ((-1, 0), (1, 0), (0, 1), (0, -1))):
            want = (r + dr, c + dc) if (r + dr, c + dc) in floor else (r, c)
            assert w.cell_coords[w.next_cell(cell, a)] == want
        assert w.next_cell(cell, PICK) == cell == w.next_cell(cell, PUT)


def test_bad_layouts_are_refused():
    with pytest.raises(EnvError, match="exactly one 'D'"):
        TrashWorld(layout=TINY_MAP.replace("D", "."))
    with pytest.raises(EnvError, match="unknown character"):
        TrashWorld(layout=TINY_MAP.replace(".D", "xD"))
    with pytest.raises(EnvError, match="not connected"):
        TrashWorld(layout="#####\n#1aD#\n#####\n#2b.#\n#####")
    with pytest.raises(EnvError, match="non-empty"):
        TrashWorld(layout="")


# --------------------------------------------------------------------------- hand-checked dynamics


def test_pick_put_and_no_ops():
    w = TrashWorld(n_robots=1, max_steps=None)
    w.reset(start=(w.T1, AT_CAN, AT_CAN))
    obs, r, term, trunc, info = w.step([PUT])  # Put off the Dump: no-op
    assert obs == ((w.T1, 0, 0),) and r == -1.0 and info["events"] == (frozenset({"noop"}),)
    obs, *_ , info = w.step([PICK])
    assert obs == ((w.T1, 1, 0),) and info["events"] == (frozenset({"pick:T1"}),)
    obs, *_ , info = w.step([PICK])  # can empty, hands full
    assert obs == ((w.T1, 1, 0),) and info["events"] == (frozenset({"noop"}),)
    obs, *_ , info = w.step([N])  # T1 is in the top-left corner: a bump
    assert obs == ((w.T1, 1, 0),) and info["events"] == (frozenset({"bump"}),)
    # full hands: Pick at T2 is a no-op
    w.reset(start=(w.T2, 1, AT_CAN))
    assert w.step([PICK])[0] == ((w.T2, 1, 0),)
    # Put at the Dump while carrying
    w.reset(start=(w.dump, AT_CAN, 1))
    obs, r, term, *_ , info = w.step([PUT])
    assert obs == ((w.dump, 0, 3),) and not term and info["events"] == (frozenset({"put:T2"}),)
    assert w.step([PUT])[0] == ((w.dump, 0, 3),)  # empty hands: no-op
    # the last Put ends the episode
    w.reset(start=(w.dump, 1, IN_DUMP))
    obs, r, term, trunc, info = w.step([PUT])
    assert obs == ((w.dump, 3, 3),) and r == -1.0 and term and not trunc
    with pytest.raises(EnvError, match="episode is over"):
        w.step([N])


def test_two_robots_observations_and_tied_pick():
    w = TrashWorld(n_robots=2)
    w.reset(start=(w.T1, w.T1, AT_CAN, AT_CAN))
    obs, r, *_ , info = w.step([PICK, PICK])
    assert info["state"] == (w.T1, w.T1, 1, AT_CAN)  # the lower index gets it
    assert obs == ((w.T1, 1, 0), (w.T1, 2, 0))
    assert info["events"] == (frozenset({"pick:T1"}), frozenset({"noop"}))
    assert r == -1.0  # one team reward
    # robot_1 picks T2 while robot_0 carries T1; each sees the other's item as status 2
    w.reset(start=(w.T1, w.T2, 1, AT_CAN))
    obs, *_ = w.step([E, PICK])
    assert obs == ((w.next_cell(w.T1, E), 1, 2), (w.T2, 2, 1))
    # both finish in the same step
    w.reset(start=(w.dump, w.dump, 1, 2))
    obs, r, term, *_ = w.step([PUT, PUT])
    assert term and obs == ((w.dump, 3, 3), (w.dump, 3, 3))


def test_truncation_after_max_steps():
    w = TrashWorld(max_steps=3, seed=0)
    w.reset(start="standard")
    flags = [w.step([E])[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    with pytest.raises(EnvError, match="episode is over"):
        w.step([E])
    w.reset(start=(w.dump, 1, IN_DUMP))  # terminated on the last allowed step is not truncated
    w.max_steps = 1
    assert w.step([PUT])[2:4] == (True, False)


def test_render_shows_robots_cans_and_status():
    w = TrashWorld(n_robots=2)
    assert "reset()" in w.render()
    w.reset(start=(w.T1, w.T1, 1, AT_CAN))
    text = w.render()
    lines = text.split("\n")
    r, c = w.cell_coords[w.T1]
    assert lines[r][c] == "*"  # both robots on one cell
    r, c = w.cell_coords[w.T2]
    assert lines[r][c] == "2"
    assert "T1: carried by robot_0" in text and "T2: at its can" in text
    w.reset(start=(w.dump, w.T2, IN_DUMP, AT_CAN))
    lines = w.render().split("\n")
    assert lines[w.cell_coords[w.T1][0]][w.cell_coords[w.T1][1]] == "o"
    assert lines[w.cell_coords[w.dump][0]][w.cell_coords[w.dump][1]] == "A"
    assert lines[w.cell_coords[w.T2][0]][w.cell_coords[w.T2][1]] == "B"


# --------------------------------------------------------------------------- invariants under random play

worlds = {(n, m): TrashWorld(n_robots=n, max_steps=None, layout=None if m == "default" else TINY_MAP)
          for n in (1, 2) for m in ("default", "tiny")}


@st.composite
def episodes(draw):
    n = draw(st.sampled_from([1, 2]))
    m = draw(st.sampled_from(["default", "tiny"]))
    w = worlds[(n, m)]
    start = draw(st.integers(0, w.n_states - 1).filter(lambda s: not w.is_goal(w.decode_state(s))))
    # favour Pick / Put so that items actually move
    action = st.integers(0, 5) | st.sampled_from([PICK, PUT])
    acts = draw(st.lists(st.tuples(*[action] * n), min_size=1, max_size=80))
    return w, start, acts


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(episodes())
def test_invariants_under_random_actions(ep):
    w, start, acts = ep
    n = w.n_robots
    floor = floor_of(w.grid.text)
    obs, info = w.reset(start=start)
    state = info["state"]
    ref = as_reference(w, state)
    carried_codes = {1 + k for k in range(n)}
    for a in acts:
        prev = state
        obs, r, term, trunc, info = w.step(list(a))
        state = info["state"]
        assert r == -1.0 and not trunc
        # the dynamics equal the independent reference
        ref = reference_step(w.grid.text, *ref, a)
        assert as_reference(w, state) == ref
        cells, items = state[:n], state[n:]
        # robots stay on floor cells and move at most one step
        for k in range(n):
            (r0, c0), (r1, c1) = w.cell_coords[prev[k]], w.cell_coords[cells[k]]
            assert (r1, c1) in floor and abs(r1 - r0) + abs(c1 - c0) <= 1
        # each item is in exactly one place; a robot carries at most one
        for code in items:
            assert code in {AT_CAN, IN_DUMP} | carried_codes
        for k in range(n):
            assert sum(code == 1 + k for code in items) <= 1
        # items only go can -> robot -> Dump, picked on their can and put on the Dump
        for j, (before, after) in enumerate(zip(prev[n:], items)):
            if before != after:
                if before == AT_CAN:
                    k = after - 1
                    assert after in carried_codes and cells[k] == w.grid.cans[j] and prev[k] == w.grid.cans[j]
                else:
                    assert before in carried_codes and after == IN_DUMP and cells[before - 1] == w.dump
        # a carried item moves with its robot: its position is the carrier's cell
        # every robot's observation agrees with the state
        for k in range(n):
            assert obs[k][0] == cells[k]
            for j in (0, 1):
                code, status = items[j], obs[k][1 + j]
                if code in (AT_CAN, IN_DUMP):
                    assert status == code
                else:
                    assert status == (1 if code == 1 + k else 2)
        # termination exactly when both items are in the Dump
        assert term == (items == (IN_DUMP, IN_DUMP))
        if term:
            with pytest.raises(EnvError):
                w.step(list(a))
            break


@settings(max_examples=60, deadline=None)
@given(st.sampled_from([1, 2]), st.data())
def test_state_and_observation_encodings_round_trip(n, data):
    w = worlds[(n, "default")]
    s = data.draw(st.integers(0, w.n_states - 1))
    state = w.decode_state(s)
    assert w.encode_state(state) == s
    for o in w.observations(state):
        assert w.decode(w.encode(o)) == o and 0 <= w.encode(o) < w.n_obs


def test_encode_state_is_a_bijection_for_one_robot():
    w = TrashWorld()
    states = [w.decode_state(s) for s in range(w.n_states)]
    assert len(set(states)) == w.n_states
    assert all(w.encode_state(st_) == i for i, st_ in enumerate(states))
    assert all(st_[1:] != (1, 1) for st_ in states)  # nobody carries both


# --------------------------------------------------------------------------- seeding


def test_seeding_is_reproducible():
    def run(seed):
        w = TrashWorld(n_robots=2, seed=seed)
        starts = [w.reset()[1]["state"] for _ in range(5)]
        return starts

    assert run(3) == run(3)
    assert run(3) != run(4)
    w = TrashWorld(n_robots=2, seed=0)
    first = w.reset(seed=11)[1]["state"]
    w.reset()
    assert w.reset(seed=11)[1]["state"] == first
    # the same actions from the same start give the same trajectory
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 6, size=(200, 2)).tolist()

    def traj():
        w = TrashWorld(n_robots=2, seed=5, max_steps=None)
        w.reset()
        return [w.step(a)[4]["state"] for a in acts]

    assert traj() == traj()


def test_random_starts_cover_floor_with_items_at_cans():
    w = TrashWorld(seed=1)
    seen = set()
    for _ in range(2000):
        (o,), info = w.reset()
        assert o[1:] == (AT_CAN, AT_CAN)
        seen.add(o[0])
    assert len(seen) > 110  # uniform over 124 cells


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "n, actions, message",
    [
        (1, [6], "must be in"),
        (1, [-1], "must be in"),
        (1, [0, 0], "expected 1 action"),
        (2, [0], "expected 2 action"),
        (1, 0, "tuple or list"),
        (1, "N", "tuple or list"),
        (1, None, "tuple or list"),
        (1, [0.0], "must be an int"),
        (1, [True], "must be an int"),
        (1, ["N"], "must be an int"),
        (2, [0, None], "robot_1"),
        (1, np.zeros((1, 1), dtype=int), "1-d"),
    ],
)
def test_bad_actions_raise_env_error(n, actions, message):
    w = TrashWorld(n_robots=n, seed=0)
    w.reset()
    with pytest.raises(EnvError, match=message):
        w.step(actions)
    w.step(np.zeros(n, dtype=np.int64))  # numpy ints are fine
    w.step((np.int32(1),) * n)


def test_bad_configs_and_starts_raise_env_error():
    for kwargs in ({"n_robots": 3}, {"n_robots": 0}, {"n_robots": "2"}, {"max_steps": 0}, {"max_steps": 1.5}, {"seed": -1}):
        with pytest.raises(EnvError):
            TrashWorld(**kwargs)
    w = TrashWorld(n_robots=1)
    with pytest.raises(EnvError, match="call reset"):
        w.step([0])
    for bad, message in [
        ((0, 1, 1), "carry both"),
        ((0, 2, 0), "item codes"),
        ((124, 0, 0), "cell of robot_0"),
        ((0, 0), "tuple"),
        ((0, 3, 3), "already the goal"),
        ("middle", "start must be"),
        (992, "state index"),
        (1.0, "tuple"),
    ]:
        with pytest.raises(EnvError, match=message):
            w.reset(start=bad)
    w2 = TrashWorld(n_robots=2)
    with pytest.raises(EnvError, match="carry both"):
        w2.reset(start=(0, 0, 2, 2))
    with pytest.raises(EnvError, match="seed"):
        w.reset(seed=-3)
    with pytest.raises(EnvError, match="observation"):
        w.encode((0, 4, 0))
    with pytest.raises(EnvError, match="observation index"):
        w.decode(w.n_obs)


# --------------------------------------------------------------------------- the exact one-robot model


def test_transition_model_agrees_with_step_everywhere():
    w = TrashWorld(n_robots=1, max_steps=None)
    P = transition_model(w)
    assert sorted(P) == list(range(w.n_states))
    checked = 0
    for s in range(w.n_states):
        state = w.decode_state(s)
        assert sorted(P[s]) == list(range(6))
        if w.is_goal(state):
            assert all(P[s][a] == [(1.0, s, 0.0, True)] for a in range(6))
            continue
        for a in range(6):
            w.reset(start=s)
            (obs,), r, term, trunc, info = w.step([a])
            [(p, s2, r2, term2)] = P[s][a]
            assert (p, s2, r2, term2) == (1.0, w.encode_state(obs), r, term)
            assert w.decode_state(s2) == obs == info["state"]
            checked += 1
    assert checked == (992 - 124) * 6


def test_transition_model_is_one_robot_only():
    with pytest.raises(EnvError, match="one-robot"):
        TrashWorld(n_robots=2).transition_model()


def test_start_states():
    w = TrashWorld()
    starts = w.start_states()
    assert len(starts) == len(set(starts)) == 124
    assert {w.decode_state(s) for s in starts} == {(c, 0, 0) for c in range(124)}
    assert w.encode_state(w.standard_start()) in starts
    w2 = TrashWorld(n_robots=2)
    starts2 = w2.start_states()
    assert len(starts2) == 124**2
    assert all(w2.decode_state(s)[2:] == (0, 0) for s in starts2[:: 97])


def shortest_to_goal(P, start):
    """Breadth-first search over the model: the fewest steps from ``start`` to a goal."""
    dist, todo = {start: 0}, deque([start])
    while todo:
        s = todo.popleft()
        for a in P[s]:
            [(_, s2, _, term)] = P[s][a]
            if s2 in dist:
                continue
            dist[s2] = dist[s] + 1
            if term:
                return dist[s2]
            todo.append(s2)
    raise AssertionError("goal unreachable")


# The optimal route from the middle of Room1 (3, 3): T1 first (4 moves), then 27 moves each way
# between a can and the Dump: 4 + 1 + 27 + 1 + 27 + 1 + 27 + 1 = 89 steps.
TO_T1 = [N, N, W, W]
T1_TO_DUMP = [S, S] + [E] * 6 + [E] * 3 + [S] * 9 + [S] * 6 + [E]
DUMP_TO_T2 = [W] + [N] * 6 + [N] * 9 + [E] * 3 + [E] * 6 + [N] * 2
T2_TO_DUMP = [S] * 2 + [W] * 6 + [W] * 3 + [S] * 9 + [S] * 6 + [E]
ROUTE = TO_T1 + [PICK] + T1_TO_DUMP + [PUT] + DUMP_TO_T2 + [PICK] + T2_TO_DUMP + [PUT]


def test_hand_written_optimal_route_from_the_standard_start():
    w = TrashWorld(n_robots=1, max_steps=None)
    w.reset(start="standard")
    total = 0.0
    for t, a in enumerate(ROUTE, 1):
        (obs,), r, term, trunc, info = w.step([a])
        total += r
        assert term == (t == len(ROUTE))
        if a in (PICK, PUT):
            assert "noop" not in info["events"][0]
    assert len(ROUTE) == 89 and total == -89.0 and obs == (w.dump, 3, 3)
    # and no route is shorter (breadth-first search on the exact model)
    P = w.transition_model()
    assert shortest_to_goal(P, w.encode_state(w.standard_start())) == 89


def test_two_robots_split_the_cans_in_33_steps():
    w = TrashWorld(n_robots=2, max_steps=None)
    w.reset(start="standard")
    r0 = TO_T1 + [PICK] + T1_TO_DUMP + [PUT]
    r1 = [N, N, E, E] + [PICK] + T2_TO_DUMP + [PUT]  # (3, 17) -> T2 (1, 19)
    assert len(r0) == len(r1) == 33
    for t, (a0, a1) in enumerate(zip(r0, r1), 1):
        *_, term, trunc, info = w.step([a0, a1])
        assert term == (t == 33)
    assert info["state"] == (w.dump, w.dump, 3, 3)


def test_module_doctests():
    import doctest

    assert doctest.testmod(trash).failed == 0


def test_module_exports():
    assert trash.ACTION_NAMES == ("North", "South", "East", "West", "Pick", "Put")
    assert (N, S, E, W, PICK, PUT) == (0, 1, 2, 3, 4, 5)
