"""Shared test helpers: the Taxi-v4 model and V*, seeded training, greedy rollouts on a
known model, and a tiny hand-made corridor MDP (with its hierarchy) whose values can be
worked out by hand.

Rollouts and training on a model use gymnasium's ``P[s][a] = [(prob, s_next, reward,
done), ...]`` format, so the same code drives Taxi (deterministic) and the corridor
(stochastic).
"""

from __future__ import annotations

import functools
from typing import Callable

import gymnasium as gym
import numpy as np

from deepmaxq.envs.taxi.hierarchy import N_ACTIONS, N_STATES, start_states, taxi_hierarchy
from deepmaxq.exact.solver import solve, value_iteration
from deepmaxq.hierarchy import Hierarchy, Primitive, Task
from deepmaxq.learners.flat_q import FlatQ
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ

CAP = 200  # Taxi-v4's TimeLimit

# The lead's settings (see the foundation issue): MAXQ-Q reaches the optimum in ~10k steps.
MAXQ_SETTINGS = dict(alpha=1.0, gamma=1.0, init=0.0)
MAXQ_EPS = (1.0, 0.0, 100)
FLAT_SETTINGS = dict(alpha=1.0, gamma=1.0, init=20.0)
FLAT_EPS = (1.0, 0.0, 2000)


# ============================================================================ Taxi


@functools.lru_cache(maxsize=None)
def taxi_P() -> dict:
    return gym.make("Taxi-v4").unwrapped.P


@functools.lru_cache(maxsize=None)
def taxi_v_star(gamma: float = 1.0) -> np.ndarray:
    return value_iteration(taxi_P(), N_STATES, N_ACTIONS, gamma)


@functools.lru_cache(maxsize=None)
def taxi_solution(gamma: float = 1.0):
    return solve(taxi_hierarchy(), taxi_P(), N_STATES, gamma)


STARTS = start_states()


def make_maxq(seed: int, hierarchy: Hierarchy | None = None, **overrides) -> MaxQQ:
    kw = dict(MAXQ_SETTINGS, epsilon=EpsilonSchedule(*MAXQ_EPS), rng=np.random.default_rng(seed))
    kw.update(overrides)
    return MaxQQ(hierarchy or taxi_hierarchy(), **kw)


def make_flat(seed: int, **overrides) -> FlatQ:
    kw = dict(FLAT_SETTINGS, epsilon=EpsilonSchedule(*FLAT_EPS), rng=np.random.default_rng(seed))
    kw.update(overrides)
    return FlatQ(list(range(N_ACTIONS)), **kw)


def train_on_gym(agent, steps: int, seed: int) -> list[tuple[int, int, float]]:
    """Train ``agent`` for ``steps`` primitive steps on a seeded gymnasium Taxi-v4.

    Returns the trajectory ``[(obs, action, reward), ...]`` (for reproducibility checks).
    """
    env = gym.make("Taxi-v4")
    obs, _ = env.reset(seed=seed)
    agent.reset()
    trajectory = []
    for _ in range(steps):
        a = agent.act(obs)
        obs1, r, term, trunc, _ = env.step(a)
        trajectory.append((obs, a, r))
        agent.observe(r, obs1, term, trunc)
        obs = obs1
        if term or trunc:
            obs, _ = env.reset()
            agent.reset()
    return trajectory


def rollout(agent, P, s: int, *, cap: int = CAP, polled: bool = False, rng=None, trace=None):
    """Run ``agent`` (training=False) from ``s`` on model ``P`` until done or ``cap`` steps.

    Deterministic models need no ``rng``. Returns ``(return, done, steps)``.
    """
    agent.reset()
    G = 0.0
    for t in range(cap):
        a = agent.act(s, polled=polled) if isinstance(agent, MaxQQ) else agent.act(s)
        outcomes = P[s][a]
        if len(outcomes) == 1:
            _, s1, r, done = outcomes[0]
        else:
            i = rng.choice(len(outcomes), p=[o[0] for o in outcomes])
            _, s1, r, done = outcomes[i]
        if trace is not None:
            trace.append((s, a))
        G += r
        agent.observe(r, s1, done, truncated=(t == cap - 1 and not done))
        s = s1
        if done:
            return G, True, t + 1
    return G, False, cap


def non_optimal_starts(agent, gamma: float = 1.0, polled: bool = False) -> list[int]:
    """Start states from which the greedy policy of ``agent`` does not earn V*(s)."""
    was = agent.training
    agent.training = False
    v = taxi_v_star(gamma)
    bad = []
    for s in STARTS:
        G, done, _ = rollout(agent, taxi_P(), s, polled=polled)
        if not done or abs(G - v[s]) > 1e-6:
            bad.append(s)
    agent.training = was
    return bad


