"""Neural MAXQ-Q against DQN loops on Taxi, side by side in one process; Taxi, trash and AGV against an old checkout.

    python scripts/bench_neural.py                          # Taxi: neural MAXQ vs plain DQN vs TorchRL DQN
    python scripts/bench_neural.py --quick                  # a smoke run (tests/test_neural_bench.py)
    git -C /work/main archive dff62cf | tar -x -C /tmp/old  # an old checkout to compare with
    python scripts/bench_neural.py --against /tmp/old       # + Taxi, trash, AGV: this checkout vs that one

**Taxi** (``Taxi-v4``, one gradient step per env step, one torch thread). Three loops of the
same width and batch run in this one process, in interleaved windows (each loop runs
``--window`` env steps in turn, ``--rounds`` times), timed in process CPU time
(``time.process_time``: other load on the machine does not leak in); the table gives the
median env steps/s over the windows and each loop's ratio to the plain DQN's (the median over the
rounds of the ratio within a round, robust to load that drifts between rounds):

- ``deepmaxq neural MAXQ``: ``NeuralMaxQ`` with the default ``NeuralConfig`` (MLPs of 64
  hidden units, batch 64 from every task's segment, targets every 100 steps), the
  ``configs/taxi_maxq_neural.yaml`` learner;
- ``plain DQN``: a CleanRL-style PyTorch DQN (one-hot of the 500 states in, 64 hidden units,
  ``--dqn-activation``, Adam, batch 64, a numpy ring buffer, a target network copied every
  100 steps);
- ``TorchRL DQN``: TorchRL's own loop (``Collector`` with one frame per batch,
  ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``, ``DQNLoss``, ``HardUpdate``).

Each loop first runs ``--warmup`` env steps (past every ``learning_starts``). The replay
line times deepmaxq's TorchRL buffer (one ``extend`` of the step's rows, one stratified
``sample`` of the step's batch) against the same reads and writes on plain tensors; the
activation line times the hidden layer's activation over one step's block of rows (Q rows x
hidden units): ``torch.tanh``, numpy's ``tanh`` (what deepmaxq's eager CPU tanh runs) and
``torch.relu``.

**Against an old checkout** (``--against OLD``): ``configs/taxi_maxq_neural.yaml``,
``configs/trash_coop_neural.yaml`` and ``configs/agv_coop_neural.yaml`` trained through the
experiments layer's driver, in two
worker processes (this checkout, and ``OLD``: an old checkout's tree, imported instead of
this one; each trains its own checkout's version of the config), stepped in interleaved windows, each timing its own CPU time: CPU seconds per
1,000 primitive steps (Taxi, trash) and per 1,000 simulated seconds (AGV), medians, and the
speed-up (old / new).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

N_STATES, N_ACTIONS = 500, 6
HIDDEN, BATCH, LR, TARGET_EVERY, BUFFER = 64, 64, 2e-3, 100, 50_000


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small windows and few rounds (smoke test)")
    p.add_argument("--rounds", type=int, default=7, help="interleaved windows per loop")
    p.add_argument("--window", type=int, default=1000, help="Taxi env steps per window")
    p.add_argument("--warmup", type=int, default=1000, help="Taxi env steps before the first window")
    p.add_argument("--dqn-activation", choices=("relu", "tanh"), default="relu",
                   help="the plain and TorchRL DQNs' hidden activation (CleanRL: relu)")
    p.add_argument("--neural", nargs="*", default=[], metavar="KEY=VALUE", help="NeuralConfig overrides for MAXQ")
    p.add_argument("--no-torchrl", action="store_true", help="leave out TorchRL's DQN loop")
    p.add_argument("--against", metavar="OLD_CHECKOUT_DIR", help="also time Taxi, trash and AGV: this checkout vs that one")
    p.add_argument("--team-rounds", type=int, default=5, help="interleaved windows per checkout (trash, AGV)")
    p.add_argument("--only-teams", action="store_true", help="skip Taxi (with --against)")
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.window, args.warmup, args.team_rounds = 2, 100, 600, 2
    return args


def overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        k, _, v = item.partition("=")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


# ============================================================================ Taxi loops


class MaxQLoop:
    """deepmaxq's neural MAXQ-Q on Taxi (the configs/taxi_maxq_neural.yaml learner)."""

    name = "deepmaxq neural MAXQ"

    def __init__(self, seed: int, neural: dict):
        from deepmaxq.envs.taxi.hierarchy import taxi_features, taxi_hierarchy
        from deepmaxq.learners.maxq import EpsilonSchedule
        from deepmaxq.learners.neural_maxq import NeuralConfig, NeuralMaxQ

        h = taxi_hierarchy()
        self.agent = NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(**neural), alpha=1.0, gamma=1.0,
                                epsilon=EpsilonSchedule(1.0, 0.05, 100), rng=np.random.default_rng(seed), seed=seed)
        self.env = gym.make("Taxi-v4")
        self.s, _ = self.env.reset(seed=seed)

    def run(self, n: int) -> None:
        agent, env, s = self.agent, self.env, self.s
        for _ in range(n):
            a = agent.act(s)
            s1, r, term, trunc, _ = env.step(a)
            agent.observe(r, s1, term, trunc)
            s = s1
            if term or trunc:
                s, _ = env.reset()
                agent.reset()
        self.s = s


