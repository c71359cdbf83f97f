"""Neural MAXQ-Q: the stack machine of :mod:`deepmaxq.learners.maxq` with a
:class:`NeuralBackend` -- C, C~ and V held by per-Q-node MLPs (:mod:`deepmaxq.values.neural`),
learned from a TorchRL replay buffer through :class:`~deepmaxq.learners.maxq_loss.MaxQLoss`.

Acting, exploration, termination, pseudo-rewards, all-states updating and joint contexts
are the machine's (:class:`~deepmaxq.learners.maxq.MaxQQ`), the same code as the tabular
mode's. What the backend does with the samples the machine hands it:

* every primitive step ``(a, key(s), r)`` is a row of the primitives' segment of the replay
  buffer (the target of ``V(a, s)`` is ``r``);
* every completed child execution of task i gives, for each state ``s_k`` the child
  visited, a row ``(Q node (i, a), key(s_k), g_k, terminal, R~_i(s'), view(s'))`` in task
  i's segment. ``g_k`` is the product of the per-step discounts from ``s_k`` to ``s'``
  (``gamma^N``, or ``exp(-beta tau)`` in continuous time); ``view(s')`` is the graph view of
  the end state (the key rows of every Q node reachable from i, with the joint context at
  the end, see :mod:`deepmaxq.values.neural`), stored as an id into the learner's
  :class:`~deepmaxq.values.neural.ViewTable`. At joint levels the key of ``s_k`` is ``(key,
  context at s_k)`` and the view of ``s'`` is built with the context at the end, so both
  contexts travel with the sample as interned key rows (``values.q_bank.keys[row]`` decodes
  them);
* a training step draws ``batch_size`` rows from every non-empty segment -- one ``sample``
  of the one buffer -- and takes one optimiser step on ``loss_C + loss_Ct + loss_V`` of
  :class:`MaxQLoss`, whose targets are the tabular equations under the target networks,
  read from a :class:`~deepmaxq.values.neural.TargetCache` (each distinct end-state view is
  evaluated once per target update, not once per row per step).

The replay buffer is one TorchRL ``TensorDictReplayBuffer`` per learner over a preallocated
``TensorStorage``: segment k (task k, the primitives last) is a ring of ``buffer_size`` rows
of its own, written by a :class:`SegmentWriter` (the row's ``task`` entry says where) and
drawn from by a :class:`StratifiedSampler`. ``buffers[task]`` and ``leaf_buffer`` read one
segment.

With ``replay=False`` each sample is used once, at the moment the tabular learner would
apply it, as a batch of one through the same loss (the targets of one child execution are
computed once, before any of its rows is applied, as in the tabular update): with one-hot
features of the full abstracted key, bias-free linear layers initialised to the tabular
init and plain SGD with ``lr = alpha``, the loss ``0.5 (y - w)^2`` gives
``w <- (1 - alpha) w + alpha y`` and the learner reproduces the tabular MAXQ-Q values
(``tests/test_neural_equivalence.py``).

Acting evaluates one state's view in numpy over views of the weights
(:meth:`~deepmaxq.values.neural.NeuralValues.evaluate_one`), cached per state until the
parameters change.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict
from typing import Any, Callable, Hashable, Mapping

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.writers import Writer

from deepmaxq.errors import CheckpointError, ConfigError, HierarchyError
from deepmaxq.hierarchy import Hierarchy
from deepmaxq.learners.backend import StateKeys, ValueBackend
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.maxq_loss import MaxQLoss
from deepmaxq.learners.neural_config import NeuralConfig, neural_config, resolve_device
from deepmaxq.values.features import Encoder, FeatureMap, factored_one_hot
from deepmaxq.values.neural import NeuralValues, StackedMLP, TargetCache, ViewTable

logging.getLogger("torchrl").setLevel(logging.WARNING)

_DTYPES = {"float32": torch.float32, "float64": torch.float64}  # NeuralConfig.dtype -> torch
# entries of each per-state memo before it starts afresh: above Taxi's, trash's and the firefighters'
# state counts (500, 1,984, 2,916 per agent; with a joint context a coop robot meets more pairs);
# 4x more held more memory and ran no faster (docs/results.md)
MEMO_LIMIT = 1 << 12
VIEWS_COMPACT_AT = 1 << 13  # views interned before the first compaction of the view table
VIEWS_GROWTH = 2.0  # the next compaction when the table is this many times what the last one kept
KEYS_COMPACT_AT = 1 << 14  # rows of a key bank before its first compaction (then VIEWS_GROWTH as for views)


class BoundedDict(dict):
    """A memo that empties itself when it reaches ``limit`` entries (reads stay plain
    ``dict`` reads; only a new entry pays the size check)."""

    def __init__(self, limit: int | None = None):
        super().__init__()
        self.limit = int(MEMO_LIMIT if limit is None else limit)

    def __setitem__(self, key, value) -> None:
        if len(self) >= self.limit:
            self.clear()
        super().__setitem__(key, value)


class SegmentWriter(Writer):
    """A TorchRL writer for one storage split into segments: segment k holds rows
    ``[offsets[k], offsets[k] + sizes[k])`` as a ring of its own (its oldest row is
    overwritten first), and a row goes to the segment its ``task`` entry names.
    ``count[k]``: rows segment k holds."""

    def __init__(self, sizes: list[int]):
        super().__init__()
        self.sizes = [int(n) for n in sizes]
        self.offsets = [int(x) for x in np.concatenate([[0], np.cumsum(self.sizes)[:-1]])]
        self._empty()

    def add(self, data) -> int:
        return int(self.extend(data.unsqueeze(0))[0])

    def place(self, tasks) -> tuple[list[int], list[int] | None]:
        """Storage indices for new rows of segments ``tasks`` (in order), advancing the
        cursors; and, where a segment wrapped within these rows, the positions of the rows
        that survive (its last ones), else None."""
        index = []
        cursor, count, sizes, offsets = self.cursor, self.count, self.sizes, self.offsets
        for t in tasks:
            c = cursor[t]
            index.append(offsets[t] + c)
            cursor[t] = c + 1 if c + 1 < sizes[t] else 0
            if count[t] < sizes[t]:
                count[t] += 1
        if len(set(index)) == len(index):
            return index, None
        last = {i: k for k, i in enumerate(index)}
        keep = sorted(last.values())
        return [index[k] for k in keep], keep

    def extend(self, data) -> torch.Tensor:
        index, keep = self.place(data.get("task").tolist())
        if keep is not None:
            data = data[torch.tensor(keep)]
        index = torch.tensor(index, dtype=torch.long)
        self._storage.set(index, data)
        return index

    def _empty(self, empty_write_count: bool = True) -> None:
        self.cursor = [0] * len(self.sizes)
        self.count = [0] * len(self.sizes)

    def dumps(self, path):  # pragma: no cover - state_dict is the checkpoint path
        raise NotImplementedError("SegmentWriter: use state_dict")

    def loads(self, path):  # pragma: no cover
        raise NotImplementedError("SegmentWriter: use load_state_dict")

    def state_dict(self) -> dict[str, Any]:
        return {"cursor": list(self.cursor), "count": list(self.count)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.cursor = [int(c) for c in state_dict["cursor"]]
        self.count = [int(c) for c in state_dict["count"]]


class StratifiedSampler(Sampler):
    """A TorchRL sampler over a :class:`SegmentWriter`'s storage: a batch of ``n`` rows is
    ``n / (non-empty segments)`` rows drawn uniformly, with replacement, from each non-empty
    segment, segment by segment in order. One draw of ``generator`` per batch; the segments'
    fill counts are the writer's host-side counters (no read of the storage)."""

    requires_shared_state = False

    def __init__(self, writer: SegmentWriter, generator: torch.Generator):
        self.writer = writer
        self.generator = generator

    def ready(self) -> list[int]:
        """The non-empty segments."""
        return [k for k, c in enumerate(self.writer.count) if c > 0]

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        ready = self.ready()
        if not ready or batch_size % len(ready):
            raise RuntimeError(f"StratifiedSampler: {batch_size} rows do not split over {len(ready)} segments")
        per, w = batch_size // len(ready), self.writer
        dev = self.generator.device
        u = torch.rand((len(ready), per), generator=self.generator, dtype=torch.float64, device=dev)
        if dev.type == "cpu":  # the same float64 arithmetic in numpy: four array ops instead of ten torch ones
            count = np.array([w.count[k] for k in ready])[:, None]
            index = np.minimum((u.numpy() * count).astype(np.int64), count - 1)
            index += np.array([w.offsets[k] for k in ready])[:, None]
            return torch.from_numpy(index.reshape(-1)), {}
        count = torch.tensor([w.count[k] for k in ready], device=dev).unsqueeze(1)
        offset = torch.tensor([w.offsets[k] for k in ready], device=dev).unsqueeze(1)
        return (u * count).long().clamp_max_(count - 1).add_(offset).view(-1), {}

    def _empty(self):
        pass

    def dumps(self, path):  # pragma: no cover
        pass

    def loads(self, path):  # pragma: no cover
        pass

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        return


