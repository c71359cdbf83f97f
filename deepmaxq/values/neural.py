"""Neural value store: per-Q-node MLPs for C and C~, per-primitive MLPs for V.

Why per Q node (and not one per-task MLP with a head per child): in our hierarchy API the
state abstraction belongs to the *Q node* -- under Taxi's Get, QPickup sees
``(taxi cell, passenger)`` and QNavigateForGet sees only ``passenger``. A per-task trunk over
the union of its Q nodes' inputs would let C(Get, s, Navigate) depend on the taxi cell,
throwing away Dietterich's safe abstraction (the reason MAXQ needs 632 values instead of
3,000) and breaking the exact tabular/neural equivalence. So every Q node ``(i, a)`` gets its
own small MLP over its own abstracted key, with output ``C(i, s, a)`` and, where task ``i``
has a pseudo-reward, a second output ``C~(i, s, a)``. A task's "heads" are its Q nodes' MLPs.

To keep that fast, the MLPs of *all* Q nodes are one :class:`StackedMLP`: parameters of
shape ``(members, in, out)`` (a member's unused input rows stay zero). Inputs are sparse
one-hot blocks, so the first layer is a gather-and-sum of weight rows (``embedding_bag``
over each key's active inputs) rather than a matmul over zero-padded one-hots; the later
layers multiply each row by its member's gathered weights. Every shape depends on the batch
size alone -- no grouping by member, no data-dependent sizes, no host syncs -- so a whole
minibatch across all tasks is a handful of ops (and compiles, ``NeuralConfig.compile``).
:class:`LoopMLP` holds the same members as separate ``nn.Linear`` stacks over dense inputs
and loops over them (same initial weights, same numbers; it exists to measure what stacking
buys).

Keys are interned: each distinct (Q node, key) pair seen gets a *row* (>= 1) in a
:class:`KeyBank` holding its encoding as ``nnz`` (input index, value) pairs; row 0 is the
empty "absent" row. Replay buffers and graph views store rows (ints), never floats, so their
size does not depend on the encoders' widths.

A **graph view** of a state s is a long vector ``[kid(Q) | child(Q) | leaf(P)]``: the row
of every Q node's key at s (0 where that Q node cannot run at s, or was not reached),
the node id each Q node runs at s (parameterised children resolve per state), and the row
of each primitive's V key. :meth:`NeuralValues.evaluate` turns a batch of views into
``V(n, s)`` for every node, level by level (primitives, then composites by height), with no
per-sample Python -- the MAXQ graph recursion of Dietterich's EvaluateMaxNode, batched.
:meth:`NeuralValues.evaluate_one` is the same recursion for one view in numpy, over views
of the weights (the cheap path for acting: a single state is ~50 tiny ops, which numpy does
several times faster than torch). A :class:`ViewTable` interns views (replay rows hold a
view id), and a :class:`TargetCache` holds ``V`` and ``Vt`` of every interned view under the
target networks, each evaluated once per target update.
"""

from __future__ import annotations

import ast
import copy
import math
from typing import Hashable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from deepmaxq.hierarchy import Hierarchy
from deepmaxq.hierarchy.graph import blame
from deepmaxq.values.features import FeatureMap, Joint, KeyIndex, OneHot, Values
from deepmaxq.values.keys import pack, unpack


class _HostTanh(torch.autograd.Function):
    """``tanh`` whose forward is numpy's kernel (several times faster than ``torch.tanh``'s on
    the CPU builds measured, ``scripts/bench_neural.py``; within an ulp of it, and what acting
    already uses) and whose backward is autograd's own ``tanh_backward``."""

    @staticmethod
    def forward(ctx, x):
        y = torch.from_numpy(np.tanh(x.detach().numpy()))
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, g):
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(g, y)


def _tanh(x: torch.Tensor) -> torch.Tensor:
    """tanh: numpy's on CPU tensors in eager mode (:class:`_HostTanh`), torch's elsewhere and
    under ``torch.compile``."""
    if x.device.type == "cpu" and not torch.compiler.is_compiling():
        return _HostTanh.apply(x)
    return torch.tanh(x)


_ACTIVATIONS = {"relu": torch.relu, "tanh": _tanh}
_NP_ACTIVATIONS = {"relu": lambda h: np.maximum(h, 0, out=h), "tanh": lambda h: np.tanh(h, out=h)}
_NP_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


def _init_member(in_dim: int, hidden: Sequence[int], out_dim: int, bias: bool, output_init: float | None,
                 generator: torch.Generator, dtype) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
    """One member's layers ``[(W (in, out), b (out,) | None), ...]``.

    PyTorch's ``nn.Linear`` default: ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for W and b.
    ``output_init`` = v: the last layer starts constant -- with a bias, ``W = 0, b = v``
    (every output is v); without a bias (a linear layer over one-hot features), ``W = v``.
    """
    sizes = [in_dim, *hidden, out_dim]
    layers = []
    for li, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        last = li == len(sizes) - 2
        bound = 1.0 / math.sqrt(max(a, 1))
        if last and output_init is not None:
            W = torch.full((a, b), 0.0 if bias else float(output_init), dtype=dtype)
            B = torch.full((b,), float(output_init), dtype=dtype) if bias else None
        else:
            W = (torch.rand((a, b), generator=generator, dtype=dtype) * 2 - 1) * bound
            B = (torch.rand((b,), generator=generator, dtype=dtype) * 2 - 1) * bound if bias else None
        layers.append((W, B))
    return layers


def nnz_bound(encoder) -> int:
    """The most non-zero entries ``encoder`` can output: one per component of a factored
    one-hot, one for a key index, one per other agent for a context; an encoder of another
    kind may say so with an ``nnz`` attribute, else it counts as dense (``dim``)."""
    if isinstance(encoder, OneHot):
        return max(1, len(encoder.cards))
    if isinstance(encoder, KeyIndex):
        return 1
    if isinstance(encoder, Values):
        return encoder.n
    if isinstance(encoder, Joint):
        return nnz_bound(encoder.base) + nnz_bound(encoder.context)
    return int(getattr(encoder, "nnz", encoder.dim))


