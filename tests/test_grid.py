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
    params, y0 = batch_inputs(config.model.resolve(), values)
    assert len(params) == 6 and y0.shape == (4, 6) and np.all(y0[0] == 0.05)
    assert np.all(params.c == 2.0) and list(params.lam) == [1, 1, 2, 2, 3, 3]


def test_chain_grid_over_an_initial_coordinate():
    config = config_from_dict(
        {
            "model": {"name": "chain", "n_links": 3},
            "grid": {"q3_0": {"values": [0.0, 0.2]}, "tip_mass": {"values": [0.0, 0.5, 1.0]}},
            "parameters": {"lam": 0.8},
            "initial": {"v1_0": 0.1},
        }
    )
    model = config.model.resolve()
    values = grid_values(config)
    assert set(values) == {"point", *model.parameter_names, *model.initial_names}
    params, y0 = batch_inputs(model, values)
    assert len(params) == 6 and y0.shape == (6, 6)
    assert list(y0[2]) == [0.0] * 3 + [0.2] * 3  # q3_0, the first axis
    assert list(params.tip_mass) == [0.0, 0.5, 1.0] * 2 and np.all(params.lam == 0.8)
    assert np.all(y0[0] == 0.01) and np.all(y0[3] == 0.1) and np.all(y0[5] == 0.0)  # q1_0, v1_0, v3_0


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