class LeanAdam(torch.optim.Adam):
    """``torch.optim.Adam(fused=True)`` whose :meth:`step`, once every parameter has its
    state and a gradient, calls the fused kernel itself: the same update (the same kernel on
    the same tensors), without the general optimiser's per-step Python, which is most of
    the time of a step on networks this small. Anything else goes through ``Adam.step``.

    ``step`` is also left out of ``Optimizer``'s per-call wrapper (a profiler record and the
    step hooks: a visible share of a Taxi step, ``scripts/bench_neural.py``), so step hooks
    are refused."""

    def __init__(self, params, **kwargs):
        super().__init__(params, **{**kwargs, "fused": True})
        self._fast = None  # (params, exp_avgs, exp_avg_sqs, steps) once the state exists

    def _patch_step_function(self) -> None:
        """Leave :meth:`step` unwrapped (see the class docstring)."""
        self._zero_grad_profile_name = f"Optimizer.zero_grad#{type(self).__name__}.zero_grad"

    def register_step_pre_hook(self, hook):
        raise NotImplementedError("LeanAdam runs no step hooks (its step is not Optimizer's wrapped one)")

    register_step_post_hook = register_step_pre_hook

    def _prepare(self):
        group = self.param_groups[0]
        if len(self.param_groups) != 1 or group["amsgrad"] or group["maximize"] or group["decoupled_weight_decay"]:
            return None
        params = group["params"]
        if not all(p in self.state and "exp_avg" in self.state[p] for p in params):
            return None
        st = [self.state[p] for p in params]
        return params, [x["exp_avg"] for x in st], [x["exp_avg_sq"] for x in st], [x["step"] for x in st]

    @torch.no_grad()
    def step(self, closure=None):
        """One Adam update (see the class docstring)."""
        fast = self._fast
        if closure is None and fast is not None:
            params, exp_avgs, exp_avg_sqs, steps = fast
            grads = [p.grad for p in params]
            if all(g is not None for g in grads):
                group = self.param_groups[0]
                beta1, beta2 = group["betas"]
                torch._foreach_add_(steps, 1)
                torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"],
                                   beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                                   maximize=False)
                return None
        out = super().step(closure)
        self._fast = self._prepare()
        return out

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        self._fast = None


