"""The compiled engine: RK4 and the observers fused into one numba loop.

``numba_engine`` has the interface of ``pipeline.engines.numpy_engine`` and returns
the same raw observations: final state (4, N), escape time (s, NaN if none),
envelope (n_windows, N, rad), tail amplitudes of q1 and q2 (rad), zero-crossing
period (s) and count. It reproduces the numpy engine step by step: per-trajectory
``dt`` and ``n_steps``; RK4 with the coefficients of ``pipeline.engines.tableau.RK4``
(passed in as arrays, zero a_ij skipped); the numpy engine's operation order
(``integrate._Stepper``, which evaluates ``model.accelerations`` with shared terms),
with no fastmath, no fused multiply-adds and the same divisions; the same escape
test and freezing; observers that keep seeing a frozen state until the longest run
of the batch ends. The two engines therefore agree to the last bit as long as they
share that operation order, and to rounding (~1e-13 relative on runs that are not
chaotic) if it drifts.

Why it is fast: the numpy engine makes ~150 passes over the whole batch per step.
Here trajectories are processed in blocks of ``BLOCK`` lanes. A block's state,
parameters, RK4 stage slopes and accumulators live in one small (fields, BLOCK)
array that stays in L1 cache, and each step is five loops over the lanes (four
stages, then update, escape test and observers) whose bodies have no lane-dependent
branches, only selects, so LLVM vectorises them across trajectories (SIMD). Lanes
that escaped, finished or decayed (``ObservationRequest``) leave the active lanes
(compaction: once fewer than half of them would still step, the done ones are moved
behind the rest), and a block stops
once none is left; what the numpy observers would still record from the frozen
states is filled in afterwards.

The kernel is single-threaded and releases the GIL (``nogil``); parallelism comes
from running batches in separate workers. ``cache=True`` stores the machine code in
``__pycache__`` beside this file, so later processes load it instead of compiling
(~10 s for both models).

Tuning: on a host with AVX-512 the kernels are compiled for the CPU model
``TUNING_CPU`` (LLVM's generic AVX2-level x86-64-v3 scheduling, with every feature of
the host still allowed), unless the user chose one with NUMBA_CPU_NAME or
NUMBA_CPU_FEATURES. Measured on this project's machine (KVM, AVX-512 Xeon),
alternating runs of the same kernel: 1.95-2.03 s with it against 2.28-2.42 s with
numba's default (the host's own model), about 17 % faster. The choice is process-wide
(numba.config.CPU_NAME) and takes effect if nothing was compiled with numba before
this module is imported (workers import it afresh).
"""

from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np

from pipeline.engines.registry import ObservationRequest
from pipeline.engines.numpy_engine import ONE_THIRD, Schedule, weight_groups
from pipeline.models.legacy import MODELS, PAPER_INITIAL, PARAMETER_NAMES, Parameters, initial_state
from pipeline.engines.observers import Recorder, _first_step_at
from pipeline.engines.tableau import RK4

#: The CPU model to compile for on AVX-512 hosts (see the module docstring).
TUNING_CPU = "x86-64-v3"


def _host_has_avx512() -> bool:
    try:
        return " avx512f" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


# numba builds its code generator at the first compilation, reading config.CPU_NAME
# then: nothing has compiled yet when this module is imported by the pipeline.
if numba.config.CPU_NAME is None and numba.config.CPU_FEATURES is None and _host_has_avx512():
    numba.config.CPU_NAME = TUNING_CPU

#: Trajectories per block (SIMD lanes of the inner loop share one cache-resident block).
BLOCK = 128

