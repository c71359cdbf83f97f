"""The key codec of checkpoints (deepmaxq/values/keys.py): exact round trips, fast loads."""

import io

import numpy as np
import pytest
import torch

from deepmaxq.values.keys import pack, pack_counts, unpack


def roundtrip(table, **kw):
    buf = io.BytesIO()
    torch.save(pack(table, **kw), buf)
    buf.seek(0)
    return unpack(torch.load(buf, weights_only=True))


def test_nested_tuples_numpy_scalars_and_mixed_shapes_round_trip_in_order():
    table = {
        3: 1.5, (): -2.0, (1, 2): 0.25, ((4, 5, 6, 7), ("DM1", "", "DA2")): 7.0, (True, None, 2.5): 1e-300,
        (np.int64(9), np.bool_(False), np.float32(0.5)): 3.0, ("a",): 4.0, (((1,),),): 5.0, "Nav(T1)": 6.0,
        ((4, 5, 6, 7), ("DA2", "", "DM1")): 8.0,
    }
    back = roundtrip(table)
    expected = {
        3: 1.5, (): -2.0, (1, 2): 0.25, ((4, 5, 6, 7), ("DM1", "", "DA2")): 7.0, (True, None, 2.5): 1e-300,
        (9, False, 0.5): 3.0, ("a",): 4.0, (((1,),),): 5.0, "Nav(T1)": 6.0, ((4, 5, 6, 7), ("DA2", "", "DM1")): 8.0,
    }
    assert back == expected and list(back) == list(expected)  # the table's order is kept
    numpy_key = list(back)[5]
    assert [type(x) for x in numpy_key] == [int, bool, float]
    assert list(back.values()) == list(table.values())  # float64: exact


def test_empty_tables_counts_and_rows():
    assert roundtrip({}) == {}
    counts = unpack(pack_counts([{(1, 2): 3, (4, 5): 1}])[0])
    assert counts == {(1, 2): 3, (4, 5): 1} and all(type(v) is int for v in counts.values())
    assert roundtrip({(0, 1): [1.0, -2.0], (1, 1): [0.5, 0.0]}) == {(0, 1): [1.0, -2.0], (1, 1): [0.5, 0.0]}


def test_old_repr_rows_still_load():
    assert unpack([["(1, 'a')", 2.0], ["3", 1.0]]) == {(1, "a"): 2.0, 3: 1.0}


def test_a_key_of_another_type_is_refused_and_a_corrupt_shape_too():
    with pytest.raises(TypeError, match="keys are ints"):
        pack({(1, frozenset()): 0.0})
    state = pack({(1, 2): 0.0})
    state["groups"][0]["shape"] = '["i", "__import__"]'
    with pytest.raises(ValueError, match="corrupt"):
        unpack(state)
