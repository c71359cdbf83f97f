"""The neural MAXQ-Q loss: the tabular update of :mod:`deepmaxq.learners.maxq` as a regression,
in the shape of a TorchRL ``LossModule`` (``forward(td) -> TensorDict(loss_*=...)``).

For a batch of completed child executions (one row per visited state s_k: Q node (i, a),
discount g_k, end state s' as its graph view) the targets are the brackets of the SMDP
update written in :mod:`deepmaxq.learners.maxq`, times g_k: ``y`` for C and ``y~`` for C~
(``0`` and ``R~_i(s')`` where task i ended in s'; R~ is 0 where the episode itself ended),
with a* and the V of composite children evaluated through the graph (``NeuralValues.evaluate``)
under the target networks: for a batch that carries its end states' views, the whole batch at
once; for one that carries view ids (replay), through a
:class:`~deepmaxq.values.neural.TargetCache`, which evaluates each distinct view once per
target update. The target of V(a, s) is r.
Then

    loss_C  = sum_rows w l(C (i, s_k, a), y)
    loss_Ct = sum_rows w l(C~(i, s_k, a), y~)   (Q nodes of tasks with a pseudo-reward only)
    loss_V  = mean_rows l(V(a, s), r)

with ``l`` Huber or ``0.5 (pred - y)^2`` and row weights ``w``: the batch's ``weight``, as
TorchRL losses take importance weights, or ``1 / B`` (the mean). The neural backend's
batched step concatenates one minibatch per task and weighs each row 1 / its minibatch's
size, so that each task's loss is the mean over its own rows. With ``l = 0.5 (pred -
y)^2``, one row, one-hot features (the row's C is one weight) and plain SGD at
``lr = alpha`` the gradient step is ``C <- (1 - alpha) C + alpha y``: the tabular update.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from deepmaxq.values.neural import NeuralValues, TargetCache


class MaxQLoss(LossModule):
    """MAXQ-Q's C, C~ and V regressions over a :class:`NeuralValues` store.

    Input (``batch_size=[]``), either part optional:

    * ``"q"`` (batch ``[B]``): ``start`` ``(B, 2)`` = (Q node, key row of s_k),
      ``discount`` g_k, ``terminal``, ``pseudo_reward`` R~_i(s'), and the end state s' as its
      view ``next_view`` ``(B, W)`` or as ``next_view_id`` (B,) into the ``targets`` cache's
      view table;
      optionally ``weight`` (row weights of the sum; default the mean); and, if a caller
      computed them already (:meth:`value_estimate`), ``target_C`` y and ``target_Ct`` y~
      -- otherwise they are computed here, under the target networks, and written there;
    * ``"leaf"`` (batch ``[B']``): ``start`` ``(B', 2)`` = (primitive index, key row),
      ``reward`` r.

    Output: ``loss_C``, ``loss_Ct``, ``loss_V`` (scalars, 0 for a part the batch does not
    have; their sum is what a step minimises), and for logging (no gradient) each row's loss,
    ``q_row_loss`` (C + C~, unweighted) and ``leaf_row_loss``.

    loss: ``"huber"`` (with ``delta``) or ``"mse"`` (``0.5 (pred - y)^2``). The trained
    networks are registered as ``value_network`` (so ``parameters()`` are theirs); the
    target networks are ``values.target`` (the same modules where there are none).
    ``targets``: the :class:`TargetCache` that ``next_view_id`` rows read.
    """

    def __init__(self, values: NeuralValues, *, loss: str = "huber", delta: float = 1.0,
                 targets: TargetCache | None = None):
        super().__init__()
        if loss not in ("huber", "mse"):
            raise ValueError(f"loss must be 'huber' or 'mse', got {loss!r}")
        self.values = values
        self.value_network = values.net
        self.loss_function = loss
        self.delta = float(delta)
        self.targets = targets
        self._zero = torch.zeros((), dtype=values.dtype, device=values.device)  # a part the batch does not have

    def _elementwise(self, pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        if self.loss_function == "mse":
            return 0.5 * (pred - y) ** 2
        return F.huber_loss(pred, y, reduction="none", delta=self.delta)

    @torch.no_grad()
    def targets_of(self, start: torch.Tensor, discount: torch.Tensor, terminal: torch.Tensor,
                   pseudo_reward: torch.Tensor, *, next_view: torch.Tensor | None = None,
                   next_view_id: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(y, y~)`` of rows ``start`` (Q node, key row) ending in ``next_view`` (their views)
        or ``next_view_id`` (ids into the target cache's view table), under the target networks
        (module docstring): the tensor-level :meth:`value_estimate`."""
        v = self.values
        node = v.q_node.index_select(0, start[:, 0])
        # V1 = V(i, s') = V(a*, s') + C(i, s', a*);  Vt1 = max_a' [V(a', s') + C~(i, s', a')]
        if next_view is not None:
            ev = v.evaluate(next_view, v.target)
            V1 = ev["V"].gather(1, node.unsqueeze(1)).squeeze(1)
            Vt1 = ev["Vt"].gather(1, node.unsqueeze(1)).squeeze(1)
        else:
            V1, Vt1 = self.targets.lookup(next_view_id, node, tilde=bool(v.pseudo))
        y = discount * V1.masked_fill(terminal, 0.0)
        # without a pseudo-reward anywhere C~ is C, Vt1 is V1 and R~ is 0: y~ is y
        return y, discount * torch.where(terminal, pseudo_reward, Vt1) if v.pseudo else y

    def value_estimate(self, q: TensorDictBase) -> TensorDictBase:
        """Write the targets ``target_C`` (y) and ``target_Ct`` (y~) of the rows of ``q``
        (module docstring) under the target networks; returns ``q``."""
        view = {"next_view": q["next_view"]} if "next_view" in q.keys() else {"next_view_id": q["next_view_id"]}
        y, yt = self.targets_of(q["start"], q["discount"], q["terminal"], q["pseudo_reward"], **view)
        q.set("target_C", y)
        q.set("target_Ct", yt)
        return q

    def _core(self, q_flat, q_val, qn, y, yt, weight, l_flat, l_val, lp, reward):
        """The differentiable part on plain tensors (what ``compile`` compiles): the losses of
        the rows whose inputs ``(idx, val)`` were gathered from the key banks. A part the
        batch does not have comes as None and gives 0."""
        v = self.values
        loss_C = loss_Ct = loss_V = self._zero
        q_row = l_row = None
        if qn is not None:
            out = v.net.q.forward_sparse(q_flat, q_val, qn)
            lc = self._elementwise(out[:, 0], y)
            loss_C = lc.mean() if weight is None else (lc * weight).sum()
            q_row = lc.detach()
            if v.pseudo:  # C~ is learned only at the Q nodes of tasks with a pseudo-reward
                has_ct = v.ct_col.index_select(0, qn) == 1
                pred_t = out.gather(1, v.ct_col.index_select(0, qn).unsqueeze(1)).squeeze(1)
                lct = torch.where(has_ct, self._elementwise(pred_t, yt), torch.zeros_like(lc))
                loss_Ct = lct.mean() if weight is None else (lct * weight).sum()
                q_row = q_row + lct.detach()
        if lp is not None:
            ll = self._elementwise(v.net.leaf.forward_sparse(l_flat, l_val, lp)[:, 0], reward)
            loss_V = ll.mean()
            l_row = ll.detach()
        return loss_C, loss_Ct, loss_V, q_row, l_row

    def compile_core(self, **kwargs) -> None:
        """Run the differentiable part through ``torch.compile`` (``kwargs`` are its options)."""
        self._core_fn = torch.compile(self._core, **({"dynamic": False} | kwargs))

    def losses(self, q_start=None, y=None, yt=None, weight=None, leaf_start=None, reward=None) -> tuple:
        """The tensor-level :meth:`forward`: ``(loss_C, loss_Ct, loss_V, q_row_loss,
        leaf_row_loss)`` of the Q rows ``q_start`` (Q node, key row) with targets ``y``, ``y~``
        and row weights ``weight`` (None: the mean), and of the primitive rows ``leaf_start``
        (primitive index, key row) with rewards ``reward`` (either part None: absent; its loss
        0, its row losses None). The neural backend calls this directly: on networks as small
        as Taxi's, building and reading TensorDicts every step cost a visible share of the
        step (``scripts/bench_neural.py``)."""
        v = self.values
        args = [None] * 10
        if q_start is not None:
            args[:6] = (*v.q_bank.gather(q_start[:, 1]), q_start[:, 0], y, yt, weight)
        if leaf_start is not None:
            args[6:] = (*v.leaf_bank.gather(leaf_start[:, 1]), leaf_start[:, 0], reward)
        return getattr(self, "_core_fn", self._core)(*args)

    def forward(self, td: TensorDictBase) -> TensorDict:
        """The losses of a batch (see the class docstring)."""
        keys = td.keys()
        args = {}
        if "q" in keys:
            q = td.get("q")
            if "target_C" not in q.keys():
                self.value_estimate(q)
            args.update(q_start=q["start"], y=q["target_C"], yt=q["target_Ct"], weight=q.get("weight", None))
        if "leaf" in keys:
            leaf = td.get("leaf")
            args.update(leaf_start=leaf["start"], reward=leaf["reward"])
        loss_C, loss_Ct, loss_V, q_row, l_row = self.losses(**args)
        out = {"loss_C": loss_C, "loss_Ct": loss_Ct, "loss_V": loss_V}
        if q_row is not None:
            out["q_row_loss"] = q_row
        if l_row is not None:
            out["leaf_row_loss"] = l_row
        return TensorDict(out, batch_size=[])
