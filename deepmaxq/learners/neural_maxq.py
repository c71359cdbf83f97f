"""Neural MAXQ-Q: the stack machine of :mod:`deepmaxq.learners.maxq` with a
:class:`NeuralBackend` -- C, C~ and V held by per-Q-node MLPs (:mod:`deepmaxq.values.neural`),
learned from TorchRL replay buffers through :class:`~deepmaxq.learners.maxq_loss.MaxQLoss`.

Acting, exploration, termination, pseudo-rewards, all-states updating and joint contexts
are the machine's (:class:`~deepmaxq.learners.maxq.MaxQQ`), the same code as the tabular
mode's. What the backend does with the samples the machine hands it:

* every primitive step ``(a, key(s), r)`` goes to the primitive replay buffer (the target
  of ``V(a, s)`` is ``r``);
* every completed child execution of task i gives, for each state ``s_k`` the child
  visited, ``(Q node (i, a), key(s_k), g_k, terminal, R~_i(s'), view(s'))`` in task i's
  ``TensorDictReplayBuffer``. ``g_k`` is the product of the per-step discounts from
  ``s_k`` to ``s'`` (``gamma^N``, or ``exp(-beta tau)`` in continuous time); ``view(s')``
  is the graph view of the end state (the key rows of every Q node reachable from i, with
  the joint context at the end, see :mod:`deepmaxq.values.neural`). At joint levels the key
  of ``s_k`` is ``(key, context at s_k)`` and the view of ``s'`` is built with the context
  at the end, so both contexts travel with the sample as interned key rows
  (``values.q_bank.keys[row]`` decodes them);
* a training step samples a minibatch from every task's buffer and the primitive buffer
  and takes one optimiser step on ``loss_C + loss_Ct + loss_V`` of :class:`MaxQLoss`,
  whose targets are the tabular equations under the target networks.

With ``replay=False`` each sample is used once, at the moment the tabular learner would
apply it, as a batch of one through the same loss (the targets of one child execution are
computed once, before any of its rows is applied, as in the tabular update): with one-hot
features of the full abstracted key, bias-free linear layers initialised to the tabular
init and plain SGD with ``lr = alpha``, the loss ``0.5 (y - w)^2`` gives
``w <- (1 - alpha) w + alpha y`` and the learner reproduces the tabular MAXQ-Q values
(``tests/test_neural_equivalence.py``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict
from typing import Any, Callable, Hashable, Mapping

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from deepmaxq.errors import ConfigError, HierarchyError
from deepmaxq.hierarchy import Hierarchy
from deepmaxq.learners.backend import StateKeys, ValueBackend
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.maxq_loss import MaxQLoss
from deepmaxq.learners.neural_config import NeuralConfig, neural_config
from deepmaxq.values.features import Encoder, FeatureMap, factored_one_hot
from deepmaxq.values.neural import NeuralValues

logging.getLogger("torchrl").setLevel(logging.WARNING)  # LazyTensorStorage logs every init at INFO

_DTYPES = {"float32": torch.float32, "float64": torch.float64}  # NeuralConfig.dtype -> torch
_Q_KEYS = ("start", "discount", "terminal", "pseudo_reward", "next_view")
_LEAF_KEYS = ("start", "reward")


class NeuralBackend(ValueBackend):
    """The neural value backend (see the module docstring).

    hierarchy: the task graph; features: encoders of every Q node's and primitive's key
    (:mod:`deepmaxq.values.features`); config: :class:`NeuralConfig`; alpha: the learning
    rate where ``config.lr`` is None; seed: seeds the backend's ``torch.Generator``
    (initial weights and replay sampling).
    """

    def __init__(self, hierarchy: Hierarchy, features: FeatureMap, config: NeuralConfig | None = None, *,
                 alpha: float = 0.25, seed: int = 0):
        cfg = config or NeuralConfig()
        cfg.validate()
        self.cfg = cfg
        if cfg.num_threads is not None and torch.get_num_threads() != cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        self.h = hierarchy
        self.nodes = hierarchy.nodes
        self.alpha = float(alpha)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.dtype = _DTYPES[cfg.dtype]
        self.values = v = NeuralValues(
            hierarchy,
            features,
            hidden=cfg.hidden,
            leaf_hidden=cfg.leaf_hidden,
            activation=cfg.activation,
            bias=cfg.bias,
            output_init=cfg.output_init,
            dtype=self.dtype,
            batched=cfg.batched,
            target=cfg.replay and cfg.target_every > 0,
            generator=self.generator,
        )
        self.loss = MaxQLoss(v, loss=cfg.loss, delta=cfg.huber_delta)
        self._qslots = {n.id: [v.qidx[(n.id, s.index)] for s in n.slots] for n in hierarchy.composites}
        lr = self._lr = self.alpha if cfg.lr is None else cfg.lr
        params = list(self.loss.parameters())
        if cfg.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(params, lr=lr)
        else:  # the fused kernel is ~3x faster than the per-tensor loop on CPU
            self.optimizer = torch.optim.Adam(params, lr=lr, fused=True)
        self.buffers: dict[int, TensorDictReplayBuffer] = {}
        if cfg.replay:
            for n in hierarchy.composites:
                self.buffers[n.id] = self._make_buffer()
            self.leaf_buffer = self._make_buffer()
        self._pending_leaf: list = []  # samples not yet in the buffers (flush_replay)
        self._pending_q: dict[int, list] = {nid: [] for nid in self.buffers}
        # counters
        self.steps = 0  # primitive steps observed while training (with replay)
        self.grad_steps = 0
        self.samples_used = 0  # transitions consumed by gradient steps
        self.train_time = 0.0
        self.version = 0  # bumped on every parameter change (invalidates the value caches)
        # for metrics(): the last (batch, MaxQLoss output) holding samples of each task (by node
        # id) and of the primitives (-1: the last replayed batch; online: by primitive)
        self._recent: dict[int, tuple[TensorDict, TensorDict]] = {}
        self._views: dict = {}
        self._ev_cache: dict = {}
        self._ev_version = -1

    # ================================================================= setup
    def _make_buffer(self) -> TensorDictReplayBuffer:
        return TensorDictReplayBuffer(
            storage=LazyTensorStorage(self.cfg.buffer_size),
            sampler=RandomSampler(),
            generator=self.generator,
        )

    def bind(self, keys: StateKeys) -> None:
        """A composite at a joint depth must have one depth only (its key carries
        ``context[depth]``, and its MLP's input width depends on being joint)."""
        super().bind(keys)
        self.cache_keys = keys.cache
        if keys.joint_levels == 0:
            return
        depths: dict[int, set] = {self.h.root: {0}}
        for node in reversed(self.h.topological()):  # parents first
            for slot in node.slots:
                for c in self.h.slot_nodes(slot):
                    depths.setdefault(c, set()).update(d + 1 for d in depths.get(node.id, ()))
        for nid, ds in depths.items():
            if not self.nodes[nid].primitive and min(ds) < keys.joint_levels and len(ds) > 1:
                raise HierarchyError(
                    f"task {self.nodes[nid].name!r} is reachable at depths {sorted(ds)}; a joint-level task "
                    f"(depth < {keys.joint_levels}) must have a single depth in the neural learner"
                )

    # ================================================================= graph views
    def _view(self, s, ctx: tuple, nid: int, depth: int) -> tuple[np.ndarray, set]:
        """The graph view of ``s`` covering every node reachable from ``nid`` (at stack depth
        ``depth``) through children that may start in ``s`` -- the nodes the tabular
        ``evaluate(nid, s)`` would visit, and the set of nodes it covers. Memoised per
        (state, context) with ``cache_keys``; a later request extends the same view."""
        entry = self._views.get((s, ctx)) if self.cache_keys else None
        if entry is None:
            entry = (np.zeros(self.values.W, dtype=np.int32), set())
            if self.cache_keys:
                self._views[(s, ctx)] = entry
        if nid not in entry[1]:
            self._fill_view(*entry, s, ctx, nid, depth)
        return entry

    def _own_view(self, s, ctx: tuple, nid: int, depth: int) -> np.ndarray:
        """A view of ``s`` covering ``nid``'s reachable nodes only, to store with a sample:
        what a replay row holds must not depend on what the cache had covered before (a
        resumed run starts with an empty cache). int32: replay holds one per sample."""
        arr = np.zeros(self.values.W, dtype=np.int32)
        self._fill_view(arr, set(), s, ctx, nid, depth)
        return arr

    def _fill_view(self, arr: np.ndarray, done: set, s, ctx: tuple, nid: int, depth: int) -> None:
        """Write into ``arr`` the rows of every node reachable from ``nid`` not in ``done``."""
        v, keys = self.values, self.keys
        Q, nodes = v.Q, self.nodes
        todo = [(nid, depth)]
        while todo:
            n, d = todo.pop()
            if n in done:
                continue
            done.add(n)
            if nodes[n].primitive:
                p = v.pidx[n]
                arr[2 * Q + p] = v.leaf_bank.row(p, keys.leaf(n, s))
                continue
            for slot, child, key in keys.children(n, s):
                q = v.qidx[(n, slot)]
                arr[q] = v.q_bank.row(q, keys.qkey(key, d, ctx, child))
                arr[Q + q] = child
                todo.append((child, d + 1))

    def _evaluation(self, s, ctx: tuple, nid: int, depth: int):
        """(view, evaluate(view)) for one state under the online networks, cached until the
        parameters change."""
        if self._ev_version != self.version:
            self._ev_cache.clear()
            self._ev_version = self.version
        view, covered = self._view(s, ctx, nid, depth)
        hit = self._ev_cache.get((s, ctx))
        if hit is not None and hit[0] == len(covered):
            return view, hit[1]
        with torch.inference_mode():
            ev = self.values.evaluate(torch.from_numpy(view).unsqueeze(0), best=True)
            ev = {"V": ev["V"][0].tolist(), "C": ev["CC"][0, :, 0].tolist(), "best": ev["best"][0].tolist()}
        if self.cache_keys:
            self._ev_cache[(s, ctx)] = (len(covered), ev)
        return view, ev

    # ================================================================= greedy reads
    def evaluate(self, nid: int, s, depth: int, ctx, average: bool = False) -> float:
        """V(i, s) through the graph, batched (see ``NeuralValues.evaluate``)."""
        _, ev = self._evaluation(s, ctx, nid, depth)
        return ev["V"][nid]

    def greedy(self, nid: int, s, depth: int, ctx, average: bool = False):
        """argmax_j [V(j,s) + C~(i,s,j)] -> (slot, child, key, V(j,s), C(i,s,j)) or None."""
        view, ev = self._evaluation(s, ctx, nid, depth)
        j = ev["best"][nid]
        if j < 0:
            return None
        v = self.values
        q = v.qidx[(nid, j)]
        child = int(view[v.Q + q])
        key = next(k for sl, _, k in self.keys.children(nid, s) if sl == j)
        return j, child, self.keys.qkey(key, depth, ctx, child), ev["V"][child], ev["C"][q]

    # ================================================================= samples
    def leaf_sample(self, prim: int, key, reward: float) -> None:
        """Primitive a ran in s with reward r: a sample for V(a, s) <- r."""
        v = self.values
        p = v.pidx[prim]
        item = (p, v.leaf_bank.row(p, key), float(reward))
        if self.cfg.replay:
            self._pending_leaf.append(item)
        else:
            self._learn(TensorDict(leaf=self._leaf_td([item]), batch_size=[]), (prim,))

    def smdp_sample(self, nid: int, slot: int, depth: int, visited, s1, ctx_end, pseudo: float | None) -> None:
        """One replay row per visited state (its own discount; with ``all_states=False`` the
        start state only), all sharing the view of s1 the targets bootstrap from (the zero
        view where task nid ended in s1)."""
        v = self.values
        if not self.cfg.all_states:
            visited = list(visited)[-1:]
        done = pseudo is not None
        if done:
            view1 = np.zeros(v.W, dtype=np.int32)
        else:
            view1 = self._own_view(s1, ctx_end, nid, depth)
            if not view1[self._qslots[nid]].any():  # nothing can run in s1 under this task
                return
            pseudo = 0.0
        rows, gs = [], []
        q = v.qidx[(nid, slot)]
        for key, g in visited:
            rows.append(v.q_bank.row(q, key))
            gs.append(g)
        item = (q, rows, gs, done, float(pseudo), view1)
        if self.cfg.replay:
            self._pending_q[nid].append(item)
            return
        # online: the rows of this execution one at a time, their common targets computed once
        # before any of them is applied (as in the tabular update)
        td = self.loss.value_estimate(self._q_td([item]))
        for b in range(td.shape[0]):
            self._learn(TensorDict(q=td[b : b + 1], batch_size=[]), (nid,))

    def _leaf_td(self, items: list) -> TensorDict:
        return TensorDict(
            {
                "start": torch.tensor([[p, r] for p, r, _ in items], dtype=torch.long),
                "reward": torch.tensor([x for _, _, x in items], dtype=self.dtype),
            },
            batch_size=[len(items)],
        )

    def _q_td(self, items: list) -> TensorDict:
        """Replay rows from completed child executions ``(q, rows, discounts, terminal,
        R~, view of s')``, one row per visited state."""
        n = [len(it[1]) for it in items]
        return TensorDict(
            {
                "start": torch.tensor([[q, r] for q, rows, *_ in items for r in rows], dtype=torch.long),
                "discount": torch.tensor([g for it in items for g in it[2]], dtype=self.dtype),
                "terminal": torch.tensor([it[3] for it, k in zip(items, n) for _ in range(k)], dtype=torch.bool),
                "pseudo_reward": torch.tensor([it[4] for it, k in zip(items, n) for _ in range(k)], dtype=self.dtype),
                "next_view": torch.from_numpy(np.repeat(np.stack([it[5] for it in items]), n, axis=0)),
            },
            batch_size=[sum(n)],
        )

    def flush_replay(self) -> None:
        """Write the samples gathered since the last gradient step into the replay buffers.
        Writing them in one batch per buffer is several times cheaper than one TorchRL
        ``add`` per sample, and the buffers' contents at every sampling are the same."""
        if self._pending_leaf:
            self.leaf_buffer.extend(self._leaf_td(self._pending_leaf))
            self._pending_leaf = []
        for nid, items in self._pending_q.items():
            if items:
                self.buffers[nid].extend(self._q_td(items))
        self._pending_q = {nid: [] for nid in self.buffers}

    # ================================================================= learning
    def _learn(self, td: TensorDict, holds: tuple) -> None:
        """The one update: MaxQLoss on ``td``, one optimiser step on ``loss_C + loss_Ct + loss_V``.
        ``holds``: the tasks (node ids) and primitives (node ids; -1: any) ``td`` has samples of."""
        out = self.loss(td)
        self.optimizer.zero_grad(set_to_none=True)
        (out["loss_C"] + out["loss_Ct"] + out["loss_V"]).backward()
        if self.cfg.max_grad_norm is not None:
            self.values.net.q.clip_grad_norm_(self.cfg.max_grad_norm)
            self.values.net.leaf.clip_grad_norm_(self.cfg.max_grad_norm)
        self.optimizer.step()
        self.version += 1
        for key in holds:
            self._recent[key] = (td, out)

    def after_observe(self) -> None:
        """Train on schedule (replay only): ``updates_per_step`` steps every ``train_every``
        primitive steps from ``learning_starts`` on."""
        if not self.cfg.replay:
            return
        self.steps += 1
        if self.steps >= self.cfg.learning_starts and self.steps % self.cfg.train_every == 0:
            for _ in range(self.cfg.updates_per_step):
                self.train_step()

    def _sample(self, buffers: list[TensorDictReplayBuffer], keys, weight: bool = False) -> TensorDict:
        """A minibatch from each of ``buffers``, concatenated (in this order: the draws).
        ``weight``: each row weighs 1 / its minibatch's size in the loss (``MaxQLoss``), so each
        buffer's loss is the mean over its own minibatch."""
        parts = [buf.sample(self.cfg.batch_size) for buf in buffers]
        sizes = [p.shape[0] for p in parts]
        self.samples_used += sum(sizes)
        batch = {k: torch.cat([p[k] for p in parts]) for k in keys}
        if weight:
            sizes_t = torch.tensor(sizes)
            batch["weight"] = (1.0 / sizes_t.to(self.dtype)).repeat_interleave(sizes_t)
        return TensorDict(batch, batch_size=[sum(sizes)])

    def train_step(self) -> None:
        """One training step on a minibatch from every non-empty buffer: with ``batched``,
        every task's and the primitives' minibatches in one loss and one optimiser step (one
        graph evaluation for all targets, one pass over the stacked networks); otherwise one
        loss and step per task, then one for the primitives (the same updates where there
        are target networks: the tasks' parameters are disjoint)."""
        t0 = time.perf_counter()
        self.flush_replay()
        ready = [(nid, b) for nid, b in self.buffers.items() if len(b) > 0]
        leaf = len(self.leaf_buffer) > 0
        if not ready and not leaf:
            return
        if self.cfg.batched:
            parts = {}
            if ready:
                parts["q"] = self._sample([b for _, b in ready], _Q_KEYS, weight=True)
            if leaf:
                parts["leaf"] = self._sample([self.leaf_buffer], _LEAF_KEYS)
            self._learn(TensorDict(parts, batch_size=[]), (*(nid for nid, _ in ready), *((-1,) if leaf else ())))
        else:
            for nid, b in ready:
                self._learn(TensorDict(q=self._sample([b], _Q_KEYS), batch_size=[]), (nid,))
            if leaf:
                self._learn(TensorDict(leaf=self._sample([self.leaf_buffer], _LEAF_KEYS), batch_size=[]), (-1,))
        self.grad_steps += 1
        if self.cfg.target_every and self.grad_steps % self.cfg.target_every == 0:
            self.values.update_target(self.cfg.tau)
        if self.cfg.lr_end is not None:
            frac = min(1.0, self.grad_steps / max(1, self.cfg.lr_decay_steps))
            for group in self.optimizer.param_groups:
                group["lr"] = self._lr + frac * (self.cfg.lr_end - self._lr)
        self.train_time += time.perf_counter() - t0

    # ================================================================= metrics
    def metrics(self) -> dict[str, float]:
        """``losses/<node>``, ``charts/replay_size/...``, ``charts/grad_steps``,
        ``charts/primitive_steps``, ``charts/updates_per_s``, ``charts/samples_per_s``
        (see :meth:`NeuralMaxQ.metrics`)."""
        out: dict[str, float] = {}
        self.flush_replay()  # replay sizes count every sample seen
        v = self.values
        for td, loss in {id(r[1]): r for r in self._recent.values()}.values():  # each batch once
            parts = []  # (node of each row, row losses): each node's loss is the mean over its rows
            if "q_row_loss" in loss.keys():
                parts.append((v.q_node[td["q", "start"][:, 0]], loss["q_row_loss"]))
            if "leaf_row_loss" in loss.keys():
                parts.append((v.prim_ids[td["leaf", "start"][:, 0]], loss["leaf_row_loss"]))
            for node, rows in parts:
                sums = torch.zeros(v.N, dtype=rows.dtype).index_add_(0, node, rows)
                count = torch.bincount(node, minlength=v.N)
                for n in count.nonzero().squeeze(1).tolist():
                    out[f"losses/{self.nodes[n].name}"] = float(sums[n] / count[n])
        for nid, b in self.buffers.items():
            out[f"charts/replay_size/{self.nodes[nid].name}"] = float(len(b))
        if self.cfg.replay:
            out["charts/replay_size/primitives"] = float(len(self.leaf_buffer))
        out["charts/grad_steps"] = float(self.grad_steps)
        out["charts/primitive_steps"] = float(self.steps)
        out["charts/updates_per_s"] = self.grad_steps / self.train_time if self.train_time > 0 else 0.0
        out["charts/samples_per_s"] = self.samples_used / self.train_time if self.train_time > 0 else 0.0
        return out

    # ================================================================= checkpoints
    def state_dict(self) -> dict:
        """Networks, target networks, interned keys, optimiser, replay contents (storage +
        writer cursor), counters and the torch generator -- tensors and plain Python only,
        for ``torch.load(weights_only=True)``."""
        self.flush_replay()

        def rb_state(b: TensorDictReplayBuffer) -> dict:
            sd = b.state_dict()
            sd["_rng"] = None  # the backend's generator is saved once, below
            return sd

        return {
            "values": self.values.state_dict(),
            "config": asdict(self.cfg),
            "optimizer": self.optimizer.state_dict(),
            "replay": {self.nodes[nid].name: rb_state(b) for nid, b in self.buffers.items()},
            "leaf_replay": rb_state(self.leaf_buffer) if self.cfg.replay else None,
            "torch_generator": self.generator.get_state(),
            "counters": {
                "steps": self.steps,
                "grad_steps": self.grad_steps,
                "samples_used": self.samples_used,
                "train_time": self.train_time,
            },
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` wrote."""
        self.values.load_state_dict(state["values"])
        self._pending_leaf, self._pending_q = [], {nid: [] for nid in self.buffers}
        self.optimizer.load_state_dict(state["optimizer"])
        for name, sd in state["replay"].items():
            self.buffers[self.h.by_name[name].id].load_state_dict(sd)
        if state["leaf_replay"] is not None:
            self.leaf_buffer.load_state_dict(state["leaf_replay"])
        self.generator.set_state(state["torch_generator"])
        c = state["counters"]
        self.steps, self.grad_steps = int(c["steps"]), int(c["grad_steps"])
        self.samples_used, self.train_time = int(c["samples_used"]), float(c["train_time"])
        self.version += 1
        self._views.clear()


class NeuralMaxQ(MaxQQ):
    """MAXQ-Q with neural value functions: a :class:`MaxQQ` whose backend is a
    :class:`NeuralBackend` (see the module docstring).

    Parameters (beyond :class:`MaxQQ`'s)
    ----------
    features: encoders of every Q node's and primitive's key (:mod:`deepmaxq.values.features`).
    config: :class:`NeuralConfig`.
    seed: seeds the learner's ``torch.Generator`` (initial weights and replay sampling).

    ``alpha`` is used only where ``config.lr`` is None. ``rng`` drives exploration, as in
    the tabular learner; with the same rng and equal values the two make the same choices.
    """

    def __init__(
        self,
        hierarchy: Hierarchy,
        *,
        features: FeatureMap,
        config: NeuralConfig | None = None,
        alpha: float = 0.25,
        gamma: float = 1.0,
        epsilon: EpsilonSchedule | None = None,
        rng: np.random.Generator | None = None,
        seed: int = 0,
        joint_levels: int = 0,
        context: Callable[[int], Hashable] | None = None,
        cache_keys: bool = True,
    ):
        backend = NeuralBackend(hierarchy, features, config, alpha=alpha, seed=seed)
        super().__init__(hierarchy, gamma=gamma, epsilon=epsilon, rng=rng, joint_levels=joint_levels,
                         context=context, cache_keys=cache_keys, backend=backend)

    @property
    def cfg(self) -> NeuralConfig:
        """The :class:`NeuralConfig`."""
        return self.backend.cfg

    @property
    def buffers(self) -> dict[int, TensorDictReplayBuffer]:
        """Each composite task's replay buffer, by node id (empty with ``replay=False``)."""
        return self.backend.buffers

    @property
    def leaf_buffer(self) -> TensorDictReplayBuffer:
        """The primitives' replay buffer."""
        return self.backend.leaf_buffer

    @property
    def grad_steps(self) -> int:
        """Training steps taken (replay)."""
        return self.backend.grad_steps

    @property
    def train_time(self) -> float:
        """Wall-clock seconds spent in training steps."""
        return self.backend.train_time

    def train_step(self) -> None:
        """One gradient step on a minibatch from every buffer (``observe`` calls it on schedule)."""
        self.backend.train_step()

    def flush_replay(self) -> None:
        """Write the samples gathered since the last gradient step into the replay buffers."""
        self.backend.flush_replay()

    def metrics(self) -> dict[str, float]:
        """Scalars for the run loop, under stable tags:

        ``losses/<node>`` (the loss of the last minibatch holding samples of each composite
        task's C/C~ and of each primitive's V), ``charts/replay_size/<node>``
        (``charts/replay_size/primitives``), ``charts/epsilon/<node>``,
        ``charts/grad_steps``, ``charts/updates_per_s`` (gradient steps per second of
        training time), ``charts/samples_per_s`` (replayed transitions per second of
        training time), ``charts/primitive_steps``.
        """
        out = self.backend.metrics()
        for n in self.h.composites:
            out[f"charts/epsilon/{n.name}"] = float(self.epsilon(self.decisions[n.id]))
        return out


def build_neural_maxq(
    hierarchy: Hierarchy,
    *,
    encoder: FeatureMap | Mapping[str, Any] | None = None,
    neural: NeuralConfig | Mapping[str, Any] | None = None,
    alpha: float,
    gamma: float,
    epsilon: EpsilonSchedule | None,
    rng: np.random.Generator,
    seed: int,
    joint_levels: int = 0,
    context: Callable[[int], Hashable] | None = None,
    context_encoder: Encoder | None = None,
    init: float | None = None,
    cache_keys: bool = True,
) -> NeuralMaxQ:
    """The neural MAXQ-Q learner for ``hierarchy``.

    encoder: a :class:`FeatureMap`, or a cardinality table for
        :func:`~deepmaxq.values.features.factored_one_hot` (then ``context_encoder``
        encodes the others' subtasks at joint levels).
    neural: a :class:`NeuralConfig` or the config's ``neural:`` section as a dict.
    init: the tabular init; used as ``output_init`` where a dict section does not set it.
    The rest as for :class:`MaxQQ`; ``seed`` seeds the learner's torch generator.
    """
    if encoder is None:
        raise ConfigError("neural mode needs feature encoders for this hierarchy (encoder=...)")
    cfg = neural_config(neural, **({} if init is None else {"output_init": float(init)}))
    if not isinstance(encoder, FeatureMap):
        encoder = factored_one_hot(hierarchy, encoder, joint_levels=joint_levels, context=context_encoder)
    return NeuralMaxQ(
        hierarchy,
        features=encoder,
        config=cfg,
        alpha=alpha,
        gamma=gamma,
        epsilon=epsilon,
        rng=rng,
        seed=seed,
        joint_levels=joint_levels,
        context=context,
        cache_keys=cache_keys,
    )