class HostTable:
    """Rows appended on the host -- a numpy array that doubles as it fills -- and read in
    batches as a tensor on ``device``: on the CPU that tensor *is* the array's memory; on
    another device the rows added since the last read are copied over at the next
    :meth:`tensor` (a handful of rows, once)."""

    def __init__(self, tail: tuple, dtype, device="cpu", capacity: int = 64):
        self.np = np.zeros((capacity, *tail), dtype=dtype)
        self.n = 0
        self.device = torch.device(device)
        self._t: torch.Tensor | None = None
        self._synced = 0

    def add(self) -> int:
        """A new (zero) row's index."""
        if self.n == len(self.np):
            grown = np.zeros((2 * len(self.np), *self.np.shape[1:]), dtype=self.np.dtype)
            grown[: self.n] = self.np
            self.np = grown
            if self.device.type == "cpu":
                self._t = None
        self.n += 1
        return self.n - 1

    def replace(self, rows: np.ndarray) -> None:
        """Hold exactly ``rows`` (compaction, checkpoints)."""
        cap = max(64, 1 << max(0, int(len(rows) - 1).bit_length()))
        self.np = np.zeros((cap, *self.np.shape[1:]), dtype=self.np.dtype)
        self.np[: len(rows)] = rows
        self.n = len(rows)
        self._t, self._synced = None, 0

    def tensor(self) -> torch.Tensor:
        """All rows (and the zero capacity after them) as a tensor on ``device``."""
        if self.device.type == "cpu":
            if self._t is None:
                self._t = torch.from_numpy(self.np)
            return self._t
        if self._t is None or self._t.shape[0] != len(self.np):
            self._t = torch.from_numpy(self.np).to(self.device)
            self._synced = self.n
        elif self._synced < self.n:
            self._t[self._synced : self.n].copy_(torch.from_numpy(self.np[self._synced : self.n]))
            self._synced = self.n
        return self._t


class _PadGrad:
    """After each backward: drop the gradient of the pad rows ``W_0[:, pad]`` (they stay 0)."""

    def __init__(self, pad: int):
        self.pad = pad

    def __call__(self, p: torch.Tensor) -> None:
        p.grad[:, self.pad].zero_()


