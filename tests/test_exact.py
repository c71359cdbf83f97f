"""The exact solver: hand-computed values on a tiny stochastic corridor, and Taxi-v4's root
value against flat value iteration (recursive optimality is optimal on Taxi)."""

from __future__ import annotations

import numpy as np
import pytest

from taxi_util import (
    CORRIDOR_STATES,
    STARTS,
    corridor_hierarchy,
    corridor_model,
    cstate,
    taxi_P,
    taxi_solution,
    taxi_v_star,
)

from deepmaxq.envs.taxi.hierarchy import N_STATES, encode, taxi_hierarchy
from deepmaxq.errors import HierarchyError
from deepmaxq.exact.solver import solve, value_iteration
from deepmaxq.hierarchy import Hierarchy, Primitive, Task

TOL = 1e-8  # the solver iterates to 1e-10

# ---------------------------------------------------------------- hand-computed corridor values
#
# slip 0.2: a move goes the intended way w.p. 0.8 and the other way w.p. 0.2; -1 per move.
#
# Deliver (phase 1) heads right and Drops at x = 4 (+10). With T(x) the expected number of
# moves to reach x = 4 (x = 0 is a wall: a slip there stays put),
#   T(x) = 1 + 0.8 T(x+1) + 0.2 T(x-1),  T(0) = 1 + 0.8 T(1) + 0.2 T(0),  T(4) = 0.
# Writing u_x = T(x) - T(x+1): u_0 = 1.25, u_x = 1.25 + 0.25 u_{x-1}, so u = 1.25, 1.5625,
# 1.640625, 1.66015625 and T(3) = 1.66015625, T(2) = 3.30078125, T(1) = 4.86328125,
# T(0) = 6.11328125. V(Deliver, (x,1)) = D(x) = 10 - T(x).
D = {0: 3.88671875, 1: 5.13671875, 2: 6.69921875, 3: 8.33984375, 4: 10.0}
#
# Fetch (phase 0) heads right everywhere (the -10 pseudo-reward for loading at x = 0 rules
# out the short way from x = 1). Interior x = 1..3; W = value on exit: the real value
# exits with 0 at both ends, the pseudo-rewarded one with -10 at x = 0 and 0 at x = 4.
#   real:   V3 = -1 + 0.2 V2,  V2 = -1 + 0.8 V3 + 0.2 V1,  V1 = -1 + 0.8 V2
#           => V2 = -2 / 0.68 = -50/17, V3 = -27/17, V1 = -57/17
#   pseudo: V~3 = -1 + 0.2 V~2, V~2 = -1 + 0.8 V~3 + 0.2 V~1, V~1 = -3 + 0.8 V~2
#           => V~2 = -2.4 / 0.68 = -60/17, V~3 = -29/17, V~1 = -99/17
FETCH_V = {1: -57 / 17, 2: -50 / 17, 3: -27 / 17}
# C(Fetch, s, R) = E[W(s')] after the move: 0.8 V(x+1) + 0.2 V(x-1).
FETCH_C_R = {1: 0.8 * (-50 / 17) + 0.2 * 0.0, 2: 0.8 * (-27 / 17) + 0.2 * (-57 / 17)}  # -40/17, -33/17
FETCH_CT_R = {1: 0.8 * (-60 / 17) + 0.2 * (-10.0), 2: 0.8 * (-29 / 17) + 0.2 * (-99 / 17)}  # -82/17, -43/17
# Root: Fetch from x exits right w.p. p(x) = (1 - 0.25^x) / (1 - 0.25^4) (gambler's ruin,
# p(1) = 64/85, p(2) = 16/17, p(3) = 84/85), then Deliver: C(Root, s, Fetch) = p 10 + (1-p) D(0).
P_RIGHT = {1: 64 / 85, 2: 16 / 17, 3: 84 / 85}
ROOT_C_FETCH = {x: p * 10.0 + (1 - p) * D[0] for x, p in P_RIGHT.items()}


@pytest.fixture(scope="module")
def corridor():
    P = corridor_model(0.2)
    h = corridor_hierarchy()
    return h, P, solve(h, P, CORRIDOR_STATES, gamma=1.0)