# Rows of the block work array (one float64 row of BLOCK lanes per quantity):
# the state, per-lane constants, and the accumulators of escape and observers.
Q1, Q2, V1, V2 = 0, 1, 2, 3
LAM_C, MU, C, MU_BETA, C_KAPPA, GAMMA = 4, 5, 6, 7, 8, 9
DT, N_STEPS, T_END, TAIL_FIRST, SETTLE_FIRST = 10, 11, 12, 13, 14
ESCAPE, AMP1, AMP2, COUNT, FIRST_TIME, LAST_TIME = 15, 16, 17, 18, 19, 20
# Envelope: running maximum of the current window, its index, and the step at which
# the lane enters its next window (inf when in the last one).
CURRENT, WINDOW, BOUNDARY = 21, 22, 23
# RK4 stage slopes k_i (dq1, dq2, dv1, dv2); k_0 of q is the state's own velocity.
K0V1, K0V2 = 24, 25
K1Q1, K1Q2, K1V1, K1V2 = 26, 27, 28, 29
K2Q1, K2Q2, K2V1, K2V2 = 30, 31, 32, 33
K3Q1, K3Q2, K3V1, K3V2 = 34, 35, 36, 37
# Compaction: the lane's trajectory within the block, and the step after which it
# stopped being stepped (escaped or finished lanes leave the active lanes).
ORIGIN, STOPPED = 38, 39
# Decay: the floor (rad), the quiet windows it needs, the quiet windows so far, the
# decay time (s, NaN if none) and the last step the lane takes (its n_steps, or the
# step it decayed at).
FLOOR, HOLD, QUIET, DECAY, STOP = 40, 41, 42, 43, 44
FIELDS = 45
#: Active lanes are repacked (the finished ones moved behind them) once fewer than
#: this fraction of them would still step, unless only a few lanes are left.
REPACK_FRACTION = 0.5
REPACK_MIN_LANES = 16

if RK4.stages != 4 or [members for _, members in weight_groups(RK4.b)] != [[0, 3], [1, 2]]:
    raise ImportError("engine_numba's fused kernel is written for a 4-stage tableau with b0 = b3, b1 = b2")
#: The tableau as arrays: TABLEAU_A[i, j] = a_ij below the diagonal (zeros elsewhere).
TABLEAU_A = np.zeros((RK4.stages, RK4.stages))
for _i, _row in enumerate(RK4.a):
    TABLEAU_A[_i, : len(_row)] = _row
TABLEAU_B = np.array(RK4.b, dtype=np.float64)
#: Which a_ij are non-zero, as bits in the order (1,0), (2,0), (2,1), (3,0), (3,1), (3,2):
#: passed as a compile-time constant so that zero terms are skipped, as rk_step does.
STAGE_TERMS = sum(1 << k for k, (i, j) in enumerate((i, j) for i in range(4) for j in range(i)) if RK4.a[i][j])


@numba.njit
def _maximum(a, b):
    """np.maximum for two floats: the larger one, NaN if either is NaN."""
    return a if (a >= b or a != a) else b


@numba.njit
def _solve(q1, d, v1, v2, m12, s, f, g1, g2, lam_c, mu, c, mu_beta, c_kappa, gamma):
    """The accelerations (q1'', q2'') in rad/s^2 given the model terms m12 (coupling),
    s (gyroscopic), f (follower) and g1, g2 (gravity), with the numpy engine's
    operation order (``integrate._Stepper``: shared term w, products lam_c = lam c,
    mu_beta = mu beta, c_kappa = c kappa formed once per run; a2 from Cramer's rule,
    then a1 = (r1 - m12 a2) / 3 from the first row)."""
    w = (v1 - v2) * mu_beta + d * c_kappa
    r1 = f * lam_c - v2 * v2 * s - w - q1 * c - v1 * mu + g1 * gamma * 3.0
    r2 = v1 * v1 * s + w + g2 * gamma
    det = 3.0 - m12 * m12
    a2 = (r2 * 3.0 - m12 * r1) / det
    return (r1 - m12 * a2) * ONE_THIRD, a2