class PlainDQN:
    """A CleanRL-style DQN: one-hot state in, one hidden layer, a numpy ring buffer, the TD
    target written inline, one gradient step per env step."""

    name = "plain DQN"

    def __init__(self, seed: int, activation: str):
        torch.manual_seed(seed)
        act = nn.ReLU if activation == "relu" else nn.Tanh
        self.q = nn.Sequential(nn.Linear(N_STATES, HIDDEN), act(), nn.Linear(HIDDEN, N_ACTIONS))
        self.target = nn.Sequential(nn.Linear(N_STATES, HIDDEN), act(), nn.Linear(HIDDEN, N_ACTIONS))
        self.target.load_state_dict(self.q.state_dict())
        self.opt = torch.optim.Adam(self.q.parameters(), lr=LR)
        self.eye = torch.eye(N_STATES)
        self.obs = np.zeros(BUFFER, np.int64)
        self.next_obs = np.zeros(BUFFER, np.int64)
        self.actions = np.zeros(BUFFER, np.int64)
        self.rewards = np.zeros(BUFFER, np.float32)
        self.dones = np.zeros(BUFFER, np.float32)
        self.pos = self.size = self.t = 0
        self.rng = np.random.default_rng(seed)
        self.env = gym.make("Taxi-v4")
        self.s, _ = self.env.reset(seed=seed)
        self.gamma = 0.99

    def run(self, n: int) -> None:
        env, s = self.env, self.s
        for _ in range(n):
            eps = max(0.05, 1.0 - self.t / 10_000)
            if self.rng.random() < eps:
                a = int(self.rng.integers(N_ACTIONS))
            else:
                with torch.no_grad():
                    a = int(self.q(self.eye[s : s + 1]).argmax(1))
            s1, r, term, trunc, _ = env.step(a)
            i = self.pos
            self.obs[i], self.next_obs[i], self.actions[i], self.rewards[i], self.dones[i] = s, s1, a, r, term
            self.pos = (i + 1) % BUFFER
            self.size = min(self.size + 1, BUFFER)
            s = s1
            if term or trunc:
                s, _ = env.reset()
            self.t += 1
            if self.t > 500:
                idx = self.rng.integers(0, self.size, BATCH)
                with torch.no_grad():
                    next_q = self.target(self.eye[torch.from_numpy(self.next_obs[idx])]).max(1).values
                    y = torch.from_numpy(self.rewards[idx]) + self.gamma * next_q * (1 - torch.from_numpy(self.dones[idx]))
                q = self.q(self.eye[torch.from_numpy(self.obs[idx])]).gather(1, torch.from_numpy(self.actions[idx])[:, None])
                loss = nn.functional.mse_loss(q.squeeze(1), y)
                self.opt.zero_grad()
                loss.backward()
                self.opt.step()
                if self.t % TARGET_EVERY == 0:
                    self.target.load_state_dict(self.q.state_dict())
        self.s = s