def test_deliver_values_by_hand(corridor):
    h, _, sol = corridor
    for x, d in D.items():
        assert sol.value("Deliver", cstate(x, 1)) == pytest.approx(d, abs=TOL)
    assert sol.completion("Deliver", cstate(4, 1), "Drop") == pytest.approx(0.0, abs=TOL)
    assert sol.value("Drop", cstate(4, 1)) == 10.0 and sol.value("Drop", cstate(2, 1)) == -5.0
    assert sol.completion("Deliver", cstate(3, 1), "R") == pytest.approx(0.8 * D[4] + 0.2 * D[2], abs=TOL)
    deliver = h.by_name["Deliver"]
    assert [deliver.slots[j].label for j in sol.policy[deliver.id][[cstate(x, 1) for x in range(5)]]] == ["R"] * 4 + ["Drop"]


def test_fetch_values_c_and_c_tilde_by_hand(corridor):
    h, _, sol = corridor
    fetch = h.by_name["Fetch"]
    r = next(s.index for s in fetch.slots if s.label == "R")
    for x, v in FETCH_V.items():
        assert sol.value("Fetch", cstate(x, 0)) == pytest.approx(v, abs=TOL)
    for x in (1, 2):
        assert sol.C[fetch.id][cstate(x, 0), r] == pytest.approx(FETCH_C_R[x], abs=TOL)
        assert sol.Ct[fetch.id][cstate(x, 0), r] == pytest.approx(FETCH_CT_R[x], abs=TOL)
        assert sol.completion("Fetch", cstate(x, 0), "R") == pytest.approx(FETCH_C_R[x], abs=TOL)
    # C~ - C at the greedy Q node is the expected pseudo-reward: -10 * P(load at x = 0 after it).
    assert sol.Ct[fetch.id][cstate(2, 0), r] - sol.C[fetch.id][cstate(2, 0), r] == pytest.approx(-10 / 17, abs=TOL)
    # The pseudo-reward makes Fetch go right from x = 1 although loading at x = 0 is nearer.
    assert fetch.slots[sol.policy[fetch.id][cstate(1, 0)]].label == "R"


def test_root_values_by_hand(corridor):
    h, _, sol = corridor
    for x, c in ROOT_C_FETCH.items():
        s = cstate(x, 0)
        assert sol.completion("Root", s, "Fetch") == pytest.approx(c, abs=TOL)
        assert sol.value("Root", s) == pytest.approx(FETCH_V[x] + c, abs=TOL)
        # Fetching rightwards and then delivering is the same walk as delivering from x.
        assert sol.value("Root", s) == pytest.approx(D[x], abs=TOL)
    for x in range(5):
        assert sol.value("Root", cstate(x, 1)) == pytest.approx(D[x], abs=TOL)
        assert np.isnan(sol.C[h.root][cstate(x, 1), 0])  # Fetch cannot start once loaded
        assert sol.completion("Root", cstate(x, 1), "Deliver") == pytest.approx(0.0, abs=TOL)


def test_decomposition_identities(corridor):
    """V(i,s) = V(pi(s),s) + C(i,s,pi(s)) on non-terminal s; V = 0 on terminal s."""
    h, _, sol = corridor
    for node in h.composites:
        for s in range(CORRIDOR_STATES):
            j = sol.policy[node.id][s]
            if node.terminal(s):
                assert j == -1 and sol.V[node.id][s] == 0.0 and np.all(np.isnan(sol.C[node.id][s]))
                continue
            child = node.slots[j].node(s)
            assert sol.V[node.id][s] == pytest.approx(sol.V[child][s] + sol.C[node.id][s, j], abs=1e-9)
            # The policy maximises V(j,s) + C~(i,s,j) over the children that can start.
            q = [sol.V[sl.node(s)][s] + sol.Ct[node.id][s, sl.index] for sl in node.slots if not np.isnan(sol.Ct[node.id][s, sl.index])]
            assert sol.V[child][s] + sol.Ct[node.id][s, j] == pytest.approx(max(q), abs=1e-9)


def test_corridor_flat_optimum_and_pseudo_reward_matters(corridor):
    h, P, sol = corridor
    v_star = value_iteration(P, CORRIDOR_STATES, 3, gamma=1.0)
    for s in range(CORRIDOR_STATES):
        assert sol.value("Root", s) == pytest.approx(v_star[s], abs=1e-7)
    # Without the pseudo-reward Fetch loads at the nearer end from x = 1: recursively optimal,
    # but worse than V*. Deterministic version: 1 move left + Deliver from x = 0 (4 moves,
    # Drop) = -1 - 4 + 10 = 5 instead of 3 moves right + Drop = 7.
    plain = solve(corridor_hierarchy(pseudo=0.0), P, CORRIDOR_STATES, gamma=1.0)
    assert plain.value("Root", cstate(1, 0)) < v_star[cstate(1, 0)] - 1.0
    P0 = corridor_model(0.0)
    det = solve(corridor_hierarchy(pseudo=0.0), P0, CORRIDOR_STATES, gamma=1.0)
    assert det.value("Root", cstate(1, 0)) == pytest.approx(5.0, abs=TOL)
    assert solve(corridor_hierarchy(), P0, CORRIDOR_STATES, gamma=1.0).value("Root", cstate(1, 0)) == pytest.approx(7.0, abs=TOL)