@numba.njit
def _accelerations_cubic(q1, q2, v1, v2, lam_c, mu, c, mu_beta, c_kappa, gamma):
    """(q1'', q2'') of the cubic model, rad/s^2 (MODELS["cubic"])."""
    d = q1 - q2
    d2 = d * d
    m12 = d2 * -0.5 + 1.0  # 1 - d^2 / 2
    f = (d2 * (-1.0 / 6.0) + 1.0) * d  # d - d^3 / 6
    return _solve(q1, d, v1, v2, m12, d, f, q1, q2, lam_c, mu, c, mu_beta, c_kappa, gamma)


@numba.njit
def _accelerations_exact(q1, q2, v1, v2, lam_c, mu, c, mu_beta, c_kappa, gamma):
    """(q1'', q2'') of the exact model, rad/s^2 (MODELS["exact"])."""
    d = q1 - q2
    s = math.sin(d)
    # Without gravity its terms are gamma g = 0 whatever g: skip the two sines.
    g1 = math.sin(q1) if gamma != 0.0 else 0.0
    g2 = math.sin(q2) if gamma != 0.0 else 0.0
    return _solve(q1, d, v1, v2, math.cos(d), s, s, g1, g2, lam_c, mu, c, mu_beta, c_kappa, gamma)


@numba.njit
def _rate(exact, w, lane, q1, q2, v1, v2):
    """The accelerations of lane ``lane`` of block ``w`` at the state (q1, q2, v1, v2)."""
    numba.literally(exact)  # compile-time model choice: the other branch is pruned
    lam_c, mu, c = w[LAM_C, lane], w[MU, lane], w[C, lane]
    mu_beta, c_kappa, gamma = w[MU_BETA, lane], w[C_KAPPA, lane], w[GAMMA, lane]
    if exact:
        return _accelerations_exact(q1, q2, v1, v2, lam_c, mu, c, mu_beta, c_kappa, gamma)
    return _accelerations_cubic(q1, q2, v1, v2, lam_c, mu, c, mu_beta, c_kappa, gamma)