class StackedMLP(nn.Module):
    """``M`` independent MLPs as stacked parameters ``W_l: (M, in_l, out_l)``.

    Member m reads the first ``in_dims[m]`` input columns (its other input rows of ``W_0``
    stay zero) and writes the first ``out_dims[m]`` outputs. ``W_0`` has one more row per
    member, ``W_0[m, in_dim]``, the *pad* row an unused sparse slot points at: always zero
    (its gradient is dropped), so a one-hot input's slots need no value to multiply by.
    :meth:`forward_sparse` evaluates member ``m[b]`` on the sparse input of row ``b``;
    :meth:`forward` on a dense one (same numbers).
    """

    def __init__(self, in_dims: Sequence[int], out_dims: Sequence[int], hidden: Sequence[int], *,
                 activation: str = "relu", bias: bool = True, output_init: float | None = None,
                 generator: torch.Generator, dtype=torch.float32):
        super().__init__()
        self.M, self.in_dim, self.out_dim = len(in_dims), max(in_dims), max(out_dims)
        self.in_dims, self.out_dims = list(in_dims), list(out_dims)
        self.activation = activation
        self.act = _ACTIVATIONS[activation]
        sizes = [self.in_dim + 1, *hidden, self.out_dim]  # + the pad row of W_0
        Ws = [torch.zeros((self.M, a, b), dtype=dtype) for a, b in zip(sizes[:-1], sizes[1:])]
        Bs = [torch.zeros((self.M, b), dtype=dtype) for b in sizes[1:]] if bias else None
        for m, (d, o) in enumerate(zip(in_dims, out_dims)):
            for li, (W, B) in enumerate(_init_member(d, hidden, o, bias, output_init, generator, dtype)):
                Ws[li][m, : W.shape[0], : W.shape[1]] = W
                if bias:
                    Bs[li][m, : B.shape[0]] = B
        self.weights = nn.ParameterList([nn.Parameter(W) for W in Ws])
        self.biases = nn.ParameterList([nn.Parameter(B) for B in Bs]) if bias else None
        self.weights[0].register_post_accumulate_grad_hook(_PadGrad(self.in_dim))

    def forward_sparse(self, flat: torch.Tensor, val: torch.Tensor | None, m: torch.Tensor) -> torch.Tensor:
        """Member ``m[b]`` on the input with value ``val[b, j]`` at column ``c`` where
        ``flat[b, j] = m[b] (in_dim + 1) + c`` (a row of ``W_0`` viewed as ``(M (in_dim + 1),
        out_0)``; ``flat, val: (B, nnz)``, unused slots at the pad column ``in_dim``; ``val``
        None: every value 1, a one-hot input): ``(B, out)``.

        Layer 0 gathers the weight rows of the active inputs and sums them, weighted by their
        values (the one-hot matmul without the zeros); each later layer multiplies each row by
        its member's gathered weights (elementwise and a sum for a narrow output layer, a
        batched matmul otherwise). Static shapes throughout: no grouping by member."""
        W0 = self.weights[0]
        B, K = flat.shape
        rows = W0.view(-1, W0.shape[2]).index_select(0, flat.view(-1)).view(B, K, W0.shape[2])
        h = (rows if val is None else rows * val.unsqueeze(2)).sum(1)
        if self.biases is not None:
            h = h + self.biases[0].index_select(0, m)
        for li in range(1, len(self.weights)):
            h = self.act(h)
            W = self.weights[li].index_select(0, m)
            h = (h.unsqueeze(2) * W).sum(1) if W.shape[2] <= 4 else torch.bmm(h.unsqueeze(1), W).squeeze(1)
            if self.biases is not None:
                h = h + self.biases[li].index_select(0, m)
        return h

    def forward(self, x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """Member ``m[b]`` on the dense input ``x[b]``: ``x: (B, in)``, ``m: (B,) -> (B, out)``."""
        h = x.unsqueeze(1)
        n = len(self.weights)
        for li in range(n):
            W = self.weights[li] if li else self.weights[0][:, : self.in_dim]
            h = torch.bmm(h, W.index_select(0, m))
            if self.biases is not None:
                h = h + self.biases[li].index_select(0, m).unsqueeze(1)
            if li < n - 1:
                h = self.act(h)
        return h.squeeze(1)

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> None:
        """Clip each member's gradient norm separately (members are independent networks)."""
        params = [p for p in self.parameters() if p.grad is not None]
        if not params:
            return
        sq = sum(p.grad.pow(2).flatten(1).sum(1) for p in params)
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for p in params:
            p.grad.mul_(scale.view(-1, *([1] * (p.dim() - 1))))

    def member_parameters(self, m: int) -> int:
        """Parameter count of member m (its true, unpadded shape)."""
        sizes = [self.in_dims[m], *[w.shape[2] for w in self.weights[:-1]], self.out_dims[m]]
        return sum(a * b + (b if self.biases is not None else 0) for a, b in zip(sizes[:-1], sizes[1:]))

    def host_layers(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """``[(W_l, b_l | None), ...]`` as numpy arrays: views of the parameters' memory on the
        CPU (they follow every optimiser step), copies elsewhere."""
        bs = list(self.biases) if self.biases is not None else [None] * len(self.weights)
        return [(W.detach().cpu().numpy(), None if b is None else b.detach().cpu().numpy())
                for W, b in zip(self.weights, bs)]


class LoopMLP(nn.Module):
    """The same ``M`` MLPs as :class:`StackedMLP` (same initial weights), as separate
    ``nn.Linear`` stacks evaluated in a Python loop over members."""

    def __init__(self, in_dims: Sequence[int], out_dims: Sequence[int], hidden: Sequence[int], *,
                 activation: str = "relu", bias: bool = True, output_init: float | None = None,
                 generator: torch.Generator, dtype=torch.float32):
        super().__init__()
        self.M, self.in_dim, self.out_dim = len(in_dims), max(in_dims), max(out_dims)
        self.in_dims, self.out_dims = list(in_dims), list(out_dims)
        self.activation = activation
        self.act = _ACTIVATIONS[activation]
        self.members = nn.ModuleList()
        for d, o in zip(in_dims, out_dims):
            layers = nn.ModuleList()
            for W, B in _init_member(d, hidden, o, bias, output_init, generator, dtype):
                lin = nn.Linear(W.shape[0], W.shape[1], bias=bias, dtype=dtype)
                with torch.no_grad():
                    lin.weight.copy_(W.T)
                    if bias:
                        lin.bias.copy_(B)
                layers.append(lin)
            self.members.append(layers)

    def _member(self, m: int, x: torch.Tensor) -> torch.Tensor:
        layers = self.members[m]
        h = x[..., : self.in_dims[m]]
        for li, lin in enumerate(layers):
            h = lin(h)
            if li < len(layers) - 1:
                h = self.act(h)
        return h

    def _pad(self, y: torch.Tensor) -> torch.Tensor:
        return y if y.shape[-1] == self.out_dim else torch.nn.functional.pad(y, (0, self.out_dim - y.shape[-1]))

    def forward(self, x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """Member ``m[b]`` on input ``x[b]``, one member at a time."""
        out = x.new_zeros((x.shape[0], self.out_dim))
        for u in torch.unique(m).tolist():
            idx = (m == u).nonzero().squeeze(1)
            out = out.index_put((idx,), self._pad(self._member(u, x[idx])))
        return out

    def forward_sparse(self, flat: torch.Tensor, val: torch.Tensor | None, m: torch.Tensor) -> torch.Tensor:
        """As :meth:`StackedMLP.forward_sparse`, over the dense inputs."""
        idx = flat - m.unsqueeze(1) * (self.in_dim + 1)
        if val is None:
            val = torch.ones(idx.shape, dtype=self.members[0][0].weight.dtype, device=idx.device)
        x = val.new_zeros((idx.shape[0], self.in_dim + 1)).scatter_add_(1, idx, val)[:, : self.in_dim]
        return self.forward(x, m)

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> None:
        for layers in self.members:
            ps = [p for p in layers.parameters() if p.grad is not None]
            if ps:
                torch.nn.utils.clip_grad_norm_(ps, max_norm)

    def member_parameters(self, m: int) -> int:
        return sum(p.numel() for p in self.members[m].parameters())


class Nets(nn.Module):
    """The Q-node ensemble (outputs ``[C, C~]``) and the primitive ensemble (output ``V``)."""

    def __init__(self, q_in: Sequence[int], q_out: Sequence[int], leaf_in: Sequence[int], *, hidden, leaf_hidden,
                 activation, bias, output_init, batched: bool, generator, dtype):
        super().__init__()
        cls = StackedMLP if batched else LoopMLP
        kw = dict(activation=activation, bias=bias, output_init=output_init, generator=generator, dtype=dtype)
        self.q = cls(q_in, q_out, hidden, **kw)
        self.leaf = cls(leaf_in, [1] * len(leaf_in), leaf_hidden, **kw)


class KeyBank:
    """Interned keys of one ensemble: each distinct (member, key) seen gets a row >= 1
    holding its encoding (``encoders[member](key)``) as ``nnz`` (input index, value) pairs,
    unused pairs ``(width, 0.0)`` (the networks' pad column); row 0 is the empty "absent"
    row. ``keys[row]`` decodes a row. ``idx`` / ``val``: the rows as tensors on ``device``
    (:class:`HostTable`); ``flat``: the indices as rows of the ensemble's ``W_0`` viewed as
    ``(members (width + 1), out)`` (``member (width + 1) + idx``, what the networks read).
    ``binary``: every value so far is 1 (one-hot encoders), so :meth:`gather` gives no
    values to multiply by."""

    def __init__(self, encoders: Sequence, dtype, device="cpu", names: Sequence[str] | None = None):
        self.encoders = list(encoders)
        self.names = list(names) if names is not None else [f"member {m}" for m in range(len(self.encoders))]
        self.dtype = dtype
        self.device = torch.device(device)
        self.width = max(e.dim for e in self.encoders)
        self.nnz = max(nnz_bound(e) for e in self.encoders)
        self.reset()

    def reset(self) -> None:
        self.rows: dict[tuple[int, Hashable], int] = {}
        self.keys: list[tuple[int, Hashable]] = [(-1, None)]
        self._idx = HostTable((self.nnz,), np.int64, self.device)
        self._val = HostTable((self.nnz,), _NP_DTYPES[self.dtype], self.device)
        self._flat = HostTable((self.nnz,), np.int64, self.device)
        self._idx.add(), self._val.add(), self._flat.add()  # row 0: absent
        self._idx.np[0] = self._flat.np[0] = self.width
        self.binary = True

    def encode(self, member: int, key: Hashable) -> torch.Tensor:
        """``key``'s encoding for ``member``, zero-padded to the bank's width: ``(1, width)``."""
        vec = self._encoded(member, key)
        x = torch.zeros((1, self.width), dtype=self.dtype)
        x[0, : len(vec)] = torch.as_tensor(vec, dtype=self.dtype)
        return x

    def sparse(self, member: int, key: Hashable) -> tuple[np.ndarray, np.ndarray]:
        """``key``'s encoding for ``member`` as ``(idx, val)``, each ``(nnz,)``."""
        vec = np.asarray(self._encoded(member, key), dtype=np.float64)
        nz = np.flatnonzero(vec)
        if len(nz) > self.nnz:
            raise ValueError(f"encoder {self.encoders[member]!r} gave {len(nz)} non-zero inputs for {key!r}, more than "
                             f"its bound {self.nnz} (give a custom encoder an `nnz` attribute)")
        idx = np.full(self.nnz, self.width, dtype=np.int64)
        val = np.zeros(self.nnz, dtype=self._val.np.dtype)
        idx[: len(nz)], val[: len(nz)] = nz, vec[nz]
        return idx, val

    def _encoded(self, member: int, key: Hashable):
        """The encoder's output; a key it cannot encode (one the feature trace did not foresee)
        is named with its Q node or primitive."""
        try:
            return self.encoders[member](key)
        except Exception as e:
            blame(e, f"the feature encoder of {self.names[member]}, key {key!r}")
            raise

    def row(self, member: int, key: Hashable) -> int:
        """Row of ``member``'s ``key`` (encoded on first sight)."""
        r = self.rows.get((member, key))
        if r is None:
            idx, val = self.sparse(member, key)
            r = self._idx.add()
            self._val.add(), self._flat.add()
            self._idx.np[r], self._val.np[r] = idx, val
            self._flat.np[r] = member * (self.width + 1) + idx
            if self.binary and not np.all((val == 0) | (val == 1)):
                self.binary = False
            self.rows[(member, key)] = r
            self.keys.append((member, key))
        return r

    def __len__(self) -> int:
        return self._idx.n

    @property
    def idx(self) -> torch.Tensor:
        """``(capacity, nnz)`` input indices of every row (on ``device``)."""
        return self._idx.tensor()

    @property
    def val(self) -> torch.Tensor:
        """``(capacity, nnz)`` input values of every row (on ``device``)."""
        return self._val.tensor()

    @property
    def np_idx(self) -> np.ndarray:
        return self._idx.np

    @property
    def np_flat(self) -> np.ndarray:
        return self._flat.np

    @property
    def np_val(self) -> np.ndarray:
        return self._val.np

    def gather(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(flat, val)`` of ``rows`` (the networks' ``forward_sparse`` input): ``(B, nnz)``
        each (``val`` None where ``binary``)."""
        return self._flat.tensor().index_select(0, rows), None if self.binary else self.val.index_select(0, rows)

    @property
    def x(self) -> torch.Tensor:
        """Every row's dense encoding, ``(rows, width)`` (for inspection)."""
        n = len(self)
        idx, val = self.idx[:n], self.val[:n]
        return val.new_zeros((n, self.width + 1)).scatter_add_(1, idx, val)[:, : self.width]

    def lookup(self, member: int, key: Hashable) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(flat, val)``, each ``(1, nnz)``, for a read: the interned row if seen, else
        encoded afresh (a read must not grow the bank)."""
        r = self.rows.get((member, key))
        if r is not None:
            idx, val = self._idx.np[r], self._val.np[r]
        else:
            idx, val = self.sparse(member, key)
        one_hot = self.binary and np.all((val == 0) | (val == 1))
        return (torch.from_numpy(member * (self.width + 1) + idx[None]).to(self.device),
                None if one_hot else torch.from_numpy(val[None].copy()).to(self.device))

    def compact(self, live: np.ndarray) -> np.ndarray:
        """Keep only the rows in ``live`` (and row 0), renumbered in their order; returns
        ``remap`` with ``remap[old row] = new row`` (-1 for a dropped row). ``binary`` is
        recomputed from the kept rows (as a checkpoint's reload would)."""
        keep = np.union1d(np.asarray(live, dtype=np.int64), [0])
        remap = np.full(len(self), -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        for t in (self._idx, self._val, self._flat):
            t.replace(t.np[keep])
        self.keys = [self.keys[i] for i in keep]
        self.rows = {mk: r for r, mk in enumerate(self.keys) if r}
        self.binary = bool(np.all((self._val.np[: len(keep)] == 0) | (self._val.np[: len(keep)] == 1)))
        return remap

    def state_dict(self) -> dict:
        """The interned (member, key) pairs in row order, through the key codec."""
        return pack(dict.fromkeys(self.keys[1:], 0.0))

    def load_state_dict(self, keys: dict | list) -> None:
        """Re-encode the keys in the same order, so every row number is as it was (a list:
        the ``[member, repr(key)]`` rows of checkpoints written before the codec)."""
        self.reset()
        pairs = [(int(m), ast.literal_eval(k)) for m, k in keys] if isinstance(keys, list) else list(unpack(keys))
        for m, k in pairs:
            self.row(m, k)


class ViewTable:
    """Interned graph views: each distinct view (an int32 ``(W,)`` array) gets an id, 0 for
    the all-zero view (a task that ended: nothing to bootstrap from). Replay rows hold ids;
    :meth:`tensor` gives the ``(capacity, W)`` table on ``device``. :meth:`compact` drops
    the views no replay row refers to any more, so the table stays as large as what the
    buffers hold, not what the run has seen."""

    def __init__(self, width: int, device="cpu"):
        self.W = int(width)
        self.device = torch.device(device)
        self._rows = HostTable((self.W,), np.int32, self.device)
        self.ids: dict[bytes, int] = {}
        self.intern(np.zeros(self.W, dtype=np.int32))

    def __len__(self) -> int:
        return self._rows.n

    def intern(self, view: np.ndarray) -> int:
        """The id of ``view`` (a new one on first sight)."""
        k = view.tobytes()
        i = self.ids.get(k)
        if i is None:
            i = self.ids[k] = self._rows.add()
            self._rows.np[i] = view
        return i

    def view(self, i: int) -> np.ndarray:
        """The view with id ``i``."""
        return self._rows.np[i]

    def tensor(self) -> torch.Tensor:
        """``(capacity, W)`` int32: row i is view i (on ``device``)."""
        return self._rows.tensor()

    def compact(self, live: np.ndarray) -> np.ndarray:
        """Keep only the views with ids in ``live`` (and view 0), renumbered in their order;
        returns ``remap`` with ``remap[old id] = new id`` (-1 for a dropped view)."""
        keep = np.union1d(np.asarray(live, dtype=np.int64), [0])
        remap = np.full(len(self), -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        self._load(self._rows.np[keep])
        return remap

    def rows(self) -> np.ndarray:
        """Every view, ``(len, W)`` (a view of the table's memory)."""
        return self._rows.np[: len(self)]

    def rewrite(self, rows: np.ndarray) -> None:
        """Replace every view's contents (same count, same ids; e.g. key rows renumbered)."""
        if len(rows) != len(self):
            raise ValueError(f"ViewTable.rewrite: {len(rows)} views for a table of {len(self)}")
        self._load(rows)

    def _load(self, rows: np.ndarray) -> None:
        self._rows.replace(rows)
        self.ids = {self._rows.np[i].tobytes(): i for i in range(len(rows))}

    def state_dict(self) -> torch.Tensor:
        return torch.from_numpy(self._rows.np[: len(self)].copy())

    def load_state_dict(self, rows: torch.Tensor) -> None:
        self._load(rows.cpu().numpy())


class NeuralValues:
    """The neural value store: same reads as :class:`~deepmaxq.values.tabular.TabularValues`
    (``completion``, ``completion_tilde``, ``leaf``, ``num_values``), plus batched graph
    evaluation over views (:meth:`evaluate`) and a numpy one for a single view
    (:meth:`evaluate_one`).

    Parameters
    ----------
    hierarchy: the compiled task graph.
    features: an encoder per Q node and per primitive (see :mod:`deepmaxq.values.features`).
    hidden / leaf_hidden: hidden widths of each Q node's / each primitive's MLP (``()`` =
        linear).
    activation, bias, output_init, dtype: see :class:`~deepmaxq.learners.neural_config.NeuralConfig`.
    batched: all members in one :class:`StackedMLP` (True) or a :class:`LoopMLP`.
    target: keep a separate target copy of the networks (False: ``self.target is self.net``).
    generator: the learner's ``torch.Generator`` (initial weights are drawn from it, on the CPU).
    device: where the networks, the key banks and every index table live.
    """

    def __init__(self, hierarchy: Hierarchy, features: FeatureMap, *, hidden: Sequence[int] = (64,),
                 leaf_hidden: Sequence[int] | None = None, activation: str = "relu", bias: bool = True,
                 output_init: float | None = 0.0, dtype=torch.float32, batched: bool = True, target: bool = True,
                 generator: torch.Generator | None = None, device="cpu"):
        features.check(hierarchy)
        self.h = hierarchy
        self.features = features
        self.dtype = dtype
        self.device = dev = torch.device(device)
        self.init = 0.0 if output_init is None else float(output_init)
        nodes = hierarchy.nodes
        self.N = len(nodes)
        # ---- indices: Q nodes (composite, slot) and primitives
        self.qnodes: list[tuple[int, int]] = [(n.id, s.index) for n in hierarchy.composites for s in n.slots]
        self.qidx = {qs: q for q, qs in enumerate(self.qnodes)}
        self.Q = len(self.qnodes)
        self.prims = [n.id for n in hierarchy.primitives]
        self.pidx = {nid: p for p, nid in enumerate(self.prims)}
        self.prim_ids = torch.tensor(self.prims, dtype=torch.long, device=dev)
        self.P = len(self.prims)
        self.W = 2 * self.Q + self.P  # width of a graph view
        self.pseudo = {n.id for n in hierarchy.composites if n.has_pseudo_reward}
        q_in = [features.qnodes[qs].dim for qs in self.qnodes]
        q_out = [2 if qs[0] in self.pseudo else 1 for qs in self.qnodes]
        leaf_in = [features.leaves[nid].dim for nid in self.prims]
        g = generator if generator is not None else torch.Generator().manual_seed(0)
        self.activation = activation
        self.net = Nets(q_in, q_out, leaf_in, hidden=tuple(hidden),
                        leaf_hidden=tuple(hidden if leaf_hidden is None else leaf_hidden), activation=activation,
                        bias=bias, output_init=output_init, batched=batched, generator=g, dtype=dtype).to(dev)
        self.target = copy.deepcopy(self.net).requires_grad_(False) if target else self.net
        self.target_version = 0  # bumped whenever the target networks change (TargetCache)
        # column of C~ in each Q node's output (C~ aliases C where there is no pseudo-reward)
        ct = [1 if o == 2 else 0 for o in q_out]
        self.ct_col = torch.tensor(ct, dtype=torch.long, device=dev)
        self.cc_cols = torch.stack([torch.zeros_like(self.ct_col), self.ct_col], dim=1)  # [C, C~] columns
        self._single_out = max(q_out) == 1  # then [C, C~] is C twice: no gather
        self.q_node = torch.tensor([qs[0] for qs in self.qnodes], dtype=torch.long, device=dev)  # parent of each Q node
        # ---- interned keys (replay buffers and views hold rows, never floats)
        self.q_bank = KeyBank([features.qnodes[qs] for qs in self.qnodes], dtype, dev,
                              [f"Q node {nodes[n].q_name(nodes[n].slots[i])}" for n, i in self.qnodes])
        self.leaf_bank = KeyBank([features.leaves[nid] for nid in self.prims], dtype, dev,
                                 [f"primitive {nodes[nid].name}" for nid in self.prims])
        # ---- host copies for evaluate_one
        self._np_prims = np.asarray(self.prims, dtype=np.int64)
        self._np_ct = np.asarray(ct, dtype=np.int64)
        self._np_dtype = _NP_DTYPES[dtype]
        self._host: tuple | None = None
        self._host_version = None
        self._build_levels()

    # ------------------------------------------------------------------ structure
    def _build_levels(self) -> None:
        """Composite nodes grouped by height (1 + the highest child), each level as padded
        ``(nodes, slots)`` index tables, so one level is evaluated in a handful of ops."""
        h = self.h
        height = {}
        for node in h.topological():
            if node.primitive:
                height[node.id] = 0
            else:
                height[node.id] = 1 + max(height[c] for s in node.slots for c in h.slot_nodes(s))
        self.levels, self._np_levels = [], []
        for lv in sorted({height[n.id] for n in h.composites}):
            ids = [n.id for n in h.composites if height[n.id] == lv]
            k = max(len(h.nodes[i].slots) for i in ids)
            qtab = np.zeros((len(ids), k), dtype=np.int64)
            valid = np.zeros((len(ids), k), dtype=bool)
            for r, i in enumerate(ids):
                for s in h.nodes[i].slots:
                    qtab[r, s.index] = self.qidx[(i, s.index)]
                    valid[r, s.index] = True
            dev = self.device
            self.levels.append((torch.tensor(ids, dtype=torch.long, device=dev),
                                torch.from_numpy(qtab.reshape(-1)).to(dev),
                                torch.from_numpy(valid.reshape(-1, 1)).to(dev), len(ids), k))
            self._np_levels.append((np.asarray(ids, dtype=np.int64), qtab.reshape(-1), valid, len(ids), k))
        # per composite: the Q nodes, primitives and level rows of the subgraph it reaches
        # (evaluate_one(view, node) evaluates that subgraph only)
        self._np_reach = {}
        for node in h.composites:
            reach, todo = set(), [node.id]
            while todo:
                n = todo.pop()
                if n not in reach:
                    reach.add(n)
                    todo.extend(c for sl in h.nodes[n].slots for c in h.slot_nodes(sl))
            qmask = np.array([qs[0] in reach for qs in self.qnodes], dtype=bool)
            pmask = np.array([p in reach for p in self.prims], dtype=bool)
            levels = []
            for ids, flat, valid, n, k in self._np_levels:
                rows = np.flatnonzero(np.isin(ids, list(reach)))
                if len(rows):
                    levels.append((ids[rows], flat.reshape(n, k)[rows].reshape(-1), valid[rows], len(rows), k))
            self._np_reach[node.id] = (qmask, pmask, levels, frozenset(c for c in reach if not h.nodes[c].primitive))

    # ------------------------------------------------------------------ evaluation
    def q_values(self, rows: torch.Tensor, q: torch.Tensor, net: Nets | None = None) -> torch.Tensor:
        """``[C, C~]`` of Q node ``q[b]`` at key row ``rows[b]``: shape (B, 2). Differentiable."""
        net = self.net if net is None else net
        out = net.q.forward_sparse(*self.q_bank.gather(rows), q)
        return out.expand(-1, 2) if self._single_out else out.gather(1, self.cc_cols.index_select(0, q))

    def leaf_values(self, rows: torch.Tensor, p: torch.Tensor, net: Nets | None = None) -> torch.Tensor:
        """V(a, s) of primitive index ``p[b]`` at key row ``rows[b]``: shape (B,). Differentiable."""
        net = self.net if net is None else net
        return net.leaf.forward_sparse(*self.leaf_bank.gather(rows), p)[:, 0]

    def evaluate(self, view: torch.Tensor, net: Nets | None = None, best: bool = False) -> dict[str, torch.Tensor]:
        """Batched MAXQ graph evaluation on views ``(B, W)`` (call under ``no_grad`` or
        ``inference_mode``).

        Returns ``V`` (B, N): ``V(n, s)`` for every node n reached in the view (0 elsewhere,
        and 0 for a composite with no child available, as in the tabular learner);
        ``Vt`` (B, N): ``max_j [V(j,s) + C~(n,s,j)]`` for composites (the value driving n's
        own policy); with ``best``, also ``CC`` (B, Q, 2): every Q node's ``[C, C~]``, and
        ``best`` (B, N): the greedy slot of each composite (-1 if none).

        Level by level, children first: ``j* = argmax_j [V(j,s) + C~(n,s,j)]`` over the
        available slots (first index on ties, as the tabular ``_greedy``), then
        ``V(n,s) = V(j*,s) + C(n,s,j*)``.
        """
        net = self.net if net is None else net
        Q, N, dev, dt = self.Q, self.N, self.device, self.dtype
        B = view.shape[0]
        viewT = view.t().long()  # (W, B): one row per Q node / primitive, gathered whole below
        kid, child, lrow = viewT[:Q], viewT[Q : 2 * Q], viewT[2 * Q :]
        present = kid > 0
        # Only the (Q node, sample) pairs present in the views are evaluated.
        q, b = present.nonzero(as_tuple=True)
        cc = self.q_values(kid[q, b], q, net)
        C = torch.zeros((Q, B), dtype=dt, device=dev).index_put_((q, b), cc[:, 0])
        Ct = torch.zeros((Q, B), dtype=dt, device=dev).index_put_((q, b), cc[:, 1]) if self.pseudo else C
        V = torch.zeros((N, B), dtype=dt, device=dev)
        p, b = (lrow > 0).nonzero(as_tuple=True)
        V.index_put_((self.prim_ids[p], b), self.leaf_values(lrow[p, b], p, net))
        Vt = V.clone() if self.pseudo else V
        Best = torch.full((N, B), -1, dtype=torch.long, device=dev) if best else None
        for ids, flat, valid, n, k in self.levels:
            vch = V.gather(0, child.index_select(0, flat))  # (n k, B): V of each slot's child
            off = ~(present.index_select(0, flat) & valid)
            qt = (vch + Ct.index_select(0, flat)).masked_fill_(off, -math.inf).view(n, k, B)
            vt, j = qt.max(1)  # the first maximum (ties: the lowest slot, as the tabular _greedy)
            none = vt == -math.inf  # no child available: V = 0, as in the tabular learner
            if self.pseudo:
                v = (vch + C.index_select(0, flat)).view(n, k, B).gather(1, j.unsqueeze(1)).squeeze(1)
                Vt.index_copy_(0, ids, vt.masked_fill(none, 0.0))
                V.index_copy_(0, ids, v.masked_fill(none, 0.0))
            else:
                V.index_copy_(0, ids, vt.masked_fill_(none, 0.0))
            if best:
                Best.index_copy_(0, ids, j.masked_fill_(none, -1))
        out = {"V": V.t(), "Vt": Vt.t()}
        if best:
            out["CC"] = torch.stack([C.t(), Ct.t()], dim=2)
            out["best"] = Best.t()
        return out

    def _host_layers(self, version) -> tuple:
        """The online networks' layers as numpy arrays (:meth:`StackedMLP.host_layers`): on the
        CPU views made once; elsewhere copies, made again when ``version`` changes."""
        if self._host is None or (self.device.type != "cpu" and version != self._host_version):
            self._host = (self.net.q.host_layers(), self.net.leaf.host_layers())
            self._host_version = version
        return self._host

    def _np_mlp(self, layers, bank: KeyBank, members: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Members ``members`` on key rows ``rows`` (numpy, as ``StackedMLP.forward_sparse``)."""
        W0, b0 = layers[0]
        g = W0.reshape(-1, W0.shape[2])[bank.np_flat[rows]]
        h = g.sum(1) if bank.binary else np.einsum("nkh,nk->nh", g, bank.np_val[rows])
        if b0 is not None:
            h += b0[members]
        act = _NP_ACTIVATIONS[self.activation]
        for W, b in layers[1:]:
            h = np.einsum("nh,nho->no", act(h), W[members])
            if b is not None:
                h += b[members]
        return h

    def evaluate_one(self, view: np.ndarray, version=None, node: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` (``best=True``) for one view, in numpy over the online networks:
        ``(V (N,), CC (Q, 2), best (N,))``. ``node``: evaluate only the subgraph composite
        ``node`` reaches (the rest is left 0 / -1): what its greedy choice reads.
        ``version``: the parameters' version (devices other than the CPU copy the weights
        when it changes). Needs a :class:`StackedMLP`."""
        qlayers, llayers = self._host_layers(version)
        Q, dt = self.Q, self._np_dtype
        kid, child, lrow = view[:Q], view[Q : 2 * Q], view[2 * Q :]
        present = kid > 0
        if node is None:
            levels, qs, ps = self._np_levels, np.flatnonzero(present), np.flatnonzero(lrow)
        else:
            qmask, pmask, levels, _ = self._np_reach[node]
            qs, ps = np.flatnonzero(present & qmask), np.flatnonzero((lrow > 0) & pmask)
        CC = np.zeros((Q, 2), dtype=dt)
        if len(qs):
            out = self._np_mlp(qlayers, self.q_bank, qs, kid[qs])
            CC[qs, 0] = out[:, 0]
            CC[qs, 1] = out[np.arange(len(qs)), self._np_ct[qs]]
        V = np.zeros(self.N, dtype=dt)
        if len(ps):
            V[self._np_prims[ps]] = self._np_mlp(llayers, self.leaf_bank, ps, lrow[ps])[:, 0]
        best = np.full(self.N, -1, dtype=np.int64)
        for ids, flat, valid, n, k in levels:
            vch = V[child[flat]].reshape(n, k)
            cc = CC[flat].reshape(n, k, 2)
            avail = present[flat].reshape(n, k) & valid
            qt = np.where(avail, vch + cc[..., 1], -np.inf)
            j = qt.argmax(1)
            none = ~avail.any(1)
            r = np.arange(n)
            V[ids] = np.where(none, 0.0, vch[r, j] + cc[r, j, 0])
            best[ids] = np.where(none, -1, j)
        return V, CC, best

    def reach(self, node: int) -> frozenset:
        """The composites of the subgraph composite ``node`` reaches (itself included)."""
        return self._np_reach[node][3]

    # ------------------------------------------------------------------ reads (tabular interface)
    @torch.no_grad()
    def _q_read(self, node: int, slot: int, key: Hashable) -> torch.Tensor:
        q = self.qidx[(node, slot)]
        return self.net.q.forward_sparse(*self.q_bank.lookup(q, key), torch.tensor([q], device=self.device))[0]

    def completion(self, node: int, slot: int, key: Hashable) -> float:
        """C(node, s, slot) at the Q node's (abstracted) key."""
        return float(self._q_read(node, slot, key)[0])

    def completion_tilde(self, node: int, slot: int, key: Hashable) -> float:
        out = self._q_read(node, slot, key)
        return float(out[1] if node in self.pseudo else out[0])

    @torch.no_grad()
    def leaf(self, node: int, key: Hashable) -> float:
        """V(a, s) of primitive ``node`` at its key."""
        p = self.pidx[node]
        return float(self.net.leaf.forward_sparse(*self.leaf_bank.lookup(p, key),
                                                  torch.tensor([p], device=self.device))[0, 0])

    # ------------------------------------------------------------------ counting
    def counts(self) -> dict[str, int]:
        """Trainable parameters per Q node (``"Parent/child"``) and per primitive (``"V(a)"``)."""
        out = {}
        for q, (nid, slot) in enumerate(self.qnodes):
            node = self.h.nodes[nid]
            out[node.q_name(node.slots[slot])] = self.net.q.member_parameters(q)
        for p, nid in enumerate(self.prims):
            out[f"V({self.h.nodes[nid].name})"] = self.net.leaf.member_parameters(p)
        return out

    def num_values(self) -> int:
        """The neural analogue of the tabular count: trainable parameters (unpadded)."""
        return sum(self.counts().values())

    # ------------------------------------------------------------------ target network
    @torch.no_grad()
    def update_target(self, tau: float = 1.0) -> None:
        """``theta' <- tau theta + (1 - tau) theta'`` (tau = 1: hard copy)."""
        if self.target is self.net:
            return
        for tp, p in zip(self.target.parameters(), self.net.parameters()):
            if tau >= 1.0:
                tp.copy_(p)
            else:
                tp.lerp_(p, tau)
        self.target_version += 1

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Networks, target networks and the interned keys (through the key codec), all tensors or
        plain lists: loads with ``torch.load(weights_only=True)``. Feature rows are
        re-encoded from the keys on load, in the same order."""
        return {
            "net": self.net.state_dict(),
            "target": None if self.target is self.net else self.target.state_dict(),
            "q_keys": self.q_bank.state_dict(),
            "leaf_keys": self.leaf_bank.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        if state["target"] is not None and self.target is not self.net:
            self.target.load_state_dict(state["target"])
        self.q_bank.load_state_dict(state["q_keys"])
        self.leaf_bank.load_state_dict(state["leaf_keys"])
        self.target_version += 1
        self._host = None


class TargetCache:
    """``V(n, s')`` and ``Vt(n, s')`` of the views of a :class:`ViewTable` under the target
    networks, for the SMDP targets of :class:`~deepmaxq.learners.maxq_loss.MaxQLoss`.

    The target networks change only at a target update, so each view is evaluated once per
    target update -- all views after an update, at the next read; between updates, those
    interned since -- instead of every replay row at every step. Without target networks
    (``values.target is values.net``, which change at every step) a read evaluates each
    distinct view it is asked for, once."""

    def __init__(self, values: NeuralValues, views: ViewTable, chunk: int = 4096):
        self.values, self.views, self.chunk = values, views, int(chunk)
        self.V = torch.zeros((0, values.N), dtype=values.dtype, device=values.device)
        self.Vt = torch.zeros_like(self.V)
        self.valid = 0  # views [0, valid) are evaluated under target_version
        self.version = values.target_version

    @torch.no_grad()
    def refresh(self) -> None:
        """Evaluate what is not evaluated under the current target networks."""
        v = self.values
        if self.version != v.target_version:
            self.valid, self.version = 0, v.target_version
        n = len(self.views)
        if self.valid >= n:
            return
        if self.V.shape[0] < n:
            cap = max(64, 1 << (n - 1).bit_length())
            V = self.V.new_zeros((cap, v.N))
            Vt = self.V.new_zeros((cap, v.N))
            V[: self.valid], Vt[: self.valid] = self.V[: self.valid], self.Vt[: self.valid]
            self.V, self.Vt = V, Vt
        table = self.views.tensor()
        for a in range(self.valid, n, self.chunk):
            b = min(n, a + self.chunk)
            ev = v.evaluate(table[a:b], v.target)
            self.V[a:b], self.Vt[a:b] = ev["V"], ev["Vt"]
        self.valid = n

    @torch.no_grad()
    def lookup(self, ids: torch.Tensor, node: torch.Tensor, tilde: bool = True
               ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(V(node[b], view ids[b]), Vt(node[b], view ids[b]))`` under the target networks
        (``Vt`` None unless ``tilde``)."""
        v = self.values
        if v.target is v.net:
            uniq, inv = torch.unique(ids, return_inverse=True)
            ev = v.evaluate(self.views.tensor().index_select(0, uniq), v.net)
            flat = inv * v.N + node
            return ev["V"].take(flat), ev["Vt"].take(flat) if tilde else None
        self.refresh()
        flat = ids * v.N + node
        return self.V.take(flat), self.Vt.take(flat) if tilde else None

    def compacted(self, keep: np.ndarray) -> None:
        """The view table kept views ``keep`` (old ids, ascending), renumbered 0, 1, ...: keep
        their evaluations."""
        keep = torch.as_tensor(keep[keep < self.valid], device=self.V.device)
        k = int(keep.numel())
        self.V[:k], self.Vt[:k] = self.V[keep], self.Vt[keep]
        self.valid = k

    def state_dict(self) -> dict:
        return {"V": self.V[: self.valid].clone(), "Vt": self.Vt[: self.valid].clone()}

    def load_state_dict(self, state: dict) -> None:
        """Restore the evaluations of a checkpoint (valid for the target networks loaded with it)."""
        n = state["V"].shape[0]
        cap = max(64, 1 << max(0, n - 1).bit_length())
        self.V = torch.zeros((cap, self.values.N), dtype=self.values.dtype, device=self.values.device)
        self.Vt = torch.zeros_like(self.V)
        self.V[:n], self.Vt[:n] = state["V"].to(self.V.device), state["Vt"].to(self.V.device)
        self.valid, self.version = n, self.values.target_version