# ============================================================================ corridor
#
# Five cells x = 0..4 and a phase k (0: nothing loaded, 1: loaded); state s = 5 k + x.
# L / R move one cell in the intended direction with probability 1 - slip and one cell the
# other way with probability slip (walls clip); every move costs -1. A move that ends on
# either end cell (x = 0 or x = 4) in phase 0 loads the package (k becomes 1). Drop on
# x = 4 in phase 1 delivers: +10, episode over; Drop anywhere else costs -5 and does
# nothing.
#
#   Root     -> Fetch, Deliver                     (never terminal: the episode ends)
#   Fetch    -> L, R      terminal k == 1          pseudo-reward -10 if loaded at x = 0
#   Deliver  -> L, R, Drop  terminal k == 0
#
# Without the pseudo-reward Fetch would load at the nearer end (x = 0 from x = 1), which
# is recursively optimal but not optimal (Deliver then walks the whole corridor). With it
# Fetch always heads right, but a slip from x = 1 can still load at x = 0: so C~ (with the
# -10) and C (without) differ at Fetch's greedy Q nodes, not only at the unchosen ones.

LEFT, RIGHT, DROP = 0, 1, 2
CORRIDOR_N = 5  # cells
CORRIDOR_STATES = 2 * CORRIDOR_N


def cstate(x: int, k: int) -> int:
    return k * CORRIDOR_N + x


def cx(s: int) -> int:
    return s % CORRIDOR_N


def ck(s: int) -> int:
    return s // CORRIDOR_N


def corridor_model(slip: float = 0.2) -> dict:
    """The corridor in gymnasium's P format."""
    last = CORRIDOR_N - 1
    P: dict[int, dict[int, list]] = {}
    for k in (0, 1):
        for x in range(CORRIDOR_N):
            s = cstate(x, k)
            P[s] = {}
            for a, d in ((LEFT, -1), (RIGHT, +1)):
                out: dict[int, float] = {}
                for prob, step in ((1.0 - slip, d), (slip, -d)):
                    if prob == 0.0:
                        continue
                    x1 = min(max(x + step, 0), last)
                    k1 = 1 if (k == 1 or x1 in (0, last)) else 0
                    s1 = cstate(x1, k1)
                    out[s1] = out.get(s1, 0.0) + prob
                P[s][a] = [(p, s1, -1.0, False) for s1, p in out.items()]
            if k == 1 and x == last:
                P[s][DROP] = [(1.0, s, 10.0, True)]
            else:
                P[s][DROP] = [(1.0, s, -5.0, False)]
    return P


def corridor_hierarchy(pseudo: float = -10.0) -> Hierarchy:
    """Root -> Fetch, Deliver over the corridor (``pseudo=0`` drops Fetch's pseudo-reward)."""
    last = CORRIDOR_N - 1
    return Hierarchy(
        "Root",
        [
            Task("Root", ["Fetch", "Deliver"], terminal=lambda s: False),
            Task(
                "Fetch",
                ["L", "R"],
                terminal=lambda s: ck(s) == 1,
                pseudo_reward=(lambda s: pseudo if cx(s) == 0 else 0.0) if pseudo else None,
            ),
            Task("Deliver", ["L", "R", "Drop"], terminal=lambda s: ck(s) == 0),
            Primitive("L", LEFT, abstraction=lambda s: ()),
            Primitive("R", RIGHT, abstraction=lambda s: ()),
            Primitive("Drop", DROP, abstraction=lambda s: s == cstate(last, 1)),
        ],
    )


def train_on_model(
    agent,
    P,
    starts,
    episodes: int,
    rng: np.random.Generator,
    *,
    cap: int = 100,
    alpha: Callable[[int], float] | None = None,
) -> int:
    """Sample episodes from model ``P`` (uniform start in ``starts``); returns primitive steps.

    ``alpha(episode)``, if given, sets the learner's learning rate before each episode.
    """
    steps = 0
    for ep in range(episodes):
        if alpha is not None:
            agent.alpha = alpha(ep)
        s = starts[int(rng.integers(len(starts)))]
        agent.reset()
        for t in range(cap):
            a = agent.act(s)
            outcomes = P[s][a]
            i = 0 if len(outcomes) == 1 else int(rng.choice(len(outcomes), p=[o[0] for o in outcomes]))
            _, s1, r, done = outcomes[i]
            agent.observe(r, s1, done, truncated=(t == cap - 1 and not done))
            steps += 1
            s = s1
            if done:
                break
    return steps
