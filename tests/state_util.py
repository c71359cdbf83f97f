"""Shared test helper: compare learner state dicts (nested dicts, lists, tensors) exactly."""

from __future__ import annotations

import torch


def state_diff(x, y, path: str = "") -> str | None:
    """The first path where two state dicts differ, or None. Tensors compare exactly; replay
    storage over its filled part only (the rest is uninitialised memory); the wall-clock
    counter ``train_time`` is ignored."""
    if isinstance(x, dict) and "_len" in x and "_storage" in x:
        n = x["_len"]
        if n != y.get("_len"):
            return path
        for k in x["_storage"]:
            if not torch.equal(x["_storage"][k][:n], y["_storage"][k][:n]):
                return f"{path}/{k}"
        return None
    if isinstance(x, dict):
        if not isinstance(y, dict) or x.keys() != y.keys():
            return path
        return next((d for k in x if (d := state_diff(x[k], y[k], f"{path}/{k}")) is not None), None)
    if isinstance(x, (list, tuple)):
        if not isinstance(y, (list, tuple)) or len(x) != len(y):
            return path
        return next((d for i, (u, v) in enumerate(zip(x, y)) if (d := state_diff(u, v, f"{path}[{i}]")) is not None), None)
    if isinstance(x, torch.Tensor):
        return None if isinstance(y, torch.Tensor) and x.shape == y.shape and torch.equal(x, y) else path
    if path.endswith("train_time") or x == y:
        return None
    return f"{path}: {x!r} != {y!r}"
