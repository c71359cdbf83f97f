"""The one codec for tables keyed by abstracted states, in checkpoints.

A table ``{key: value}`` is stored as its keys in one JSON string and its values in one
tensor: loadable with ``torch.load(weights_only=True)``, and fast both ways (one C-level
parse instead of a Python literal per key). Keys are hashable, so they hold no lists: a JSON
array always was a tuple, and decodes back to one. numpy scalars are written as the python
scalars they equal (``np.int64(3)`` as ``3``), so a user's numpy-typed keys round-trip too.
"""

from __future__ import annotations

import json
from typing import Any, Hashable

import numpy as np


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"a table key holds {type(x).__name__} {x!r}: keys are ints, floats, strings, bools, None or tuples")


def _tuples(x: Any) -> Hashable:
    if isinstance(x, list):
        return tuple(_tuples(v) for v in x)
    return x


def pack(table: dict, dtype=None) -> dict:
    """``{key: value}`` -> ``{"keys": json, "values": tensor}`` (a value may be a number or a
    row of numbers; ``dtype`` default float64)."""
    import torch

    keys = json.dumps(list(table), default=_plain, separators=(",", ":"))
    values = torch.tensor(list(table.values()), dtype=dtype or torch.float64)
    return {"keys": keys, "values": values}


def pack_counts(tables: list[dict]) -> list[dict]:
    """A list of ``{key: count}`` tables (integer values)."""
    import torch

    return [pack(t, dtype=torch.int64) for t in tables]


def unpack(state: dict | list) -> dict:
    """The table :func:`pack` stored; also reads the ``[[repr(key), value], ...]`` rows of
    checkpoints written before this codec."""
    if isinstance(state, list):
        import ast

        return {ast.literal_eval(k): v for k, v in state}
    keys = [_tuples(k) for k in json.loads(state["keys"])]
    return dict(zip(keys, state["values"].tolist()))
