"""The Cartesian grid and its chunks."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pipeline.study.config import config_from_dict
from pipeline.study.grid import batch_inputs, chunk_ranges, grid_values


def test_grid_is_the_cartesian_product_in_c_order():
    config = config_from_dict(
        {
            "grid": {"lam": {"values": [1, 2, 3]}, "mu": {"values": [0.1, 0.2]}},
            "parameters": {"c": 2.0},
            "initial": {"q1_0": 0.05},
        }
    )
    values = grid_values(config)
    assert list(values["lam"]) == [1, 1, 2, 2, 3, 3]
    assert list(values["mu"]) == [0.1, 0.2] * 3
    assert np.all(values["c"] == 2.0) and np.all(values["q1_0"] == 0.05) and np.all(values["q2_0"] == 0.01)
    params, y0 = batch_inputs(values)
    assert len(params) == 6 and y0.shape == (4, 6) and np.all(y0[0] == 0.05)


def test_a_chunk_is_the_same_slice_of_the_whole_grid():
    config = config_from_dict({"grid": {"lam": {"start": 0, "stop": 5, "num": 7}, "q2_0": {"values": [0.1, 1]}}})
    whole = grid_values(config)
    part = grid_values(config, 5, 11)
    for name, column in part.items():
        np.testing.assert_array_equal(column, whole[name][5:11])


@given(n=st.integers(0, 5000), size=st.integers(1, 700))
def test_chunks_cover_every_point_once(n, size):
    ranges = chunk_ranges(n, size)
    covered = [i for a, b in ranges for i in range(a, b)]
    assert covered == list(range(n))
    assert all(0 < b - a <= size for a, b in ranges)
