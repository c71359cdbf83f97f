"""The one codec for tables keyed by abstracted states, in checkpoints.

A table ``{key: value}`` is stored column-wise, loadable with ``torch.load(weights_only=True)``
and fast both ways: keys are grouped by their *shape* (the nesting of tuples and the type of
each leaf: int, bool, float, str or None); each group's leaves go into one int64 tensor
(strings as indices into a vocabulary) and one float64 tensor, with the keys' positions, and
the values into one tensor. Decoding rebuilds a group's keys with one function made from its
shape, so a 300,000-entry table loads without a Python parse per key. numpy scalars are
stored as the python scalars they equal, so a user's numpy-typed keys round-trip too; the
order of the table is kept.
"""

from __future__ import annotations

import json
import numbers
from itertools import repeat
from typing import Any, Hashable

import numpy as np

LEAVES = {"i", "b", "f", "s", "n"}  # int, bool, float, str, None


_EXACT = {int: "i", float: "f", str: "s"}  # the common leaf types, without the ABC checks below


def _code(x: Any) -> str:
    c = _EXACT.get(type(x))
    if c is not None:
        return c
    if isinstance(x, (bool, np.bool_)):
        return "b"
    if isinstance(x, numbers.Integral):
        return "i"
    if isinstance(x, numbers.Real):
        return "f"
    if isinstance(x, str):
        return "s"
    if x is None:
        return "n"
    raise TypeError(f"a table key holds {type(x).__name__} {x!r}: keys are ints, floats, strings, bools, None or tuples")


def _shape(key: Hashable):
    return [_shape(k) for k in key] if isinstance(key, tuple) else _code(key)


def _leaves(key: Hashable, out: list) -> list:
    if isinstance(key, tuple):
        for k in key:
            _leaves(k, out)
    else:
        out.append(key)
    return out


def pack(table: dict, dtype=None) -> dict:
    """``{key: value}`` -> a dict of tensors and a JSON header (a value may be a number or a
    row of numbers; ``dtype`` default float64)."""
    import torch

    keys = list(table)
    by_shape: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        by_shape.setdefault(json.dumps(_shape(k)), []).append(i)
    vocab: dict[str, int] = {}
    groups = []
    for shape, positions in by_shape.items():
        ints, floats = [], []
        for i in positions:
            row_i, row_f = [], []
            for leaf in _leaves(keys[i], []):
                c = _code(leaf)
                if c == "f":
                    row_f.append(float(leaf))
                elif c == "s":
                    row_i.append(vocab.setdefault(leaf, len(vocab)))
                elif c != "n":
                    row_i.append(int(leaf))
            ints.append(row_i)
            floats.append(row_f)
        groups.append({"shape": shape, "positions": torch.tensor(positions, dtype=torch.int64),
                       "ints": torch.tensor(ints, dtype=torch.int64), "floats": torch.tensor(floats, dtype=torch.float64)})
    values = torch.tensor(list(table.values()), dtype=dtype or torch.float64)
    return {"vocab": json.dumps(list(vocab)), "groups": groups, "values": values}


def pack_counts(tables: list[dict]) -> list[dict]:
    """A list of ``{key: count}`` tables (integer values)."""
    import torch

    return [pack(t, dtype=torch.int64) for t in tables]


def _builder(shape):
    """``f(I, F, S) -> key`` for keys of ``shape`` (I: the int leaves, F: the float leaves,
    S: the vocabulary), written out once per shape from its validated codes."""
    counts = {"i": 0, "f": 0}

    def expr(node) -> str:
        if isinstance(node, list):
            return "(" + "".join(expr(n) + ", " for n in node) + ")"
        if node not in LEAVES:
            raise ValueError(f"corrupt table: unknown key leaf {node!r}")
        if node == "n":
            return "None"
        if node == "f":
            counts["f"] += 1
            return f"F[{counts['f'] - 1}]"
        counts["i"] += 1
        i = f"I[{counts['i'] - 1}]"
        return {"i": i, "b": f"bool({i})", "s": f"S[{i}]"}[node]

    return eval(f"lambda I, F, S: {expr(shape)}", {"__builtins__": {"bool": bool}})  # codes only: no data in the code


def unpack(state: dict | list) -> dict:
    """The table :func:`pack` stored; also reads the ``[[repr(key), value], ...]`` rows of
    checkpoints written before this codec."""
    if isinstance(state, list):
        import ast

        return {ast.literal_eval(k): v for k, v in state}
    vocab = json.loads(state["vocab"])
    values = state["values"].tolist()
    keys: list = [None] * len(values)
    for g in state["groups"]:
        build = _builder(json.loads(g["shape"]))
        n = len(g["positions"])
        ints = g["ints"].tolist() if g["ints"].numel() else repeat((), n)
        floats = g["floats"].tolist() if g["floats"].numel() else repeat((), n)
        built = map(build, ints, floats, repeat(vocab, n))
        if len(state["groups"]) == 1:  # one shape: the keys in the table's order already
            keys = list(built)
            break
        for p, k in zip(g["positions"].tolist(), built):
            keys[p] = k
    return dict(zip(keys, values))
