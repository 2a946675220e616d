"""The dense output of a step (pipeline.engines.dense) against brute-force sampling
of the same cubic Hermite polynomial, and its accuracy on a known motion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pipeline.engines.dense import hermite_peak

SAMPLES = np.linspace(0.0, 1.0, 20001)


def sampled_peak(q0, q1, v0, v1, h):
    """max |p(s)| of the cubic Hermite polynomial on a fine grid of s (written out
    here from its textbook basis, independently of the module)."""
    s = SAMPLES
    basis = (2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2)
    values = basis[0] * q0 + basis[1] * h * v0 + basis[2] * q1 + basis[3] * h * v1
    return np.abs(values).max()


def sampling_error(q0, q1, v0, v1, h):
    """How far the grid's maximum may lie below the true one: |p''| Delta^2 / 8 near a
    peak, |p''(s)| <= 2 |c| + 6 |d| for p = a + b s + c s^2 + d s^3 on [0, 1] (the
    textbook basis's coefficients). CI found 1.6e-11 beyond a fixed 1e-12."""
    c = -3 * q0 - 2 * h * v0 + 3 * q1 - h * v1
    d = 2 * q0 + h * v0 - 2 * q1 + h * v1
    spacing = SAMPLES[1] - SAMPLES[0]
    return (2 * abs(c) + 6 * abs(d)) * spacing**2 / 8


finite = st.floats(-3.0, 3.0)


@settings(max_examples=300, deadline=None)
@given(q0=finite, q1=finite, v0=finite, v1=finite, h=st.floats(1e-3, 1.0))
@example(q0=1.0, q1=0.0, v0=0.00390625, v1=-2.0, h=1.0)  # a peak between grid points (CI, 2026-12-15)
def test_the_peak_lies_between_the_end_points_and_the_interpolants_maximum(q0, q1, v0, v1, h):
    """A value the interpolant takes, never below the ends; equal to its maximum where
    the rate does not turn within the step."""
    with np.errstate(all="ignore"):
        peak = hermite_peak(np.float64(q0), np.float64(q1), np.float64(v0), np.float64(v1), np.float64(h))
    ends = max(abs(q0), abs(q1))
    assert ends <= peak <= sampled_peak(q0, q1, v0, v1, h) + sampling_error(q0, q1, v0, v1, h) + 1e-12
    if v0 * v1 >= 0:
        assert peak == ends


def test_two_beating_modes_are_peaked_to_fourth_order():
    """q = sin t + 0.5 sin(2.7 t + 1) stepped at h: the error of the step's peak
    against the true one falls like h^4 (step points: like h^2)."""

    def motion(t):
        return np.sin(t) + 0.5 * np.sin(2.7 * t + 1.0), np.cos(t) + 1.35 * np.cos(2.7 * t + 1.0)

    errors, sampled = [], []
    for h in (0.2, 0.1):
        t = np.arange(0.0, 20.0, h)
        (q0, v0), (q1, v1) = motion(t), motion(t + h)
        true = np.array([np.abs(motion(start + np.linspace(0.0, h, 401))[0]).max() for start in t])
        with np.errstate(all="ignore"):
            errors.append(np.abs(hermite_peak(q0, q1, v0, v1, h) - true).max())
        sampled.append(np.abs(np.maximum(np.abs(q0), np.abs(q1)) - true).max())
    assert errors[0] / errors[1] > 10 and sampled[0] / sampled[1] < 5
    assert errors[1] < sampled[1] / 50


def test_a_sine_peak_between_steps_is_found_to_fourth_order():
    """sin t sampled every h: the step points miss its peak 1 by up to h^2/8; the
    Hermite peak errs by O(h^4) (halving h divides the error by about 16)."""
    errors = []
    for h in (0.2, 0.1):
        t = np.pi / 2 - h / 2 + h * np.arange(-5, 5)  # the peak falls mid-step
        with np.errstate(all="ignore"):
            peaks = hermite_peak(np.sin(t), np.sin(t + h), np.cos(t), np.cos(t + h), h)
        errors.append(abs(peaks.max() - 1.0))
        assert np.sin(np.r_[t, t[-1] + h]).max() == pytest.approx(np.cos(h / 2))  # the samples miss it by h^2/8
    assert errors[1] < errors[0] / 10 and errors[0] < 1e-4


def test_nan_only_from_a_non_finite_state():
    with np.errstate(all="ignore"):
        assert hermite_peak(0.0, 0.0, 0.0, 0.0, 0.1) == 0.0  # no root: the ends
        assert hermite_peak(1.0, 1.0, 0.0, 0.0, 0.1) == pytest.approx(1.0)
        assert np.isnan(hermite_peak(np.nan, 0.0, 0.0, 0.0, 0.1))
        assert np.isnan(hermite_peak(0.0, 0.0, np.inf, 0.0, 0.1))
