"""Exact recursively optimal MAXQ values by dynamic programming over the subtask SMDPs.

For an environment with a known model (gymnasium's ``env.unwrapped.P`` format:
``P[s][a] = [(prob, s_next, reward, done), ...]`` over integer states) and a hierarchy
whose callables accept those integer states, :func:`solve` returns ``V(i, s)``,
``C(i, s, j)`` and ``C~(i, s, j)`` of the recursively optimal hierarchical policy.

How: nodes are solved children first. Every node ``a`` gets an *exit matrix*
``M_a[s, s'] = E[gamma^N 1{a started in s ends in s'}]`` (for a primitive,
``gamma * P_a``). For a composite task i with children ``j``:

* value iteration with pseudo-rewards gives ``V~_i`` and the policy ``pi_i``:
  ``V~_i(s) = max_j V(j,s) + M_j[s] . W~``, ``W~(s') = R~_i(s')`` if ``T_i(s')`` else ``V~_i(s')``;
* policy evaluation without pseudo-rewards gives ``V_i`` (the value reported upward);
* ``C(i,s,j) = M_j[s] . W`` with ``W(s') = 0`` on i's terminal states, ``V_i`` elsewhere;
* ``M_i = (I - B D_N)^-1 B D_T``, ``B[s] = M_{pi_i(s)}[s]``, ``D_T``/``D_N`` the diagonal
  masks of i's terminal / non-terminal states.

Episode termination (``done``) leads to an absorbing state (index ``n``) where every
task is terminal and every value is 0. Hierarchies in which an ancestor's termination can
interrupt a running child are refused (:func:`_check_no_interruption`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deepmaxq.errors import HierarchyError
from deepmaxq.hierarchy import Hierarchy

MAX_STATES = 20_000  # dense (n x n) matrices: beyond this use a sparse solver


@dataclass
class ExactSolution:
    """Recursively optimal values: arrays over states ``0..n-1`` (absorbing state dropped).

    ``V[node_id]``: shape (n,); ``C[node_id]``/``Ct[node_id]``: shape (n, n_slots), NaN where
    the child cannot start; ``policy[node_id]``: slot index chosen, -1 where terminal.
    """

    hierarchy: Hierarchy
    V: dict[int, np.ndarray]
    C: dict[int, np.ndarray]
    Ct: dict[int, np.ndarray]
    policy: dict[int, np.ndarray]

    def value(self, task: str, s: int) -> float:
        """Recursively optimal V(task, s)."""
        return float(self.V[self.hierarchy.by_name[task].id][s])

    def completion(self, task: str, s: int, child: str) -> float:
        """C(task, s, child); ``child`` is a Q-node label or the name of the node it runs in ``s``."""
        node = self.hierarchy.by_name[task]
        for slot in node.slots:
            if slot.label == child or self.hierarchy.nodes[slot.node(s)].name == child:
                return float(self.C[node.id][s, slot.index])
        raise KeyError(f"{child!r} is not a child of {task!r}")


def model_arrays(P, n_states: int, actions, gamma: float):
    """Per action: expected reward R[a] (n+1,) and discounted transition M[a] (n+1, n+1)."""
    n = n_states
    R, M = {}, {}
    for a in actions:
        r = np.zeros(n + 1)
        m = np.zeros((n + 1, n + 1))
        for s in range(n):
            for p, s1, rew, done in P[s][a]:
                r[s] += p * rew
                m[s, n if done else s1] += gamma * p
        R[a], M[a] = r, m
    return R, M


def value_iteration(P, n_states: int, n_actions: int, gamma: float = 1.0, tol: float = 1e-10, max_iter: int = 100_000):
    """Flat optimal V* of the MDP (for checking the hierarchy's value at the root)."""
    R, M = model_arrays(P, n_states, range(n_actions), gamma)
    V = np.zeros(n_states + 1)
    for _ in range(max_iter):
        Q = np.stack([R[a] + M[a] @ V for a in range(n_actions)])
        V1 = Q.max(axis=0)
        V1[n_states] = 0.0
        if np.max(np.abs(V1 - V)) < tol:
            return V1[:n_states]
        V = V1
    raise RuntimeError("value iteration did not converge")


def solve(hierarchy: Hierarchy, P, n_states: int, gamma: float = 1.0, tol: float = 1e-10, max_iter: int = 100_000) -> ExactSolution:
    """Recursively optimal V, C and C~ for every node of ``hierarchy`` (see module doc)."""
    n = n_states
    if n > MAX_STATES:
        raise ValueError(f"{n} states: the dense exact solver handles at most {MAX_STATES}")
    nodes = hierarchy.nodes
    actions = sorted({node.action for node in hierarchy.primitives})
    R, Mprim = model_arrays(P, n, actions, gamma)
    states = range(n)
    V: dict[int, np.ndarray] = {}  # over n+1 (absorbing last)
    Mx: dict[int, np.ndarray] = {}
    out_V, out_C, out_Ct, out_pi = {}, {}, {}, {}
    for node in hierarchy.topological():
        if node.primitive:
            V[node.id] = R[node.action]
            Mx[node.id] = Mprim[node.action]
            continue
        term = np.array([node.terminal(s) for s in states] + [True])
        pseudo = np.array([node.pseudo_reward(s) if term[s] else 0.0 for s in states] + [0.0])
        k = len(node.slots)
        # Per slot: value and exit row of the child it would run in each state.
        Vs = np.full((n + 1, k), -np.inf)
        Ms = np.zeros((k, n + 1, n + 1))
        for slot in node.slots:
            for s in states:
                if term[s]:
                    continue
                c = slot.node(s)
                if nodes[c].can_start(s):
                    Vs[s, slot.index] = V[c][s]
                    Ms[slot.index, s] = Mx[c][s]
        active = ~term
        if np.any(np.all(np.isinf(Vs[active]), axis=1)):
            bad = int(np.flatnonzero(active)[np.all(np.isinf(Vs[active]), axis=1)][0])
            raise HierarchyError(f"task {node.name!r} has no available child in state {bad}")

        # 1. Value iteration with pseudo-rewards -> V~_i and pi_i.
        Vt = np.zeros(n + 1)
        for _ in range(max_iter):
            W = np.where(term, pseudo, Vt)
            Q = Vs + np.einsum("ksx,x->sk", Ms, W)
            V1 = np.where(active, Q.max(axis=1), 0.0)
            if np.max(np.abs(V1 - Vt)) < tol:
                Vt = V1
                break
            Vt = V1
        else:
            raise RuntimeError(f"value iteration for task {node.name!r} did not converge")
        W_t = np.where(term, pseudo, Vt)
        Qt = Vs + np.einsum("ksx,x->sk", Ms, W_t)
        pi = np.where(active, np.argmax(Qt >= Qt.max(axis=1, keepdims=True) - 1e-9, axis=1), -1)

        # 2. Policy evaluation without pseudo-rewards (identical when R~ = 0).
        idx = np.flatnonzero(active)
        B = np.zeros((n + 1, n + 1))
        r_pi = np.zeros(n + 1)
        B[idx] = Ms[pi[idx], idx]
        r_pi[idx] = Vs[idx, pi[idx]]
        if node.has_pseudo_reward:
            A = np.eye(len(idx)) - B[np.ix_(idx, idx)]
            Vi = np.zeros(n + 1)
            Vi[idx] = np.linalg.solve(A, r_pi[idx])
        else:
            Vi = Vt
        W0 = np.where(term, 0.0, Vi)

        # 3. Completion functions.
        C = np.einsum("ksx,x->sk", Ms, W0)
        Ct = np.einsum("ksx,x->sk", Ms, W_t)
        C[np.isinf(Vs)] = np.nan
        Ct[np.isinf(Vs)] = np.nan

        # 4. Exit matrix of i under pi_i.
        Mi = np.eye(n + 1)
        D_T = term.astype(float)
        BN = B * (~term)[None, :]
        Mi[idx] = np.linalg.solve(np.eye(len(idx)) - BN[np.ix_(idx, idx)], (B * D_T[None, :])[idx])
        V[node.id], Mx[node.id] = Vi, Mi
        out_V[node.id], out_C[node.id], out_Ct[node.id], out_pi[node.id] = Vi[:n], C[:n], Ct[:n], pi[:n]
    for node in hierarchy.primitives:
        out_V[node.id] = V[node.id][:n]
    _check_no_interruption(hierarchy, P, n)
    return ExactSolution(hierarchy, out_V, out_C, out_Ct, out_pi)


def _check_no_interruption(hierarchy: Hierarchy, P, n: int) -> None:
    """Refuse hierarchies in which an ancestor's termination can cut a child short.

    The learner ends every task below the highest one whose termination holds (Dietterich's
    stack discipline); the exit matrices above let each child run to its own termination.
    The two agree exactly when no state reachable inside a child's execution (started where
    its parent may choose it) is terminal for the parent or an ancestor on that path; the
    episode's end (``done``) is not such a state. Checked by search over the model, per path.
    """
    nodes = hierarchy.nodes
    states = range(n)
    term = {nd.id: np.array([nd.terminal(s) for s in states]) for nd in hierarchy.composites}

    def subtree_actions(nid: int, seen=None) -> set:
        seen = set() if seen is None else seen
        if nid in seen:
            return set()
        seen.add(nid)
        if nodes[nid].primitive:
            return {nodes[nid].action}
        out: set = set()
        for slot in nodes[nid].slots:
            for c in hierarchy.slot_nodes(slot):
                out |= subtree_actions(c, seen)
        return out

    visited_paths: set = set()

    def visit(nid: int, stop: np.ndarray, path: tuple) -> None:
        key = (nid, stop.tobytes())
        if key in visited_paths:
            return
        visited_paths.add(key)
        stop_below = stop | term[nid]
        for slot in nodes[nid].slots:
            for c in hierarchy.slot_nodes(slot):
                if nodes[c].primitive:
                    continue
                starts = [
                    s for s in states if not stop_below[s] and slot.node(s) == c and nodes[c].can_start(s)
                ]
                actions = subtree_actions(c)
                frontier, seen = list(starts), set(starts)
                while frontier:
                    s = frontier.pop()
                    for a in actions:
                        for p, s1, _r, done in P[s][a]:
                            if p <= 0 or done or s1 in seen or term[c][s1]:
                                continue
                            if stop_below[s1]:
                                names = " / ".join(nodes[x].name for x in path + (nid,))
                                raise HierarchyError(
                                    f"task {nodes[c].name!r} can be cut short by the termination of {names} "
                                    f"(state {s1}): the exact solver does not model interrupted subtasks"
                                )
                            seen.add(s1)
                            frontier.append(s1)
                visit(c, stop_below, path + (nid,))

    visit(hierarchy.root, np.zeros(n, dtype=bool), ())
