"""Deep flat MARL baselines on the AGV task with TorchRL's own parts: IQL, VDN and QMIX.

Both run on :class:`~deepmaxq.envs.agv.torchrl_face.AGVTorchRLEnv`, one step per decision epoch
(the AGV whose action just ended decides), over primitive actions or over the top-level
subtasks DM1..DA4, Wait with the dispatching rules' navigation below them. Parts, in TorchRL's
order env -> model -> buffer -> loss -> target update -> loop:

- model: one MLP shared by the AGVs (their index is one of its inputs), a ``QValueModule`` given
  the Composite action spec, masked by ``("agents", "action_mask")``, so the greedy argmax and
  the target max range over legal actions only; ``EGreedyModule`` (masked too) explores;
- buffer: ``TensorDictReplayBuffer`` over ``LazyTensorStorage``, uniform sampling;
- loss: **IQL** ``DQNLoss`` on per-agent SMDP transitions (an AGV's decision to its next one);
  **VDN** ``QMixerLoss`` with ``VDNMixer`` on the epoch transitions: ``Q_tot = sum_j Q_j(h_j, a_j)``
  where a busy AGV contributes the value of its ongoing action at the features of the decision
  that started it (its mask at the next epoch allows only that action, so the target max is
  that value too); **QMIX** the same with ``QMixer``: ``Q_tot`` a monotonic mix of the
  ``Q_j`` whose weights a hyper-network reads off the face's global ``"state"`` (the shop and
  the fleet's make-up, a width independent of the fleet). All bootstrap with ``gamma ** tau``,
  ``gamma = exp(-beta)``: the TD(0)
  estimator's ``steps_to_next_obs`` key is pointed at ``("next", "tau")``, the simulated seconds
  to the next decision;
- target update: ``SoftUpdate``;
- loop: TorchRL's ``Collector`` steps the epoch env with the exploring policy; its batches are
  VDN's and QMIX's transitions as they are, and :class:`AgentTransitions` stitches them into IQL's
  per-agent transitions (an AGV's reward over its own interval is the epoch rewards in it,
  each discounted by ``exp(-beta * elapsed)``).

Exploration decays linearly in *simulated* time (the same schedule whatever the action space).
Evaluation: the greedy policy on a fresh horizon, ``AGVSim(config, EVAL_SEED + seed, horizon)``,
throughput = deliveries / simulated time: the recipe of MAXQ's AGV evaluation
(``envs/agv/domain.py``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Categorical, Composite, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, QMixer, QValueModule, VDNMixer
from torchrl.objectives import DQNLoss, QMixerLoss, SoftUpdate, ValueEstimators

from deepmaxq.envs.agv.bound import capacity_bound
from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.torchrl_face import AGVTorchRLEnv
from deepmaxq.domain import EVAL_SEED

ALGOS = ("iql", "vdn", "qmix")
GROUP = "agents"
TAU_KEY = ("next", "tau")  # what steps_to_next_obs reads: simulated seconds to the next decision
EPOCH_KEYS = [
    (GROUP, "observation"), (GROUP, "action_mask"), (GROUP, "action"), "state",
    ("next", GROUP, "observation"), ("next", GROUP, "action_mask"), ("next", "state"),
    ("next", "reward"), TAU_KEY, ("next", "done"), ("next", "terminated"),
]  # what a VDN / QMIX replay entry keeps of an epoch


@dataclass
class DeepMARLConfig:
    """One deep baseline run on the AGV task."""

    algo: str = "iql"
    """``"iql"`` (independent DQN), ``"vdn"`` (value decomposition, sum mixer) or ``"qmix"``
    (monotonic mixer conditioned on the global state)."""
    actions: str = "subtask"
    """``"subtask"`` (DM1..DA4, Wait over the rules' navigation) or ``"primitive"`` (8 moves)."""
    sim_time: float = 10_000.0
    """Training budget in simulated seconds (one continuing shop run, as the MAXQ runs)."""
    eval_every: float = 2_000.0
    """Simulated seconds between greedy evaluations (the learning curve)."""
    eval_horizon: float = 2_000.0
    """Length of each evaluation run (simulated seconds, from an empty shop)."""
    seed: int = 0
    """Seeds the training sim, torch and the evaluation horizon (EVAL_SEED + seed)."""
    hidden: int = 64
    """Width of the two hidden layers of the shared Q network."""
    mixing_embed_dim: int = 32
    """QMIX: width of the mixing network's hidden layer (the QMIX paper's 32)."""
    lr: float = 3e-4
    """Adam learning rate, kept small for a stable greedy policy (what a larger one did:
    ``docs/results.md``)."""
    batch_size: int = 64
    """Transitions per gradient step."""
    buffer_size: int = 50_000
    """Replay capacity (transitions)."""
    frames_per_batch: int = 64
    """Epochs the collector gathers between learning phases."""
    updates_per_batch: int = 8
    """Gradient steps per collector batch."""
    warmup: int = 256
    """Transitions in the buffer before learning starts."""
    target_tau: float = 0.005
    """SoftUpdate rate: target <- (1 - target_tau) target + target_tau online."""
    eps_start: float = 1.0
    """Exploration rate at time 0."""
    eps_end: float = 0.05
    """Exploration rate after ``explore_time``."""
    explore_time: float = 3_000.0
    """Simulated seconds over which epsilon decays linearly."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"DeepMARLConfig.algo must be one of {ALGOS} (got {self.algo!r})")

    def epsilon(self, t: float) -> float:
        """Exploration rate at simulated time t."""
        f = min(1.0, t / self.explore_time) if self.explore_time > 0 else 1.0
        return self.eps_start + f * (self.eps_end - self.eps_start)


def q_network(n_in: int, n_act: int, hidden: int) -> nn.Module:
    """The per-agent Q network: features -> one value per action."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, n_act))


def group_policy(net: nn.Module, env: AGVTorchRLEnv) -> TensorDictSequential:
    """Greedy masked policy over the ``agents`` group (every AGV's action values and argmax)."""
    g = GROUP
    return TensorDictSequential(
        TensorDictModule(net, in_keys=[(g, "observation")], out_keys=[(g, "action_value")]),
        QValueModule(
            action_value_key=(g, "action_value"),
            action_mask_key=(g, "action_mask"),
            out_keys=[(g, "action"), (g, "action_value"), (g, "chosen_action_value")],
            spec=env.full_action_spec,
        ),
    )


def flat_policy(net: nn.Module, n_act: int) -> TensorDictSequential:
    """The same network over flat per-agent transitions (IQL's replay entries)."""
    return TensorDictSequential(
        TensorDictModule(net, in_keys=["observation"], out_keys=["action_value"]),
        QValueModule(action_mask_key="action_mask", spec=Composite(action=Categorical(n_act, (), dtype=torch.int64))),
    )


def make_loss(algo: str, net: nn.Module, env: AGVTorchRLEnv, gamma: float, mixing_embed_dim: int = 32):
    """DQNLoss (IQL) or QMixerLoss with VDNMixer (VDN) or QMixer over ``"state"`` (QMIX), TD(0)
    with per-sample discount gamma ** tau."""
    if algo == "iql":
        loss = DQNLoss(flat_policy(net, env.n_act), action_space=Categorical(env.n_act), delay_value=True)
    else:
        if algo == "vdn":
            mix, keys = VDNMixer(n_agents=env.n_agents, device="cpu"), [(GROUP, "chosen_action_value")]
        else:
            mix = QMixer(state_shape=(env.state_size,), mixing_embed_dim=mixing_embed_dim, n_agents=env.n_agents, device="cpu")
            keys = [(GROUP, "chosen_action_value"), "state"]
        mixer = TensorDictModule(mix, in_keys=keys, out_keys=["chosen_action_value"])
        loss = QMixerLoss(group_policy(net, env), mixer, action_space=env.full_action_spec[GROUP, "action"], delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    loss.value_estimator.set_keys(steps_to_next_obs=TAU_KEY)
    return loss


class AgentTransitions:
    """Stitches epoch batches into per-agent SMDP transitions (IQL's replay entries).

    An AGV's transition runs from one of its decisions to its next: its features, mask and
    action then; the features and mask at its next decision; the epoch rewards in between, each
    discounted by ``exp(-beta * (t_epoch - t_decision))``; and ``tau``, the seconds in between.
    Open transitions carry over from one batch to the next.
    """

    def __init__(self, n_agents: int, beta: float):
        self.beta = beta
        self.open: list[dict | None] = [None] * n_agents

    def __call__(self, batch: TensorDict) -> TensorDict | None:
        g = GROUP
        obs = batch[g, "observation"].numpy()
        mask = batch[g, "action_mask"].numpy()
        acting = batch[g, "acting"].numpy()
        action = batch[g, "action"].numpy()
        reward = batch["next", "reward"].numpy()[:, 0]
        tau = batch["next", "tau"].numpy()[:, 0]
        out = []
        for k in range(len(reward)):
            j = int(acting[k].argmax())
            o = self.open[j]
            if o is not None:
                out.append((o["obs"], o["mask"], o["action"], o["reward"], o["tau"], obs[k, j], mask[k, j]))
            self.open[j] = {"obs": obs[k, j], "mask": mask[k, j], "action": int(action[k, j]), "reward": 0.0, "tau": 0.0, "disc": 1.0}
            for o in self.open:
                if o is not None:
                    o["reward"] += o["disc"] * float(reward[k])
                    o["disc"] *= math.exp(-self.beta * float(tau[k]))
                    o["tau"] += float(tau[k])
        if not out:
            return None
        o, m, a, r, t, o2, m2 = zip(*out)
        n = len(out)
        false = torch.zeros(n, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": torch.from_numpy(np.stack(o)),
                "action_mask": torch.from_numpy(np.stack(m)),
                "action": torch.tensor(a, dtype=torch.int64),
                "next": TensorDict(
                    {
                        "observation": torch.from_numpy(np.stack(o2)),
                        "action_mask": torch.from_numpy(np.stack(m2)),
                        "reward": torch.tensor(r, dtype=torch.float32).unsqueeze(-1),
                        "tau": torch.tensor(t, dtype=torch.float32).unsqueeze(-1),
                        "done": false,
                        "terminated": false,
                    },
                    batch_size=(n,),
                ),
            },
            batch_size=(n,),
        )


@torch.no_grad()
def evaluate(policy, config: AGVConfig, actions: str, seed: int, horizon: float) -> dict:
    """Greedy throughput on a fresh horizon (``AGVSim(config, EVAL_SEED + seed, horizon)``)."""
    env = AGVTorchRLEnv(config, actions, horizon=horizon, seed=EVAL_SEED + seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        env.rollout(10**9, policy, break_when_any_done=True, return_contiguous=False)
    bound = capacity_bound(config)
    tp = env.sim.delivered / env.sim.time
    return {"throughput": tp, "capacity_bound": bound, "fraction_of_bound": tp / bound, "delivered": env.sim.delivered}


def train(cfg: DeepMARLConfig, config: AGVConfig | None = None, log=None) -> dict:
    """Train one baseline for ``cfg.sim_time`` simulated seconds; returns the learning curve.

    The result: ``curve`` (rows of ``sim_time``, ``throughput`` (greedy, fresh horizon),
    ``online_throughput`` (while exploring), ``epochs``, ``updates``, ``wall_s``), ``final`` (the
    last row), ``wall_s``, ``parameters`` (trained weights: the Q network and any mixer),
    ``config``. ``log(row)`` is called with each row.
    """
    config = config or AGVConfig()
    torch.manual_seed(cfg.seed)
    env = AGVTorchRLEnv(config, cfg.actions, seed=cfg.seed)
    net = q_network(env.encoder.size, env.n_act, cfg.hidden)
    policy = group_policy(net, env)
    explore = EGreedyModule(
        env.full_action_spec,
        eps_init=float(cfg.eps_start),
        eps_end=float(cfg.eps_end),
        action_key=(GROUP, "action"),
        action_mask_key=(GROUP, "action_mask"),
    )
    loss = make_loss(cfg.algo, net, env, gamma=math.exp(-config.beta), mixing_embed_dim=cfg.mixing_embed_dim)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.lr)
    target = SoftUpdate(loss, tau=cfg.target_tau)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer_size), sampler=RandomSampler(), batch_size=cfg.batch_size
    )
    stitch = AgentTransitions(env.n_agents, config.beta) if cfg.algo == "iql" else None
    collector = Collector(env, TensorDictSequential(policy, explore), frames_per_batch=cfg.frames_per_batch, total_frames=-1, auto_register_policy_transforms=False
    )
    curve: list[dict] = []
    t0 = time.perf_counter()
    next_eval, epochs, updates, delivered0, time0 = cfg.eval_every, 0, 0, 0, 0.0
    try:
        for batch in collector:
            epochs += batch.numel()
            now = float(env.sim.time)
            explore.eps.fill_(cfg.epsilon(now))
            data = stitch(batch) if stitch is not None else batch.select(*EPOCH_KEYS)
            if data is not None:
                buffer.extend(data)
            if len(buffer) >= cfg.warmup:
                for _ in range(cfg.updates_per_batch):
                    out = loss(buffer.sample())
                    optim.zero_grad()
                    out["loss"].backward()
                    optim.step()
                    target.step()
                    updates += 1
            if now >= next_eval or now >= cfg.sim_time:
                next_eval += cfg.eval_every
                online = (env.sim.delivered - delivered0) / (now - time0)
                delivered0, time0 = env.sim.delivered, now
                row = {
                    "sim_time": now,
                    **evaluate(policy, config, cfg.actions, cfg.seed, cfg.eval_horizon),
                    "online_throughput": online,
                    "epochs": epochs,
                    "updates": updates,
                    "loss": float(out["loss"].detach()) if updates else float("nan"),
                    "wall_s": time.perf_counter() - t0,
                }
                curve.append(row)
                if log is not None:
                    log(row)
            if now >= cfg.sim_time:
                break
    finally:
        collector.shutdown()
    n_params = sum(p.numel() for p in loss.parameters())
    return {"config": asdict(cfg), "curve": curve, "final": curve[-1], "wall_s": time.perf_counter() - t0,
            "parameters": n_params}