class TorchRLDQN:
    """TorchRL's DQN loop: Collector (one frame per batch) -> TensorDictReplayBuffer over a
    LazyTensorStorage -> DQNLoss -> Adam -> HardUpdate."""

    name = "TorchRL DQN"

    def __init__(self, seed: int, activation: str):
        from tensordict.nn import TensorDictSequential
        from torchrl.collectors import Collector
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.envs import DTypeCastTransform, GymEnv, TransformedEnv
        from torchrl.modules import MLP, EGreedyModule, QValueActor
        from torchrl.objectives import DQNLoss, HardUpdate

        torch.manual_seed(seed)
        env = TransformedEnv(GymEnv("Taxi-v4"), DTypeCastTransform(torch.int64, torch.float32, in_keys=["observation"]))
        env.set_seed(seed)
        act = nn.ReLU if activation == "relu" else nn.Tanh
        net = MLP(in_features=N_STATES, out_features=N_ACTIONS, num_cells=[HIDDEN], activation_class=act)
        self.actor = QValueActor(net, in_keys=["observation"], spec=env.action_spec)
        self.explore = EGreedyModule(env.action_spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=10_000)
        policy = TensorDictSequential(self.actor, self.explore)
        self.collector = Collector(env, policy, frames_per_batch=1, total_frames=-1, auto_register_policy_transforms=False)
        self.it = iter(self.collector)
        self.rb = TensorDictReplayBuffer(storage=LazyTensorStorage(BUFFER), batch_size=BATCH)
        self.loss = DQNLoss(self.actor, action_space=env.action_spec, delay_value=True)
        self.loss.make_value_estimator(gamma=0.99)
        self.updater = HardUpdate(self.loss, value_network_update_interval=TARGET_EVERY)
        self.opt = torch.optim.Adam(self.loss.parameters(), lr=LR)
        self.t = 0

    def run(self, n: int) -> None:
        for _ in range(n):
            data = next(self.it)
            self.rb.extend(data.reshape(-1))
            self.t += 1
            if self.t > 500:
                out = self.loss(self.rb.sample())
                self.opt.zero_grad()
                out["loss"].backward()
                self.opt.step()
                self.updater.step()
            self.explore.step(1)


class ReplayIO:
    """deepmaxq's replay traffic per env step -- one ``extend`` of the step's rows, one
    stratified ``sample`` of the step's batch -- through its TorchRL buffer (``torchrl``) or
    on the same storage's tensors with plain indexing (``plain``)."""

    def __init__(self, agent, plain: bool):
        b = agent.backend
        self.rb, self.plain = b.replay, plain
        self.name = "replay I/O, plain tensors" if plain else "replay I/O, TorchRL buffer"
        self.ready = b.replay.sampler.ready()
        self.n = BATCH * len(self.ready)
        self.rows = b.replay.storage[: 3].clone()  # three rows, as a step writes them
        self.tensors = dict(b.replay.storage._storage.items())
        self.writer = b.writer
        self.g = torch.Generator().manual_seed(0)

    def run(self, n: int) -> None:
        if not self.plain:
            for _ in range(n):
                self.rb.extend(self.rows)
                self.rb.sample(self.n)
            return
        w, rows, t = self.writer, {k: v for k, v in self.rows.items()}, self.tensors
        count = torch.tensor([w.count[k] for k in self.ready]).unsqueeze(1)
        offset = torch.tensor([w.offsets[k] for k in self.ready]).unsqueeze(1)
        widx = torch.tensor([w.offsets[int(k)] for k in rows["task"]])
        for _ in range(n):
            for k, v in rows.items():
                t[k][widx] = v
            u = torch.rand((len(self.ready), BATCH), generator=self.g, dtype=torch.float64)
            idx = (u * count).long().clamp_max_(count - 1).add_(offset).view(-1)
            {k: v[idx] for k, v in t.items()}


