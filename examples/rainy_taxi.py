"""MAXQ for a task deepmaxq does not ship, written with its public API: rainy Taxi (gymnasium Taxi-v4,
is_rainy=True: a move slips sideways 20 % of the time), state ((row * 5 + col) * 5 + passenger) * 4 +
destination. Trained tabular, then neural.  Run: python examples/rainy_taxi.py [--quick]"""
import sys
import gymnasium as gym
import numpy as np
from deepmaxq import Child, EpsilonSchedule, Hierarchy, MaxQQ, Primitive, Task, build_neural_maxq, infer_factored, value_iteration

LANDMARKS, IN_TAXI = (0, 4, 20, 23), 4  # taxi cells (row * 5 + col) of R, G, Y, B; passenger aboard
cell, passenger, dest = (lambda s: s // 20), (lambda s: s // 4 % 5), (lambda s: s % 4)
hierarchy = Hierarchy("Root", [
    Task("Root", [Child("Get", abstraction=lambda s: (passenger(s), dest(s))), Child("Put", abstraction=lambda s: ())],
         terminal=lambda s: passenger(s) == dest(s)),
    Task("Get", [Child("Pickup", abstraction=lambda s: (cell(s), passenger(s))),
                 Child("Goto", param=passenger, abstraction=passenger, label="Goto(passenger)")],
         terminal=lambda s: passenger(s) == IN_TAXI),
    Task("Put", [Child("Dropoff", abstraction=lambda s: (cell(s), dest(s))),
                 Child("Goto", param=dest, abstraction=dest, label="Goto(destination)")],
         terminal=lambda s: passenger(s) != IN_TAXI),
    Task("Goto", ["South", "North", "East", "West"], params=(0, 1, 2, 3),  # t: a landmark's index
         terminal=lambda s, t: cell(s) == LANDMARKS[t], abstraction=lambda s, t: cell(s)),
    *[Primitive(name, a, abstraction=lambda s: ()) for a, name in enumerate(("South", "North", "East", "West"))],
    # V(a, s) sees what its reward depends on, so that even a linear network holds it exactly
    Primitive("Pickup", 4, abstraction=lambda s: passenger(s) < IN_TAXI and cell(s) == LANDMARKS[passenger(s)]),
    Primitive("Dropoff", 5, abstraction=lambda s: 0 if passenger(s) < IN_TAXI or cell(s) not in LANDMARKS
              else 1 + (cell(s) == LANDMARKS[dest(s)])),  # illegal / passenger left there / delivered
])

def train(agent, env, steps):
    """Learn from `steps` primitive steps, episode after episode."""
    obs, _ = env.reset(seed=0)
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(agent.act(obs))
        agent.observe(r, obs, term, trunc)  # learns, and pops the subtasks that ended
        if term or trunc:
            (obs, _), _ = env.reset(), agent.reset()

def greedy_return(agent, env, episodes):
    """Mean return of the greedy policy over `episodes` episodes."""
    agent.training, total = False, 0.0
    for _ in range(episodes):
        (obs, _), _, done = env.reset(), agent.reset(), False
        while not done:
            obs, r, term, trunc, _ = env.step(agent.act(obs))
            agent.observe(r, obs, term, trunc)
            total, done = total + r, term or trunc
    return total / episodes

env, quick = gym.make("Taxi-v4", is_rainy=True), "--quick" in sys.argv  # quick: the CI smoke test
V = value_iteration(env.unwrapped.P, 500, 6)  # V*, on the env's own model
print(f"optimal: {V[env.unwrapped.initial_state_distrib > 0].mean():.2f}")
eps = EpsilonSchedule(1.0, 0.05, 100)  # epsilon-greedy, cooled per task node
tabular = MaxQQ(hierarchy, alpha=0.25, gamma=1.0, epsilon=eps, rng=np.random.default_rng(0))
train(tabular, env, 50_000)
print(f"tabular MAXQ-Q: {greedy_return(tabular, env, 1000):.2f}")
neural = build_neural_maxq(hierarchy, encoder=infer_factored(hierarchy, range(500)), alpha=1.0, gamma=1.0,
                           epsilon=eps, rng=np.random.default_rng(0), seed=0)  # one MLP per Q node
train(neural, env, 1_000 if quick else 10_000)
print(f"neural MAXQ-Q: {greedy_return(neural, env, 5 if quick else 100):.2f}")