@numba.njit
def _window(step, n, n_windows):
    """The envelope window of step ``step`` (1-based) of an n-step run, exactly as
    ``observers.Envelope.update`` files it (keep the two in step)."""
    return min((step * n_windows - 1) // n, n_windows - 1)


@numba.njit
def _next_boundary(window, n, n_windows):
    """The first step whose ``_window`` exceeds ``window`` (inf from the last window):
    the smallest step with step W - 1 >= (window + 1) n."""
    if window >= n_windows - 1:
        return np.inf
    return float(((window + 1) * n + n_windows) // n_windows)


@numba.njit
def _repack(w, active, t_step):
    """Move the lanes among the first ``active`` that will not step again (escaped,
    or finished or decayed by step ``t_step``) behind those that will (which keep their order);
    each done lane remembers ``t_step`` as its stopping step and ``ORIGIN`` where its
    results go. Returns the new number of active lanes."""
    keep = 0
    for lane in range(active):
        done = (w[ESCAPE, lane] == w[ESCAPE, lane]) | (t_step >= w[STOP, lane])
        if not done:
            if lane != keep:
                for field in range(FIELDS):
                    w[field, keep], w[field, lane] = w[field, lane], w[field, keep]
            keep += 1
        else:
            w[STOPPED, lane] = t_step
    # A done lane's STOPPED travels with it through the swaps: lanes keep..active-1
    # are all done lanes that know their stopping step.
    return keep


@numba.njit
def _integrate(
    exact, terms, y0, prm, dt, n_steps, tail_first, settle_first, position, decay_windows, a, b, radius,
    decay_ratio, n_windows, last_step,
    y_out, escape_out, envelope_out, amplitude_out, count_out, first_out, last_out, decay_out,
):  # fmt: skip
    """Integrate and observe the batch ``y0`` (4, N) block by block, writing the
    ``*_out`` arrays; ``exact`` (a compile-time constant) picks the model."""
    numba.literally(exact)
    numba.literally(terms)
    # Run g of the inputs (sorted by length) is run position[g] of the outputs.
    n = y0.shape[1]
    a10, a20, a21, a30, a31, a32 = a[1, 0], a[2, 0], a[2, 1], a[3, 0], a[3, 1], a[3, 2]
    # Compile-time constants (terms is a literal): the skipped branches vanish.
    t10, t20, t21 = (terms & 1) != 0, (terms & 2) != 0, (terms & 4) != 0
    t30, t31, t32 = (terms & 8) != 0, (terms & 16) != 0, (terms & 32) != 0
    b0, b1 = b[0], b[1]
    w = np.empty((FIELDS, BLOCK))
    for start in range(0, n, BLOCK):
        width = min(BLOCK, n - start)
        block_last = 0
        for lane in range(BLOCK):
            g = start + lane
            if lane < width:
                q1, q2 = y0[0, g], y0[1, g]
                w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane] = q1, q2, y0[2, g], y0[3, g]
                lam, mu, c = prm[0, g], prm[1, g], prm[2, g]
                kappa, beta, gamma = prm[3, g], prm[4, g], prm[5, g]
                steps = n_steps[g]
                block_last = max(block_last, steps)
                w[DT, lane], w[N_STEPS, lane], w[T_END, lane] = dt[g], steps, dt[g] * steps
                w[TAIL_FIRST, lane], w[SETTLE_FIRST, lane] = tail_first[g], settle_first[g]
                w[CURRENT, lane] = _maximum(abs(q1), abs(q2))  # window 0 holds the initial amplitude
                w[BOUNDARY, lane] = _next_boundary(0, steps, n_windows)
                w[FLOOR, lane], w[HOLD, lane], w[STOP, lane] = decay_ratio * w[CURRENT, lane], decay_windows[g], steps
            else:  # padding lane of the last block: never running, never stored
                lam, mu, c, kappa, beta, gamma = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane] = 0.0, 0.0, 0.0, 0.0
                w[DT, lane], w[N_STEPS, lane], w[T_END, lane] = 0.0, 0.0, 0.0
                w[TAIL_FIRST, lane], w[SETTLE_FIRST, lane] = np.inf, np.inf
                w[CURRENT, lane], w[BOUNDARY, lane] = 0.0, np.inf
                w[FLOOR, lane], w[HOLD, lane], w[STOP, lane] = 0.0, 1.0, 0.0
            w[LAM_C, lane], w[MU, lane], w[C, lane] = lam * c, mu, c
            w[MU_BETA, lane], w[C_KAPPA, lane], w[GAMMA, lane] = mu * beta, c * kappa, gamma
            w[ESCAPE, lane], w[AMP1, lane], w[AMP2, lane] = np.nan, 0.0, 0.0
            w[COUNT, lane], w[FIRST_TIME, lane], w[LAST_TIME, lane] = 0.0, np.nan, np.nan
            w[WINDOW, lane] = 0.0
            w[ORIGIN, lane], w[STOPPED, lane] = lane, 0.0
            w[QUIET, lane], w[DECAY, lane] = 0.0, np.nan
        active = width  # lanes 0 .. active-1 are stepped; the others are done
        next_event = np.inf  # the next step at which some lane enters a new window
        for lane in range(active):
            next_event = min(next_event, w[BOUNDARY, lane])

        step = 0
        while step < block_last:
            step += 1
            t_step = float(step)
            if t_step == next_event:
                # Lanes entering a new envelope window store the finished one (rare:
                # n_windows times per run, so this scalar pass costs little).
                next_event = np.inf
                for lane in range(active):
                    if w[BOUNDARY, lane] == t_step:
                        steps = int(w[N_STEPS, lane])
                        envelope_out[int(w[WINDOW, lane]), position[start + int(w[ORIGIN, lane])]] = w[CURRENT, lane]
                        if decay_ratio > 0.0:
                            # As observers.Envelope: a running lane whose last HOLD complete
                            # windows stayed at or below its floor takes this step, then stops.
                            quiet = w[QUIET, lane] + 1.0 if w[CURRENT, lane] <= w[FLOOR, lane] else 0.0
                            w[QUIET, lane] = quiet
                            escape = w[ESCAPE, lane]
                            if quiet >= w[HOLD, lane] and t_step < w[STOP, lane] and escape != escape:
                                w[DECAY, lane] = w[DT, lane] * t_step
                                w[STOP, lane] = t_step
                        window = _window(step, steps, n_windows)
                        w[WINDOW, lane], w[CURRENT, lane] = window, 0.0
                        w[BOUNDARY, lane] = _next_boundary(window, steps, n_windows)
                    next_event = min(next_event, w[BOUNDARY, lane])
            # One RK4 step as five SIMD loops over the lanes: one per stage, then the
            # update with escape test and observers. Splitting keeps each iteration's
            # dependency chain short, so the CPU overlaps neighbouring lanes.
            # Stage i is y + sum_j (a_ij dt) k_j, summed in j order as rk_step does;
            # the slopes of q are the stage velocities (k_0's are the state's own).
            for lane in range(active):
                q1, q2, v1, v2 = w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane]
                w[K0V1, lane], w[K0V2, lane] = _rate(exact, w, lane, q1, q2, v1, v2)
            for lane in range(active):
                h = w[DT, lane]
                s1, s2, s3, s4 = w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane]
                if t10:
                    f = a10 * h
                    s1, s2 = s1 + f * w[V1, lane], s2 + f * w[V2, lane]
                    s3, s4 = s3 + f * w[K0V1, lane], s4 + f * w[K0V2, lane]
                w[K1Q1, lane], w[K1Q2, lane] = s3, s4
                w[K1V1, lane], w[K1V2, lane] = _rate(exact, w, lane, s1, s2, s3, s4)
            for lane in range(active):
                h = w[DT, lane]
                s1, s2, s3, s4 = w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane]
                if t20:
                    f = a20 * h
                    s1, s2 = s1 + f * w[V1, lane], s2 + f * w[V2, lane]
                    s3, s4 = s3 + f * w[K0V1, lane], s4 + f * w[K0V2, lane]
                if t21:
                    f = a21 * h
                    s1, s2 = s1 + f * w[K1Q1, lane], s2 + f * w[K1Q2, lane]
                    s3, s4 = s3 + f * w[K1V1, lane], s4 + f * w[K1V2, lane]
                w[K2Q1, lane], w[K2Q2, lane] = s3, s4
                w[K2V1, lane], w[K2V2, lane] = _rate(exact, w, lane, s1, s2, s3, s4)
            for lane in range(active):
                h = w[DT, lane]
                s1, s2, s3, s4 = w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane]
                if t30:
                    f = a30 * h
                    s1, s2 = s1 + f * w[V1, lane], s2 + f * w[V2, lane]
                    s3, s4 = s3 + f * w[K0V1, lane], s4 + f * w[K0V2, lane]
                if t31:
                    f = a31 * h
                    s1, s2 = s1 + f * w[K1Q1, lane], s2 + f * w[K1Q2, lane]
                    s3, s4 = s3 + f * w[K1V1, lane], s4 + f * w[K1V2, lane]
                if t32:
                    f = a32 * h
                    s1, s2 = s1 + f * w[K2Q1, lane], s2 + f * w[K2Q2, lane]
                    s3, s4 = s3 + f * w[K2V1, lane], s4 + f * w[K2V2, lane]
                w[K3Q1, lane], w[K3Q2, lane] = s3, s4
                w[K3V1, lane], w[K3V2, lane] = _rate(exact, w, lane, s1, s2, s3, s4)
            alive = 0  # lanes that will still step after this one
            for lane in range(active):
                q1, q2, v1, v2 = w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane]
                h = w[DT, lane]
                # y + (b0 dt)(k0 + k3) + (b1 dt)(k1 + k2), as the numpy engine groups
                # equal weights (integrate.weight_groups; b0 = b3, b1 = b2 for RK4).
                f03, f12 = b0 * h, b1 * h
                n1 = ((v1 + w[K3Q1, lane]) * f03 + (w[K1Q1, lane] + w[K2Q1, lane]) * f12) + q1
                n2 = ((v2 + w[K3Q2, lane]) * f03 + (w[K1Q2, lane] + w[K2Q2, lane]) * f12) + q2
                n3 = ((w[K0V1, lane] + w[K3V1, lane]) * f03 + (w[K1V1, lane] + w[K2V1, lane]) * f12) + v1
                n4 = ((w[K0V2, lane] + w[K3V2, lane]) * f03 + (w[K1V2, lane] + w[K2V2, lane]) * f12) + v2

                # Escape: a running lane whose new state is non-finite or outside the
                # radius keeps its last state and records the end of this step (s).
                # Every condition is a select, not a branch, so the loop vectorises.
                stop = w[STOP, lane]
                escape = w[ESCAPE, lane]
                running = (escape != escape) & (t_step <= stop)
                # (max(|q1|, |q2|) <= radius is False for NaN; v1 + v2 is non-finite if
                # either velocity is.)
                inside = _maximum(abs(n1), abs(n2)) <= radius
                keep = running & inside & (abs(n3 + n4) < np.inf)
                escape = h * t_step if (running and not keep) else escape
                alive += 1 if keep & (t_step < stop) else 0
                previous = q1
                if keep:
                    q1, q2, v1, v2 = n1, n2, n3, n4
                w[Q1, lane], w[Q2, lane], w[V1, lane], w[V2, lane] = q1, q2, v1, v2
                w[ESCAPE, lane] = escape

                # Observers see the (possibly frozen) state, as in the numpy engine.
                a1, a2 = abs(q1), abs(q2)
                w[CURRENT, lane] = _maximum(w[CURRENT, lane], _maximum(a1, a2))
                in_tail = t_step >= w[TAIL_FIRST, lane]
                amplitude1, amplitude2 = w[AMP1, lane], w[AMP2, lane]
                w[AMP1, lane] = _maximum(amplitude1, a1) if in_tail else amplitude1
                w[AMP2, lane] = _maximum(amplitude2, a2) if in_tail else amplitude2
                # Upward zero crossing of q1, its time interpolated linearly within the
                # step (computed for every lane, kept where it happened).
                crossed = (t_step >= w[SETTLE_FIRST, lane]) & (previous < 0.0) & (q1 >= 0.0)
                fraction = previous / (previous - q1)
                when = min(h * t_step, w[T_END, lane]) - h * (1.0 - fraction)
                count = w[COUNT, lane]
                first_time, last_time = w[FIRST_TIME, lane], w[LAST_TIME, lane]
                w[FIRST_TIME, lane] = when if crossed & (count == 0.0) else first_time
                w[LAST_TIME, lane] = when if crossed else last_time
                w[COUNT, lane] = count + 1.0 if crossed else count
            if alive == 0:
                break
            if alive < REPACK_FRACTION * active and active > REPACK_MIN_LANES:
                # Compaction: lanes that escaped, finished or decayed leave the active lanes
                # (moved behind them, order kept), so later steps cost only the rest.
                active = _repack(w, active, t_step)
                next_event = np.inf
                for lane in range(active):
                    next_event = min(next_event, w[BOUNDARY, lane])
        for lane in range(active):
            w[STOPPED, lane] = step

        for lane in range(width):
            g = start + int(w[ORIGIN, lane])  # input index (sorted order)
            o = position[g]  # output index (batch order)
            stopped = int(w[STOPPED, lane])
            steps = int(w[N_STEPS, lane])
            window = int(w[WINDOW, lane])
            envelope_out[window, o] = w[CURRENT, lane]
            q1, q2 = w[Q1, lane], w[Q2, lane]
            # The numpy observers keep seeing this frozen state in the steps
            # step+1 .. last_step of the batch: add it to the windows those fall in...
            frozen = _maximum(abs(q1), abs(q2))
            later = stopped + 1
            while later <= last_step:
                window = _window(later, steps, n_windows)
                envelope_out[window, o] = _maximum(envelope_out[window, o], frozen)
                if window == n_windows - 1:
                    break
                later = int(_next_boundary(window, steps, n_windows))
            # ...and to the tail maxima if any of those steps is in the tail.
            if max(stopped + 1, tail_first[g]) <= last_step:
                w[AMP1, lane] = _maximum(w[AMP1, lane], abs(q1))
                w[AMP2, lane] = _maximum(w[AMP2, lane], abs(q2))
            y_out[0, o], y_out[1, o], y_out[2, o], y_out[3, o] = q1, q2, w[V1, lane], w[V2, lane]
            escape_out[o] = w[ESCAPE, lane]
            decay_out[o] = w[DECAY, lane]
            amplitude_out[0, o], amplitude_out[1, o] = w[AMP1, lane], w[AMP2, lane]
            count_out[o] = int(w[COUNT, lane])
            first_out[o], last_out[o] = w[FIRST_TIME, lane], w[LAST_TIME, lane]


@numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _kernel_cubic(
    y0, prm, dt, n_steps, tail_first, settle_first, position, decay_windows, a, b, radius, decay_ratio,
    n_windows, last_step, y_out, escape_out, envelope_out, amplitude_out, count_out, first_out, last_out, decay_out,
):  # fmt: skip
    """The fused loop for the cubic model (see ``_integrate``)."""
    _integrate(
        False, STAGE_TERMS, y0, prm, dt, n_steps, tail_first, settle_first, position, decay_windows, a, b, radius,
        decay_ratio, n_windows, last_step,
        y_out, escape_out, envelope_out, amplitude_out, count_out, first_out, last_out, decay_out,
    )  # fmt: skip


@numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _kernel_exact(
    y0, prm, dt, n_steps, tail_first, settle_first, position, decay_windows, a, b, radius, decay_ratio,
    n_windows, last_step, y_out, escape_out, envelope_out, amplitude_out, count_out, first_out, last_out, decay_out,
):  # fmt: skip
    """The fused loop for the exact (trigonometric) model (see ``_integrate``)."""
    _integrate(
        True, STAGE_TERMS, y0, prm, dt, n_steps, tail_first, settle_first, position, decay_windows, a, b, radius,
        decay_ratio, n_windows, last_step,
        y_out, escape_out, envelope_out, amplitude_out, count_out, first_out, last_out, decay_out,
    )  # fmt: skip