def interleaved(loops: list, rounds: int, window: int) -> dict[str, list[float]]:
    """Steps per CPU second of each loop's windows, run in turn."""
    rates: dict[str, list[float]] = {lp.name: [] for lp in loops}
    for _ in range(rounds):
        for lp in loops:
            t0 = time.process_time()
            lp.run(window)
            rates[lp.name].append(window / (time.process_time() - t0))
    return rates


def activation_costs(rows: int, width: int, n: int = 2000) -> dict[str, float]:
    """CPU microseconds per call of each activation on a ``(rows, width)`` float32 block."""
    x = torch.randn(rows, width, generator=torch.Generator().manual_seed(0))
    fns = {"torch.tanh": lambda: torch.tanh(x), "numpy tanh": lambda: np.tanh(x.numpy()),
           "torch.relu": lambda: torch.relu(x)}
    out = {}
    for name, f in fns.items():
        f()
        t0 = time.process_time()
        for _ in range(n):
            f()
        out[name] = 1e6 * (time.process_time() - t0) / n
    return out


def taxi(args) -> None:
    torch.set_num_threads(1)
    maxq = MaxQLoop(0, overrides(args.neural))
    loops = [maxq, PlainDQN(0, args.dqn_activation)]
    if not args.no_torchrl:
        loops.append(TorchRLDQN(0, args.dqn_activation))
    for lp in loops:
        lp.run(args.warmup)
    rates = interleaved(loops, args.rounds, args.window)
    io = [ReplayIO(maxq.agent, plain=False), ReplayIO(maxq.agent, plain=True)]
    io_rates = interleaved(io, args.rounds, args.window)
    print(f"Taxi-v4, one gradient step per env step, hidden {HIDDEN}, batch {BATCH}, 1 torch thread; "
          f"{args.rounds} interleaved windows of {args.window} env steps, process CPU time, medians "
          f"(min-max); {os.cpu_count()} CPUs, torch {torch.__version__}\n")
    print("| loop | env steps / CPU s | vs plain DQN (paired by round) |")
    print("|---|---|---|")
    for name, r in rates.items():
        med = statistics.median(r)
        paired = [x / y for x, y in zip(r, rates[PlainDQN.name])]
        print(f"| {name} | {med:,.0f} ({min(r):,.0f}-{max(r):,.0f}) | {statistics.median(paired):.2f}x "
              f"({min(paired):.2f}-{max(paired):.2f}) |")
    t_rl, t_plain = (1e6 / statistics.median(io_rates[lp.name]) for lp in io)
    print(f"\nreplay I/O per env step ({io[0].n} rows sampled, 3 written): TorchRL buffer {t_rl:.0f} us, "
          f"plain tensors {t_plain:.0f} us ({t_rl / t_plain:.1f}x)")
    act = activation_costs(BATCH * (len(io[0].ready) - 1), HIDDEN)
    print(f"activation over one step's hidden block ({BATCH * (len(io[0].ready) - 1)} x {HIDDEN}): "
          + ", ".join(f"{k} {v:.1f} us" for k, v in act.items()))
    m = maxq.agent.metrics()
    print(f"deepmaxq: {m['charts/updates_per_s']:,.0f} updates/s of training time, "
          f"{len(maxq.agent.backend.views)} interned views")


# ============================================================================ Taxi, trash and AGV, old vs new

