"""The numba kernel of the exact 6-link chain agrees with the numpy engine (with the
shipped dense solve: the O(N) one is off by default, see pipeline.models.codegen)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from pipeline.engines.numba_engine import numba_engine  # noqa: E402
from pipeline.engines.registry import get_engine  # noqa: E402
from pipeline.engines.request import ObservationRequest  # noqa: E402
from pipeline.engines.schedule import Schedule  # noqa: E402
from pipeline.models import get_model  # noqa: E402


@pytest.mark.slow  # one numba compilation of a 6-link kernel (about 10 s the first time)
def test_structured_chain_kernel_agrees_with_the_numpy_engine():
    model = get_model("chain", "exact", 6)
    rng = np.random.default_rng(16)
    n = 24
    params = model.batch(n=n, lam=rng.uniform(0.05, 0.9, n), mu=rng.uniform(0.05, 0.5, n),
                         tip_mass=rng.uniform(0, 1, n), tip_inertia=rng.uniform(0, 0.2, n))  # fmt: skip
    y0 = model.initial_state(n, q1_0=rng.uniform(-0.3, 0.3, n), v3_0=rng.uniform(-0.2, 0.2, n))
    schedule = Schedule(dt=rng.uniform(0.02, 0.04, n), n_steps=rng.integers(100, 300, n))
    request = ObservationRequest(16, 0.2, 0.3, 2.0)
    fast = numba_engine(model, params, y0, schedule, request)
    slow = get_engine("numpy")(model, params, y0, schedule, request)
    assert list(fast) == list(slow)
    for name, want in slow.items():  # as tests/test_engine_numba.py's assert_same
        got = fast[name]
        if name in ("crossings", "turns"):
            np.testing.assert_array_equal(got, want, err_msg=name)
            continue
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{name}: NaN positions")
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-300, err_msg=name)
