"""Two couriers on an open 4 x 4 grid: a two-agent task written for the tests, with its exact
optimum (value iteration over the joint state), to check the learners' *defaults* on a
hierarchy nobody tuned anything for.

Parcel A waits at (0, 0), parcel B at (3, 3), the depot is (0, 3). Each courier moves N / S /
E / W (a move off the grid stays put), picks a parcel up on its cell (hands empty) and puts it
down at the depot. One team reward of -1 per step until both parcels are at the depot.
Courier k observes ``(cell_k, cell_other, status_A, status_B)``, a status being 0 waiting,
1 carried by me, 2 carried by the other, 3 delivered: all of the state, so that the exact
optimum of the joint task is one the team can reach.
"""

from __future__ import annotations

import itertools

import numpy as np

from deepmaxq.hierarchy import Child, Hierarchy, Primitive, Task

SIDE = 4
CELLS = SIDE * SIDE
PARCELS = (0, CELLS - 1)  # A at (0, 0), B at (3, 3)
DEPOT = SIDE - 1  # (0, 3)
N, S, E, W, PICK, PUT = range(6)
WAITING, MINE, OTHERS, DELIVERED = range(4)


def move(cell: int, a: int) -> int:
    r, c = divmod(cell, SIDE)
    r += (a == S) - (a == N)
    c += (a == E) - (a == W)
    return r * SIDE + c if 0 <= r < SIDE and 0 <= c < SIDE else cell


def step_state(state: tuple, actions: tuple) -> tuple:
    """Full state ``(cell_0, cell_1, holder_A, holder_B)``; a holder is -1 waiting, k carried by
    courier k, 2 delivered. Couriers act in index order within a step."""
    cells, holders = list(state[:2]), list(state[2:])
    for k, a in enumerate(actions):
        if a < PICK:
            cells[k] = move(cells[k], a)
        elif a == PICK and k not in holders:
            for i, at in enumerate(PARCELS):
                if holders[i] == -1 and cells[k] == at:
                    holders[i] = k
                    break
        elif a == PUT and cells[k] == DEPOT and k in holders:
            holders[holders.index(k)] = 2
    return (*cells, *holders)


def observe(state: tuple, k: int) -> tuple:
    def status(h: int) -> int:
        return WAITING if h == -1 else DELIVERED if h == 2 else MINE if h == k else OTHERS

    return (state[k], state[1 - k], status(state[2]), status(state[3]))


def done(state: tuple) -> bool:
    return state[2] == 2 and state[3] == 2


class Couriers:
    """The environment: ``reset(start)`` -> observations; ``step(actions)`` -> (observations,
    team reward, terminated)."""

    def reset(self, start: tuple) -> list:
        self.state = start
        return [observe(start, k) for k in range(2)]

    def step(self, actions) -> tuple:
        self.state = step_state(self.state, tuple(actions))
        return [observe(self.state, k) for k in range(2)], -1.0, done(self.state)


def starts() -> list[tuple]:
    """Every placement of the two couriers, both parcels waiting."""
    return [(c0, c1, -1, -1) for c0 in range(CELLS) for c1 in range(CELLS)]


def optimal_steps() -> float:
    """Mean over :func:`starts` of the fewest team steps to deliver both parcels (value
    iteration over the joint state and the 36 joint actions; the task is deterministic)."""
    states = [(c0, c1, h0, h1) for c0 in range(CELLS) for c1 in range(CELLS)
              for h0 in (-1, 0, 1, 2) for h1 in (-1, 0, 1, 2) if not (h0 == h1 and h0 in (0, 1))]
    index = {s: i for i, s in enumerate(states)}
    nxt = np.array([[index[step_state(s, a)] for a in itertools.product(range(6), repeat=2)] for s in states])
    goal = np.array([done(s) for s in states])
    v = np.zeros(len(states))
    while True:
        new = np.where(goal, 0.0, 1.0 + v[nxt].min(axis=1))
        if np.array_equal(new, v):
            break
        v = new
    return float(np.mean([v[index[s]] for s in starts()]))


def couriers_hierarchy() -> Hierarchy:
    """Root -> Go(A) | Go(B) | Go(depot) | Pick | Put; Go(t) -> N, S, E, W, ends on t's cell."""
    target = {"A": PARCELS[0], "B": PARCELS[1], "depot": DEPOT}

    def can_pick(s) -> bool:
        return MINE not in s[2:] and any(s[0] == at and st == WAITING for at, st in zip(PARCELS, s[2:]))

    def can_put(s) -> bool:
        return s[0] == DEPOT and MINE in s[2:]

    return Hierarchy(
        "Root",
        [
            Task("Root", [Child("Go", param=t) for t in target] + ["Pick", "Put"],
                 terminal=lambda s: s[2] == DELIVERED and s[3] == DELIVERED),
            Task("Go", ["N", "S", "E", "W"], terminal=lambda s, t: s[0] == target[t],
                 abstraction=lambda s, t: s[0], params=tuple(target)),
            *(Primitive(name, a, abstraction=lambda s: ()) for name, a in (("N", N), ("S", S), ("E", E), ("W", W))),
            Primitive("Pick", PICK, abstraction=lambda s: (), available=can_pick),
            Primitive("Put", PUT, abstraction=lambda s: (), available=can_put),
        ],
    )


def greedy_steps(team, cap: int = 200) -> tuple[float, float]:
    """(mean steps to deliver both, fraction of starts delivered) of the greedy team."""
    env, steps, finished = Couriers(), [], 0
    team.training = False
    for start in starts():
        team.reset()
        obs = env.reset(start)
        for t in range(1, cap + 1):
            obs, _, terminated = env.step(team.act(obs))
            if terminated:
                break
        steps.append(t)
        finished += terminated
    team.training = True
    return float(np.mean(steps)), finished / len(steps)


def train(team, steps: int, seed: int, cap: int = 200) -> None:
    """Episodes from uniformly drawn starts until ``steps`` primitive steps."""
    env, rng, pool, t = Couriers(), np.random.default_rng(seed), starts(), 0
    while t < steps:
        team.reset()
        obs = env.reset(pool[int(rng.integers(len(pool)))])
        for k in range(cap):
            actions = team.act(obs)
            obs, reward, terminated = env.step(actions)
            team.observe(reward, obs, terminated, truncated=k == cap - 1 and not terminated)
            t += 1
            if terminated:
                break


if __name__ == "__main__":  # python tests/couriers.py: the defaults' figures of docs/results.md
    import argparse

    from deepmaxq.learners.multi import maxq_team

    ap = argparse.ArgumentParser(description="the couriers task's exact optimum and the learners' greedy steps")
    ap.add_argument("--kinds", nargs="+", default=["selfish", "coop"])
    ap.add_argument("--seeds", type=int, nargs=2, default=(0, 5), metavar=("FIRST", "END"))
    ap.add_argument("--joint-context", default="multiset", help="maxq_team's joint_context")
    ap.add_argument("--joint-init", default=None, help="maxq_team's joint_init (marginal: the default; init)")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--planning", type=int, default=0, help="maxq_team's planning (replays per step)")
    args = ap.parse_args()
    print(f"exact optimum: {optimal_steps():.2f} steps")
    for kind in args.kinds:
        for seed in range(*args.seeds):
            team = maxq_team(couriers_hierarchy(), 2, kind=kind, joint_context=args.joint_context, joint_init=args.joint_init,
                             planning=args.planning, rng=np.random.default_rng(seed))
            train(team, args.steps, seed)
            steps, finished = greedy_steps(team)
            print(f"{kind} seed {seed}: {steps:.2f} steps, {finished:.3f} of starts delivered", flush=True)