_WORKER = r"""
import json, sys, time
root = sys.argv[1]
sys.meta_path[:] = [f for f in sys.meta_path if "__editable___deepmaxq_" not in getattr(type(f), "__module__", "")
                    and "__editable___deepmaxq_" not in getattr(f, "__module__", "")
                    and "__editable___deepmaxq_" not in getattr(f, "__name__", "")]
sys.path.insert(0, root)
import importlib.util, pathlib
import deepmaxq
assert pathlib.Path(deepmaxq.__file__).resolve().parent == pathlib.Path(root, "deepmaxq").resolve(), deepmaxq.__file__
spec = importlib.util.spec_from_file_location("deepmaxq.envs", f"{root}/envs/__init__.py",
                                              submodule_search_locations=[f"{root}/envs"])
envs = importlib.util.module_from_spec(spec)
sys.modules["deepmaxq.envs"] = envs
deepmaxq.envs = envs
spec.loader.exec_module(envs)
import numpy as np, torch
torch.set_num_threads(1)
from deepmaxq.domain import get_domain
from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.drivers import make_driver
from deepmaxq.experiments.run import build_agent
cfg = load_config(pathlib.Path(sys.argv[2]), [])
dom = get_domain(cfg.env.id)
kw = dom.parse_kwargs(cfg.env.kwargs)
agent = build_agent(cfg, np.random.default_rng(cfg.seed))
driver = make_driver(dom.make_env(kw), agent, dom)
driver.reset(seed=cfg.seed)
for line in sys.stdin:
    n = int(line)
    t0, units = time.process_time(), 0.0
    for _ in range(n):
        units += driver.step()[0]
    print(json.dumps({"cpu": time.process_time() - t0, "units": units}), flush=True)
"""


class Worker:
    """A process that trains one config from one checkout, stepping when told."""

    def __init__(self, root: Path, config: Path):
        env = {**os.environ, "PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1"}
        self.p = subprocess.Popen([sys.executable, "-c", _WORKER, str(root), str(config)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True, env=env, cwd=str(root))

    def run(self, n: int) -> dict:
        self.p.stdin.write(f"{n}\n")
        self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError(f"worker exited ({self.p.wait()})")
        return json.loads(line)

    def close(self) -> None:
        self.p.stdin.close()
        self.p.wait()


def teams(args) -> None:
    old = Path(args.against).resolve()
    if not (old / "deepmaxq").is_dir() or not (old / "envs").is_dir():
        sys.exit(f"--against {old}: not a deepmaxq checkout (needs deepmaxq/ and envs/)")
    cases = [("Taxi", "taxi_maxq_neural.yaml", 1000.0, "CPU s / 1,000 steps", 2000, 1000),
             ("trash", "trash_coop_neural.yaml", 1000.0, "CPU s / 1,000 steps", 6000, 1500),
             ("AGV", "agv_coop_neural.yaml", 1000.0, "CPU s / 1,000 sim s", 6000, 1500)]
    if args.quick:
        cases = [(n, c, per, u, 1000, 200) for n, c, per, u, _, _ in cases]
    print(f"\n{args.team_rounds} interleaved windows per checkout, each process timing its own CPU; medians "
          f"(min-max)\n")
    print("| config | unit | old | new | speed-up (old / new) |")
    print("|---|---|---|---|---|")
    for name, config, per, unit, warmup, window in cases:
        # each checkout trains its own version of the config: today's may use options the old
        # code lacks (agv_coop_neural.yaml: share_tables in neural mode), and "before" is what a
        # user of the old checkout ran
        ws = {"old": Worker(old, old / "configs" / config), "new": Worker(ROOT, ROOT / "configs" / config)}
        for w in ws.values():
            w.run(warmup)
        cost: dict[str, list[float]] = {"old": [], "new": []}
        for _ in range(args.team_rounds):
            for key, w in ws.items():
                r = w.run(window)
                cost[key].append(per * r["cpu"] / max(r["units"], 1e-9))
        for w in ws.values():
            w.close()
        o, n = statistics.median(cost["old"]), statistics.median(cost["new"])
        rng = lambda c: f"{min(c):.2f}-{max(c):.2f}"  # noqa: E731
        print(f"| {config} | {unit} | {o:.2f} ({rng(cost['old'])}) | {n:.2f} ({rng(cost['new'])}) | {o / n:.2f}x |")


def main(argv=None) -> None:
    args = parse_args(argv)
    if not args.only_teams:
        taxi(args)
    if args.against:
        teams(args)


if __name__ == "__main__":
    main()