class Segment:
    """One task's (or the primitives') rows of the learner's replay buffer: ``len`` and
    ``[index]`` over them, oldest first until the ring wraps (then in storage order)."""

    def __init__(self, replay: TensorDictReplayBuffer, writer: SegmentWriter, k: int):
        self.replay, self.writer, self.k = replay, writer, k

    def __len__(self) -> int:
        return self.writer.count[self.k]

    def __getitem__(self, index):
        off = self.writer.offsets[self.k]
        return self.replay.storage[off : off + len(self)][index]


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
        self.device = torch.device(resolve_device(cfg.device))
        self.h = hierarchy
        self.nodes = hierarchy.nodes
        self.alpha = float(alpha)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)  # initial weights (and CPU sampling)
        self.dtype = _DTYPES[cfg.dtype]
        with self._threads():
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
                device=self.device,
            )
        self.views = ViewTable(v.W, self.device)
        self.targets = TargetCache(v, self.views)
        self.loss = MaxQLoss(v, loss=cfg.loss, delta=cfg.huber_delta, targets=self.targets)
        if cfg.compile:
            self.loss.compile_core()
        self._qslots = {n.id: [v.qidx[(n.id, s.index)] for s in n.slots] for n in hierarchy.composites}
        lr = self._lr = self.alpha if cfg.lr is None else cfg.lr
        params = list(self.loss.parameters())
        if cfg.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(params, lr=lr)
        else:  # the fused kernel is ~3x faster than the per-tensor loop on CPU
            self.optimizer = LeanAdam(params, lr=lr)
        self._params = params
        # ---- replay: one buffer, a segment per composite task and one for the primitives
        self.segment = {n.id: k for k, n in enumerate(hierarchy.composites)}
        self._segment_task = list(self.segment)  # segment -> task node id
        self.leaf_segment = len(self.segment)
        if self.device.type == "cpu":
            self.sample_generator = self.generator
        else:  # indices are drawn where the storage is: no host round trip per step
            self.sample_generator = torch.Generator(self.device).manual_seed(self.seed)
        self.replay: TensorDictReplayBuffer | None = None
        self.buffers: dict[int, Segment] = {}
        self.leaf_buffer: Segment | None = None
        self._cols: dict[str, torch.Tensor] = {}  # the storage's fields (direct I/O)
        self._np_cols: dict[str, np.ndarray] | None = None
        if cfg.replay:
            self.writer = SegmentWriter([cfg.buffer_size] * (self.leaf_segment + 1))
            self.replay = TensorDictReplayBuffer(
                storage=TensorStorage(self._empty_rows(sum(self.writer.sizes)), max_size=sum(self.writer.sizes)),
                sampler=StratifiedSampler(self.writer, self.sample_generator),
                writer=self.writer,
            )
            self.buffers = {nid: Segment(self.replay, self.writer, k) for nid, k in self.segment.items()}
            self.leaf_buffer = Segment(self.replay, self.writer, self.leaf_segment)
            self._bind_storage()
        self._pending: list[tuple] = []  # rows not yet in the buffer (flush_replay)
        self._weights: dict[int, torch.Tensor] = {}
        self._compact_at = VIEWS_COMPACT_AT  # view-table size that triggers the next compaction
        self._keys_compact_at = KEYS_COMPACT_AT  # key-bank size (either bank) that triggers the next one
        # counters
        self.steps = 0  # primitive steps observed while training (with replay)
        self.grad_steps = 0  # training steps (replay) -- one optimiser update each when batched
        self.updates = 0  # optimiser updates (replay and online)
        self.samples_used = 0  # transitions consumed by updates
        self.train_time = 0.0  # wall-clock seconds of training steps and online updates
        self.version = 0  # bumped on every parameter change (invalidates the value caches)
        # for metrics(): the last batch holding samples of each task (by node id) and of the
        # primitives (-1: the last replayed batch; online: by primitive), as (Q rows' start,
        # their losses, primitive rows' start, their losses)
        self._recent: dict[int, tuple] = {}
        self._views = BoundedDict()  # (s, ctx) -> (view, covered-node flags): acting
        self._view_ids = BoundedDict()  # (s', ctx, task, depth) -> view id: replay rows
        self._ev_cache = BoundedDict()  # (s, ctx) -> evaluation under the current version (acting)
        self._ev_version = -1
        self._host_eval = isinstance(v.net.q, StackedMLP)

    # ================================================================= setup
    def _empty_rows(self, n: int) -> TensorDict:
        """``n`` zero replay rows (the preallocated storage)."""
        dev = self.device
        return TensorDict(
            {
                "task": torch.zeros(n, dtype=torch.long, device=dev),
                "start": torch.zeros((n, 2), dtype=torch.long, device=dev),
                "discount": torch.zeros(n, dtype=self.dtype, device=dev),
                "terminal": torch.zeros(n, dtype=torch.bool, device=dev),
                "pseudo_reward": torch.zeros(n, dtype=self.dtype, device=dev),
                "next_view_id": torch.zeros(n, dtype=torch.long, device=dev),
                "reward": torch.zeros(n, dtype=self.dtype, device=dev),
            },
            batch_size=[n],
            device=dev,
        )

    def _threads(self):
        """``num_threads`` for the learner's own torch work, the caller's setting restored after."""
        return _Threads(self.cfg.num_threads)

    shareable = True  # homogeneous agents may read and train one backend (maxq_team's share_tables)

    def bind(self, keys: StateKeys) -> None:
        """A composite at a joint depth must have one depth only (its key carries
        ``context[depth]``, and its MLP's input width depends on being joint). The machine's
        per-state key memos are bounded here (:class:`BoundedDict`)."""
        first = getattr(self, "keys", None) is None
        super().bind(keys)
        if keys.cache:
            keys._cache = [BoundedDict() for _ in keys._cache]
            self._key_memos = [*getattr(self, "_key_memos", []), *keys._cache]
        if not first:
            return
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
    def _view(self, s, ctx: tuple, nid: int, depth: int) -> tuple[np.ndarray, bytearray]:
        """The graph view of ``s`` covering every node reachable from ``nid`` (at stack depth
        ``depth``) through children that may start in ``s`` -- the nodes the tabular
        ``evaluate(nid, s)`` would visit, and which nodes it covers (a ``bytearray`` flag per
        node: 84 B for AGV's 27 nodes where a ``set`` took up to 2.2 KB). Memoised per (state,
        context) with ``cache_keys``; a later request extends the same view."""
        entry = self._views.get((s, ctx)) if self.cache_keys else None
        if entry is None:
            entry = (np.zeros(self.values.W, dtype=np.int32), bytearray(self.values.N))
            if self.cache_keys:
                self._views[(s, ctx)] = entry
        if not entry[1][nid]:
            self._fill_view(*entry, s, ctx, nid, depth)
        return entry

    def _own_view(self, s, ctx: tuple, nid: int, depth: int) -> np.ndarray:
        """A view of ``s`` covering ``nid``'s reachable nodes only, to store with a sample:
        what a replay row holds must not depend on what the cache had covered before (a
        resumed run starts with an empty cache)."""
        arr = np.zeros(self.values.W, dtype=np.int32)
        self._fill_view(arr, bytearray(self.values.N), s, ctx, nid, depth)
        return arr

    def _fill_view(self, arr: np.ndarray, done: bytearray, s, ctx: tuple, nid: int, depth: int) -> None:
        """Write into ``arr`` the rows of every node reachable from ``nid`` not flagged in
        ``done`` (flagging them)."""
        v, keys = self.values, self.keys
        Q, nodes = v.Q, self.nodes
        todo = [(nid, depth)]
        while todo:
            n, d = todo.pop()
            if done[n]:
                continue
            done[n] = 1
            if nodes[n].primitive:
                p = v.pidx[n]
                arr[2 * Q + p] = v.leaf_bank.row(p, keys.leaf(n, s))
                continue
            for slot, child, key in keys.children(n, s):
                q = v.qidx[(n, slot)]
                arr[q] = v.q_bank.row(q, keys.qkey(key, d, ctx, child))
                arr[Q + q] = child
                todo.append((child, d + 1))

    def _view_id(self, s1, ctx: tuple, nid: int, depth: int) -> int:
        """The view id of ``_own_view(s1, ...)`` (0 where nothing can run in s1 under ``nid``),
        memoised per (state, context, task)."""
        k = (s1, ctx, nid, depth)
        i = self._view_ids.get(k) if self.cache_keys else None
        if i is None:
            view = self._own_view(s1, ctx, nid, depth)
            i = self.views.intern(view) if view[self._qslots[nid]].any() else 0
            if self.cache_keys:
                self._view_ids[k] = i
        return i

    def view_of(self, ids) -> np.ndarray:
        """The views with ids ``ids`` (replay rows hold ids: ``next_view_id``), ``(n, W)``."""
        return np.stack([self.views.view(int(i)) for i in np.asarray(ids).reshape(-1)])

    def _evaluation(self, s, ctx: tuple, nid: int, depth: int):
        """(view, (V, C, best)) of the subgraph ``nid`` reaches in one state, under the online
        networks; cached per state until the parameters change (an evaluation for a task
        serves every task below it: a descent from the root evaluates once)."""
        if self._ev_version != self.version:
            self._ev_cache.clear()
            self._ev_version = self.version
        view, covered = self._view(s, ctx, nid, depth)
        hit = self._ev_cache.get((s, ctx))
        n_covered = covered.count(1)
        if hit is not None and hit[0] == n_covered and nid in hit[1]:
            return view, hit[2]
        if self._host_eval:
            V, CC, best = self.values.evaluate_one(view, self.version, nid)
            done = self.values.reach(nid)
        else:
            with self._threads(), torch.inference_mode():
                ev = self.values.evaluate(torch.from_numpy(view).unsqueeze(0).to(self.device), best=True)
                V, CC, best = (ev[k][0].cpu().numpy() for k in ("V", "CC", "best"))
            done = self.values.reach(self.h.root)
        ev = (V, CC, best)
        if self.cache_keys:
            self._ev_cache[(s, ctx)] = (n_covered, done, ev)
        return view, ev

    # ================================================================= greedy reads
    def evaluate(self, nid: int, s, depth: int, ctx, average: bool = False) -> float:
        """V(i, s) through the graph (see ``NeuralValues.evaluate_one``); for a primitive, its
        leaf network at the primitive's key, as the tabular backend's first case (the graph
        evaluation covers composites only: asked for a primitive it raised KeyError)."""
        if self.nodes[nid].primitive:
            return self.values.leaf(nid, self.keys.leaf(nid, s))
        _, ev = self._evaluation(s, ctx, nid, depth)
        return float(ev[0][nid])

    def greedy(self, nid: int, s, depth: int, ctx, average: bool = False, skip=()):
        """argmax_j [V(j,s) + C~(i,s,j)] -> (slot, child, key, V(j,s), C(i,s,j)) or None, over
        the children not in ``skip`` (node ids claimed out: ``MaxQQ.claimants``)."""
        view, (V, CC, best) = self._evaluation(s, ctx, nid, depth)
        v = self.values
        if skip:  # the evaluation's argmax ranged over every child: choose again without these
            pick = None
            for sl, child, key in self.keys.children(nid, s):
                q = v.qidx[(nid, sl)]
                if child not in skip and (pick is None or V[child] + CC[q, 1] > pick[0]):
                    pick = (V[child] + CC[q, 1], sl, child, key, q)
            if pick is None:
                return None
            _, j, child, key, q = pick
            return j, child, self.keys.qkey(key, depth, ctx, child), float(V[child]), float(CC[q, 0])
        j = int(best[nid])
        if j < 0:
            return None
        q = v.qidx[(nid, j)]
        child = int(view[v.Q + q])
        key = next(k for sl, _, k in self.keys.children(nid, s) if sl == j)
        return j, child, self.keys.qkey(key, depth, ctx, child), float(V[child]), float(CC[q, 0])

    # ================================================================= samples
    def leaf_sample(self, prim: int, key, reward: float) -> None:
        """Primitive a ran in s with reward r: a sample for V(a, s) <- r."""
        v = self.values
        p = v.pidx[prim]
        if self.cfg.replay:
            self._pending.append((self.leaf_segment, p, v.leaf_bank.row(p, key), 0.0, False, 0.0, 0, float(reward)))
            return
        dev = self.device
        start = torch.tensor([[p, v.leaf_bank.row(p, key)]], dtype=torch.long, device=dev)
        self._update(None, (start, torch.tensor([float(reward)], dtype=self.dtype, device=dev)), (prim,))

    def smdp_sample(self, nid: int, slot: int, depth: int, visited, s1, ctx_end, pseudo: float | None) -> None:
        """One replay row per visited state (its own discount; with ``all_states=False`` the
        start state only), all sharing the view of s1 the targets bootstrap from (the zero
        view where task nid ended in s1)."""
        v = self.values
        if not self.cfg.all_states:
            visited = list(visited)[-1:]
        done = pseudo is not None
        q = v.qidx[(nid, slot)]
        if self.cfg.replay:
            if done:
                vid = 0
            else:
                vid = self._view_id(s1, ctx_end, nid, depth)
                if vid == 0:  # nothing can run in s1 under this task: no sample to learn from
                    return
                pseudo = 0.0
            seg, row, pseudo = self.segment[nid], v.q_bank.row, float(pseudo)
            self._pending.extend((seg, q, row(q, key), g, done, pseudo, vid, 0.0) for key, g in visited)
            return
        if done:
            view1 = np.zeros(v.W, dtype=np.int32)
        else:
            view1 = self._own_view(s1, ctx_end, nid, depth)
            if not view1[self._qslots[nid]].any():
                return
            pseudo = 0.0
        visited = list(visited)
        n, dev = len(visited), self.device
        start = torch.tensor([[q, v.q_bank.row(q, key)] for key, _ in visited], dtype=torch.long, device=dev)
        # online: the rows of this execution one at a time, their common targets computed once
        # before any of them is applied (as in the tabular update)
        with self._threads():
            y, yt = self.loss.targets_of(
                start, torch.tensor([g for _, g in visited], dtype=self.dtype, device=dev),
                torch.full((n,), done, device=dev), torch.full((n,), float(pseudo), dtype=self.dtype, device=dev),
                next_view=torch.from_numpy(view1).to(dev).expand(n, -1))
        for b in range(n):
            self._update((start[b : b + 1], y[b : b + 1], yt[b : b + 1], None), None, (nid,))

    def flush_replay(self) -> None:
        """Write the samples gathered since the last gradient step into the replay storage:
        the writer places them (its segment rings), and each field is written with one
        indexed assignment into the preallocated storage (numpy views of its memory on the
        CPU). The buffer's contents at every sampling are those of writing each sample as it
        came. (``replay.extend(td)`` does the same through TorchRL's ``extend``, ~5x slower
        per step: scripts/bench_neural.py.)"""
        if not self._pending:
            return
        task, q, row, g, term, pseudo, vid, reward = zip(*self._pending)
        self._pending = []
        index, keep = self.writer.place(task)
        cols = {"task": task, "start": list(zip(q, row)), "discount": g, "terminal": term, "pseudo_reward": pseudo,
                "next_view_id": vid, "reward": reward}
        if keep is not None:
            cols = {k: [c[i] for i in keep] for k, c in cols.items()}
        if self._np_cols is not None:
            for k, c in cols.items():
                self._np_cols[k][index] = c
        else:
            at = torch.tensor(index, dtype=torch.long).to(self.device)
            for k, c in cols.items():
                col = self._cols[k]
                col.index_copy_(0, at, torch.tensor(c, dtype=col.dtype).to(self.device))
        if len(self.views) >= self._compact_at:
            self._compact_views()
        if max(len(self.values.q_bank), len(self.values.leaf_bank)) >= self._keys_compact_at:
            self._compact_keys()

    def _bind_storage(self) -> None:
        """The storage's field tensors (and numpy views of them on the CPU), for direct I/O."""
        self._cols = dict(self.replay.storage._storage.items())
        self._np_cols = {k: t.numpy() for k, t in self._cols.items()} if self.device.type == "cpu" else None

    def _compact_views(self) -> None:
        """Drop the views no replay row refers to any more (rows overwritten by newer ones),
        renumbering the rest (in the storage, the target cache and the memo)."""
        ids = self._cols["next_view_id"]
        remap = self.views.compact(torch.unique(ids).cpu().numpy())
        ids.copy_(torch.from_numpy(remap).to(ids.device)[ids])
        self.targets.compacted(np.flatnonzero(remap >= 0))
        self._view_ids.clear()
        self._compact_at = max(VIEWS_COMPACT_AT, int(VIEWS_GROWTH * len(self.views)) + 1)

    def _compact_keys(self) -> None:
        """Drop the key rows that neither a replay row nor a live view refers to (keys met only
        while acting or in overwritten rows: without this the banks grow by every distinct key
        a run meets), renumbering the rest in the storage and the views. The acting memos,
        which hold rows, start afresh; nothing learned changes (a row is only a name for its
        key's encoding)."""
        self._compact_views()
        v, start = self.values, self._cols["start"]
        off = self.writer.offsets[self.leaf_segment]  # rows [0, off): tasks' (q, q_bank row); after: primitives'
        views = self.views.rows()
        q_cols, leaf_cols = slice(0, v.Q), slice(2 * v.Q, v.W)
        rows = start[:, 1].cpu().numpy()
        rq = v.q_bank.compact(np.union1d(rows[:off], views[:, q_cols]))
        rl = v.leaf_bank.compact(np.union1d(rows[off:], views[:, leaf_cols]))
        rows = np.concatenate([rq[rows[:off]], rl[rows[off:]]])
        start[:, 1].copy_(torch.from_numpy(rows).to(start.device))
        views = views.copy()
        views[:, q_cols], views[:, leaf_cols] = rq[views[:, q_cols]], rl[views[:, leaf_cols]]
        self.views.rewrite(views)
        self._views.clear()
        self._view_ids.clear()
        self._ev_cache.clear()
        grown = int(VIEWS_GROWTH * max(len(v.q_bank), len(v.leaf_bank))) + 1
        self._keys_compact_at = max(KEYS_COMPACT_AT, grown)

    def memory_bytes(self) -> dict[str, int]:
        """Bytes of the backend's arrays now: ``replay`` (preallocated, so already its size at
        capacity), ``key_banks`` (their arrays; the interned keys' dict and list come on top),
        ``views``, ``target_cache`` (these three bounded by what the buffer refers to, through
        compaction). The per-state memos are bounded by entries (:meth:`memo_entries`)."""
        v = self.values
        banks = (v.q_bank, v.leaf_bank)
        return {
            "replay": sum(t.element_size() * t.numel() for t in self._cols.values()),
            "key_banks": sum(t.np.nbytes for k in banks for t in (k._idx, k._val, k._flat)),
            "views": self.views._rows.np.nbytes,
            "target_cache": 2 * self.targets.V.element_size() * self.targets.V.numel(),
        }

    def memo_entries(self) -> tuple[int, int]:
        """(entries, bound) of the per-state memos: the backend's three and the bound key
        memos of the machines it serves (one per node; ``MEMO_LIMIT`` entries each at most)."""
        memos = [self._views, self._view_ids, self._ev_cache, *getattr(self, "_key_memos", [])]
        return sum(len(m) for m in memos), sum(getattr(m, "limit", 0) for m in memos)

    # ================================================================= learning
    def _update(self, q: tuple | None, leaf: tuple | None, holds: tuple) -> None:
        """The one update: :meth:`MaxQLoss.losses` of the Q rows ``q = (start, y, y~, weight)``
        and the primitive rows ``leaf = (start, reward)`` (either None), one optimiser step on
        ``loss_C + loss_Ct + loss_V``. ``holds``: the tasks (node ids) and primitives (node ids;
        -1: any) the rows are samples of."""
        t0 = time.perf_counter()
        with self._threads():
            loss_C, loss_Ct, loss_V, q_row, l_row = self.loss.losses(*(q or (None,) * 4), *(leaf or (None,) * 2))
            for p in self._params:
                p.grad = None
            (loss_C + loss_Ct + loss_V).backward()
            if self.cfg.max_grad_norm is not None:
                self.values.net.q.clip_grad_norm_(self.cfg.max_grad_norm)
                self.values.net.leaf.clip_grad_norm_(self.cfg.max_grad_norm)
            self.optimizer.step()
        self.version += 1
        self.updates += 1
        self.samples_used += (0 if q is None else len(q[0])) + (0 if leaf is None else len(leaf[0]))
        recent = (None if q is None else q[0], q_row, None if leaf is None else leaf[0], l_row)
        for key in holds:
            self._recent[key] = recent
        if not self.cfg.replay:
            self.train_time += time.perf_counter() - t0

    def after_observe(self) -> None:
        """Train on schedule (replay only): ``updates_per_step`` steps every ``train_every``
        primitive steps from ``learning_starts`` on."""
        if not self.cfg.replay:
            return
        self.steps += 1
        if self.steps >= self.cfg.learning_starts and self.steps % self.cfg.train_every == 0:
            for _ in range(self.cfg.updates_per_step):
                self.train_step()

    def _weight(self, n: int) -> torch.Tensor:
        """Row weights 1 / batch_size for ``n`` rows: each task's loss is the mean over its rows."""
        w = self._weights.get(n)
        if w is None:
            w = self._weights[n] = torch.full((n,), 1.0 / self.cfg.batch_size, dtype=self.dtype, device=self.device)
        return w

    def train_step(self) -> None:
        """One training step on ``batch_size`` rows from every non-empty segment of the
        buffer (one ``sample``): with ``batched``, every task's and the primitives' rows in
        one loss and one optimiser step (one pass over the stacked networks, targets from the
        target cache); otherwise one loss and step per task, then one for the primitives
        (the same updates where there are target networks: the tasks' parameters are
        disjoint)."""
        t0 = time.perf_counter()
        with self._threads():
            self.flush_replay()
            ready = self.replay.sampler.ready()
            if not ready:
                return
            bs = self.cfg.batch_size
            index, _ = self.replay.sampler.sample(self.replay.storage, bs * len(ready))
            leaf = ready[-1] == self.leaf_segment
            nids = [self._segment_task[k] for k in (ready[:-1] if leaf else ready)]
            nq = bs * len(nids)
            cols = self._cols
            start = cols["start"].index_select(0, index)

            def q_rows(a: int, b: int) -> tuple:  # rows [a, b) of the draw with their targets, now
                i = index[a:b]
                y, yt = self.loss.targets_of(start[a:b], *(cols[k].index_select(0, i) for k in
                                                           ("discount", "terminal", "pseudo_reward")),
                                             next_view_id=cols["next_view_id"].index_select(0, i))
                return start[a:b], y, yt

            lf = (start[nq:], cols["reward"].index_select(0, index[nq:])) if leaf else None
            if self.cfg.batched:
                q = (*q_rows(0, nq), self._weight(nq)) if nids else None
                self._update(q, lf, (*nids, *((-1,) if leaf else ())))
            else:
                for j, nid in enumerate(nids):
                    self._update((*q_rows(j * bs, (j + 1) * bs), None), None, (nid,))
                if lf is not None:
                    self._update(None, lf, (-1,))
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
        if self.cfg.replay:
            self.flush_replay()  # replay sizes count every sample seen
        v = self.values
        for q_start, q_row, leaf_start, l_row in {id(r): r for r in self._recent.values()}.values():  # each batch once
            parts = []  # (node of each row, row losses): each node's loss is the mean over its rows
            if q_row is not None:
                parts.append((v.q_node[q_start[:, 0]], q_row))
            if l_row is not None:
                parts.append((v.prim_ids[leaf_start[:, 0]], l_row))
            for node, rows in parts:
                sums = rows.new_zeros(v.N).index_add_(0, node, rows).cpu()
                count = torch.bincount(node, minlength=v.N).cpu()
                for n in count.nonzero().squeeze(1).tolist():
                    out[f"losses/{self.nodes[n].name}"] = float(sums[n] / count[n])
        for nid, b in self.buffers.items():
            out[f"charts/replay_size/{self.nodes[nid].name}"] = float(len(b))
        if self.cfg.replay:
            out["charts/replay_size/primitives"] = float(len(self.leaf_buffer))
        out["charts/grad_steps"] = float(self.grad_steps)
        out["charts/primitive_steps"] = float(self.steps)
        out["charts/updates_per_s"] = self.updates / self.train_time if self.train_time > 0 else 0.0
        out["charts/samples_per_s"] = self.samples_used / self.train_time if self.train_time > 0 else 0.0
        return out

    # ================================================================= checkpoints
    def state_dict(self) -> dict:
        """Networks, target networks, interned keys and views, the target cache, optimiser,
        replay contents (storage + segment cursors), counters and the torch generators --
        tensors and plain Python only, for ``torch.load(weights_only=True)``."""
        if self.cfg.replay:
            self.flush_replay()
        return {
            "values": self.values.state_dict(),
            "config": asdict(self.cfg),
            "optimizer": self.optimizer.state_dict(),
            "replay": self.replay.state_dict() if self.cfg.replay else None,
            "views": self.views.state_dict(),
            "target_cache": self.targets.state_dict(),
            "torch_generator": self.generator.get_state(),
            "sample_generator": None if self.sample_generator is self.generator else self.sample_generator.get_state(),
            "counters": {
                "steps": self.steps,
                "grad_steps": self.grad_steps,
                "updates": self.updates,
                "samples_used": self.samples_used,
                "train_time": self.train_time,
                "compact_at": self._compact_at,
                "keys_compact_at": self._keys_compact_at,
            },
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` wrote."""
        if "views" not in state:
            raise CheckpointError("this neural checkpoint was written by an older deepmaxq (one replay buffer per "
                                  "task, views stored whole): retrain, or resume it with that version")
        self.values.load_state_dict(state["values"])
        self._pending = []
        self.optimizer.load_state_dict(state["optimizer"])
        if state["replay"] is not None:
            self.replay.load_state_dict(state["replay"])
            self._bind_storage()
        self.views.load_state_dict(state["views"])
        self.targets.load_state_dict(state["target_cache"])
        self.generator.set_state(state["torch_generator"])
        if state["sample_generator"] is not None:
            self.sample_generator.set_state(state["sample_generator"])
        c = state["counters"]
        self.steps, self.grad_steps = int(c["steps"]), int(c["grad_steps"])
        self.updates, self.samples_used, self.train_time = int(c["updates"]), int(c["samples_used"]), float(c["train_time"])
        self._compact_at = int(c["compact_at"])
        self._keys_compact_at = int(c.get("keys_compact_at", KEYS_COMPACT_AT))  # absent before key compaction
        self.version += 1
        self._views.clear()
        self._view_ids.clear()


class _Threads:
    """``with _Threads(n):`` torch uses ``n`` intra-op threads inside, the caller's setting after
    (None: leave as is)."""

    __slots__ = ("n", "prev")

    def __init__(self, n: int | None):
        self.n, self.prev = n, None

    def __enter__(self):
        if self.n is not None:
            prev = torch.get_num_threads()
            if prev != self.n:
                self.prev = prev
                torch.set_num_threads(self.n)
        return self

    def __exit__(self, *exc) -> None:
        if self.prev is not None:
            torch.set_num_threads(self.prev)
            self.prev = None


class NeuralMaxQ(MaxQQ):
    """MAXQ-Q with neural value functions: a :class:`MaxQQ` whose backend is a
    :class:`NeuralBackend` (see the module docstring).

    Parameters (beyond :class:`MaxQQ`'s)
    ----------
    features: encoders of every Q node's and primitive's key (:mod:`deepmaxq.values.features`).
    config: :class:`NeuralConfig`.
    seed: seeds the learner's ``torch.Generator`` (initial weights and replay sampling).
    backend: another learner's :class:`NeuralBackend` to read and train (its networks,
        optimiser and replay: homogeneous agents sharing one set of networks); ``features``,
        ``config``, ``alpha`` and ``seed`` are then that backend's and not read.

    ``all_goals`` (see :class:`MaxQQ`) is off by default here: replay already reuses every
    sample and the networks share what they learn across cells, while all-goals rows would
    multiply the replay writes per step by the number of parameter values.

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
        joint_key: Callable[[str, Hashable], Hashable] | None = None,
        episode_end: str = "interrupt",
        all_goals: bool = False,
        cache_keys: bool = True,
        backend: NeuralBackend | None = None,
    ):
        if backend is None:
            backend = NeuralBackend(hierarchy, features, config, alpha=alpha, seed=seed)
        super().__init__(hierarchy, gamma=gamma, epsilon=epsilon, rng=rng, joint_levels=joint_levels,
                         context=context, joint_key=joint_key, episode_end=episode_end, all_goals=all_goals,
                         cache_keys=cache_keys, backend=backend)

    @property
    def cfg(self) -> NeuralConfig:
        """The :class:`NeuralConfig`."""
        return self.backend.cfg

    @property
    def replay(self) -> TensorDictReplayBuffer | None:
        """The learner's replay buffer (one segment per composite task, one for the
        primitives; None with ``replay=False``)."""
        return self.backend.replay

    @property
    def buffers(self) -> dict[int, Segment]:
        """Each composite task's segment of the replay buffer, by node id (empty with
        ``replay=False``): ``len`` and ``[:]`` (a TensorDict of its rows)."""
        return self.backend.buffers

    @property
    def leaf_buffer(self) -> Segment | None:
        """The primitives' segment of the replay buffer."""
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
        """One gradient step on a minibatch from every segment of the buffer (``observe``
        calls it on schedule)."""
        self.backend.train_step()

    def flush_replay(self) -> None:
        """Write the samples gathered since the last gradient step into the replay buffers."""
        self.backend.flush_replay()

    def metrics(self) -> dict[str, float]:
        """Scalars for the run loop, under stable tags:

        ``losses/<node>`` (the loss of the last minibatch holding samples of each composite
        task's C/C~ and of each primitive's V), ``charts/replay_size/<node>``
        (``charts/replay_size/primitives``), ``charts/epsilon/<node>``,
        ``charts/grad_steps``, ``charts/updates_per_s`` (optimiser updates per second of
        training time: the wall-clock time of training steps, or of the online updates),
        ``charts/samples_per_s`` (transitions those updates consumed, per second of training
        time), ``charts/primitive_steps``.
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
    joint_key: Callable[[str, Hashable], Hashable] | None = None,
    context_encoder: Encoder | None = None,
    init: float | None = None,
    episode_end: str = "interrupt",
    all_goals: bool = False,
    cache_keys: bool = True,
    backend: NeuralBackend | None = None,
) -> NeuralMaxQ:
    """The neural MAXQ-Q learner for ``hierarchy``.

    encoder: a :class:`FeatureMap`, or a cardinality table for
        :func:`~deepmaxq.values.features.factored_one_hot` (then ``context_encoder``
        encodes the others' subtasks at joint levels).
    neural: a :class:`NeuralConfig` or the config's ``neural:`` section as a dict.
    init: the tabular init; used as ``output_init`` where a dict section does not set it.
    backend: share another learner's backend (see :class:`NeuralMaxQ`).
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
        joint_key=joint_key,
        episode_end=episode_end,
        all_goals=all_goals,
        cache_keys=cache_keys,
        backend=backend,
    )