def test_discounted_corridor_by_hand():
    # Deterministic, gamma = 0.5: from (2,0) two moves right (-1, -0.5), Drop (+10 * 0.25).
    P0 = corridor_model(0.0)
    sol = solve(corridor_hierarchy(), P0, CORRIDOR_STATES, gamma=0.5)
    assert sol.value("Root", cstate(2, 0)) == pytest.approx(-1 - 0.5 + 2.5, abs=TOL)
    assert sol.value("Fetch", cstate(2, 0)) == pytest.approx(-1.5, abs=TOL)
    # C(Root, (2,0), Fetch) = gamma^2 * V(Deliver, (4,1)) = 0.25 * 10
    assert sol.completion("Root", cstate(2, 0), "Fetch") == pytest.approx(2.5, abs=TOL)


def test_a_state_where_no_child_can_start_is_named():
    h = Hierarchy(
        "Root",
        [
            Task("Root", ["Fetch"], terminal=lambda s: False),
            Task("Fetch", ["L", "R"], terminal=lambda s: s >= 5),
            Primitive("L", 0),
            Primitive("R", 1),
        ],
    )
    with pytest.raises(HierarchyError, match="'Root'.*no available child"):
        solve(h, corridor_model(0.0), CORRIDOR_STATES)


def test_completion_of_an_unknown_child(corridor):
    _, _, sol = corridor
    with pytest.raises(KeyError):
        sol.completion("Root", 0, "Teleport")


# ---------------------------------------------------------------- Taxi


def test_taxi_root_value_equals_flat_optimum_gamma_1():
    sol, v_star = taxi_solution(1.0), taxi_v_star(1.0)
    root = np.array([sol.value("Root", s) for s in STARTS])
    np.testing.assert_allclose(root, v_star[STARTS], atol=1e-8, rtol=0)
    assert round(float(np.mean(v_star[STARTS])), 2) == 7.93


def test_taxi_recursive_optimality_cannot_beat_v_star_gamma_095():
    """With gamma = 0.95 recursive optimality can only lose; on Taxi it loses nothing
    (measured: the root value equals V* to 1e-14 on all 300 start states)."""
    sol = solve(taxi_hierarchy(), taxi_P(), N_STATES, gamma=0.95)
    v_star = taxi_v_star(0.95)
    root = np.array([sol.value("Root", s) for s in STARTS])
    assert np.all(root <= v_star[STARTS] + 1e-9)
    np.testing.assert_allclose(root, v_star[STARTS], atol=1e-8, rtol=0)
    assert np.all(root < taxi_v_star(1.0)[STARTS])  # discounting lowers the positive returns


def test_taxi_solution_by_hand_and_its_policies():
    sol = taxi_solution(1.0)
    h = sol.hierarchy
    # Taxi at R with the passenger at R, destination G: Pickup (-1), drive R -> G (8 moves:
    # the wall right of R's column blocks rows 0-1, so down 2, right 4, up 2), Putdown (+20).
    s = encode(0, 0, 0, 1)
    assert sol.value("Root", s) == pytest.approx(-1 - 8 + 20, abs=TOL)
    assert sol.value("Get", s) == pytest.approx(-1, abs=TOL)
    assert sol.completion("Root", s, "Get") == pytest.approx(-8 + 20, abs=TOL)
    assert sol.value("Navigate(G)", encode(0, 0, 4, 1)) == pytest.approx(-8, abs=TOL)
    assert sol.value("Navigate(R)", s) == 0.0  # terminal: already at R
    # Navigate(t) has a value only through the moves: C(Navigate(t), s, move) + V(move) = V.
    nav = h.by_name["Navigate(Y)"]
    for cell_state in (encode(r, c, 4, 2) for r in range(5) for c in range(5) if (r, c) != (4, 0)):
        j = sol.policy[nav.id][cell_state]
        assert sol.V[nav.id][cell_state] == pytest.approx(-1 + sol.C[nav.id][cell_state, j], abs=TOL)
        assert sol.V[nav.id][cell_state] <= -1