KERNELS = {"cubic": _kernel_cubic, "exact": _kernel_exact}
assert set(KERNELS) == set(MODELS), "every model of pipeline.models.legacy needs a compiled kernel"


def numba_engine(
    model_name: str,
    params: Parameters,
    y0: np.ndarray,
    schedule: Schedule,
    request: ObservationRequest,
    recorder: Recorder | None = None,
) -> dict[str, np.ndarray]:
    """The observations of ``pipeline.engines.numpy_engine`` from the compiled kernel:
    ``y`` (4, N), ``escape_time`` (N,) s, ``envelope`` (n_windows, N) rad,
    ``amplitude_q1``/``amplitude_q2`` rad, ``period`` s and ``crossings`` (int64).

    Recording a trajectory stays with the numpy engine (``recorder`` must be None).
    """
    if recorder is not None:
        raise ValueError("the numba engine does not record trajectories; use the numpy engine")
    if model_name not in KERNELS:
        raise ValueError(f"unknown model {model_name!r}; allowed: {sorted(KERNELS)}")
    schedule = schedule.for_batch(y0.shape[1])
    n_windows = int(request.n_windows)
    if n_windows < 1:
        raise ValueError(f"n_windows must be at least 1, got {n_windows}")
    n_steps = np.asarray(schedule.n_steps, dtype=np.int64)
    n = n_steps.shape[0]
    if n and n_steps.min() < 1:
        raise ValueError("every trajectory needs at least one step")
    columns = {
        "y0": np.asarray(y0, dtype=np.float64),
        "prm": np.stack([getattr(params, name) for name in PARAMETER_NAMES]).astype(np.float64),
        "dt": np.asarray(schedule.dt, dtype=np.float64),
        "n_steps": n_steps,
        "tail_first": _first_step_at(schedule, 1.0 - request.tail_fraction),
        "settle_first": _first_step_at(schedule, request.settle_fraction),
        "decay_windows": np.broadcast_to(np.asarray(request.decay_windows, dtype=np.int64), (n,)),
    }
    # A block steps until its longest run ends: order the runs by length so that
    # each block's lanes finish together. Every run's result is independent of it.
    # The kernel writes each run's results straight to its batch position.
    position = np.argsort(n_steps, kind="stable") if np.any(np.diff(n_steps) < 0) else np.arange(n)
    if np.any(np.diff(n_steps) < 0):
        columns = {name: column[..., position] for name, column in columns.items()}
    columns = {name: np.ascontiguousarray(column) for name, column in columns.items()}
    out = {
        "y": np.empty((4, n)),
        "escape_time": np.empty(n),
        "envelope": np.zeros((n_windows, n)),
        "amplitude": np.empty((2, n)),
        "crossings": np.empty(n, dtype=np.int64),
        "first_time": np.empty(n),
        "last_time": np.empty(n),
        "decay_time": np.empty(n),
    }
    KERNELS[model_name](
        columns["y0"], columns["prm"], columns["dt"], columns["n_steps"],
        columns["tail_first"], columns["settle_first"], position, columns["decay_windows"], TABLEAU_A, TABLEAU_B,
        float(request.escape_radius), float(request.decay_ratio), n_windows, int(n_steps.max()) if n else 0,
        out["y"], out["escape_time"], out["envelope"], out["amplitude"],
        out["crossings"], out["first_time"], out["last_time"], out["decay_time"],
    )  # fmt: skip
    # As observers.ZeroCrossings.result.
    count, first_time, last_time = out["crossings"], out["first_time"], out["last_time"]
    with np.errstate(invalid="ignore", divide="ignore"):
        period = np.where(count >= 2, (last_time - first_time) / np.maximum(count - 1, 1), np.nan)
    return {
        "y": out["y"],
        "escape_time": out["escape_time"],
        "decay_time": out["decay_time"],
        "envelope": out["envelope"],
        "amplitude_q1": out["amplitude"][0],
        "amplitude_q2": out["amplitude"][1],
        "period": period,
        "crossings": count,
    }


def kernels_cached(models: tuple[str, ...]) -> bool:
    """Whether numba's disk cache already holds the kernels of ``models`` for this
    version of this file (then worker processes load them and the parent need not).
    A hint read from numba's cache index (not public API): False whenever unsure."""
    try:
        return all(bool(KERNELS[model]._cache._cache_file._load_index()) for model in models)
    except (AttributeError, KeyError, OSError, EOFError, ValueError):
        return False


def warm_up(models: tuple[str, ...] = tuple(KERNELS)) -> None:
    """Compile (or load from the cache, ~0.4 s each) the kernels of ``models`` on a
    tiny batch."""
    params = Parameters.batch(n=2)
    y0 = initial_state(2, PAPER_INITIAL["q1_0"], PAPER_INITIAL["q2_0"])
    schedule = Schedule.from_step(1.0, 0.1)
    schedule = Schedule(np.full(2, schedule.dt[0]), np.full(2, schedule.n_steps[0]))
    request = ObservationRequest(n_windows=4, tail_fraction=0.1, settle_fraction=0.5, escape_radius=2.5)
    for model_name in models:
        numba_engine(model_name, params, y0, schedule, request)
