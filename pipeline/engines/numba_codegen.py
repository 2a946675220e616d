"""Source of the compiled engine's kernel, generated per model and tableau.

``kernel_source(model)`` prints one Python module that numba compiles. Its first
part, ``kernel_header`` (sizes, stage tables, rows, the model's lane code, the LDL^T
solve, and the stage loops that use them), is shared with the shooting's flow
(``numba_flow``) and the bench's bare reference (``pipeline.bench_reference``). The
module holds the model's own lane code (``model.numba_source()``: ``lane_constants``
and ``rate``, printed by ``pipeline.models.codegen`` from the Lagrangian; cached by
the model), for N >= 3 an ``ldl_solve``
(symmetric LDL^T of the mass matrix, per lane, in place) and the block kernel
``_integrate`` with the model's sizes as compile-time constants (N_DOF, DIM = 2N,
the number of per-run constants, the row of every field of the block work array).
The Runge-Kutta stages are printed from the tableau data
(``pipeline.engines.tableau``): a stage sums only its non-zero a_ij, and the final
update groups equal weights b_i (``weight_groups``: RK4's (k0 + k3) dt/6 +
(k1 + k2) dt/3). Nothing in this file knows the physics or the number of degrees
of freedom; ``pipeline.engines.numba_engine`` loads the module through
``pipeline.models.codecache`` (cached on disk, numba's machine-code cache beside it).

The kernel (see ``numba_engine`` for the design): trajectories in blocks of
``BLOCK`` lanes, each block's state, constants, stage slopes and observer
accumulators in one (FIELDS, BLOCK) array; one loop over the lanes per stage and
one for the update, escape test and observers, with selects instead of branches
so that LLVM vectorises them across lanes. (A variant, off: ``FUSED_STAGES_MAX``,
the stages in one lane loop with the stage loop inside it, rate typed and lowered
once and unrolled by LLVM, 15-20 % less compile time and as fast only while LLVM
unrolls it.) For large N
(``SINGLE_SITE_MIN``) the stages share one lane loop calling rate once, which cuts
the compile time about fourfold (rate is inlined once instead of once per stage).

What the update loop does per lane and step (the common case, ``DEFER_RARE``): the
new state, one compare for "still running" (an escaped lane's STOP is lowered to
its escape step), the escape test on the new state only, the turn and upward
crossing tests, a mark for ``_rare_update`` (a bit, ``RARE_BITS``), the masked state
stores and the window's running maximum of the new state only; the tail maxima of
each coordinate in a loop of their own, only in the steps where some lane of the
block may be in its tail (``TAIL_APART``). Everything else happens off that loop,
when it is due: window and tail starts (``_enter_windows``, called at the next
such step of any lane: a window starts holding the state it starts from, the tail
maxima are set to it), the count of lanes still stepping
(``_census``, only when some lane reaches its STOP, escapes or decays), and the
rare lane-steps (``_rare_update``).
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numba

from pipeline.engines import dense, windows
from pipeline.engines.numpy_engine import weight_groups
from pipeline.engines.tableau import RK4, ButcherTableau
from pipeline.models.codegen import MASS_PIVOT_FLOOR

#: numba fastmath flags of the kernel: fused multiply-adds, reassociation,
#: reciprocals and approximate functions, but never 'nnan'/'ninf' (the escape test
#: must see NaN and inf).
FASTMATH = frozenset({"contract", "arcp", "reassoc", "nsz", "afn"})
#: Up to this N the LDL^T solve is printed as straight-line code (every loop
#: unrolled, values in registers); above it, loops (the straight code grows as N^3).
#: Measured: unrolled is 1.6x (N = 10) and 2x (N = 20) faster than the loops, for
#: +15 % compile time.
LDL_UNROLL_MAX = 24
#: From this N on, the stages share one lane loop with one (inlined) rate call, with
#: the stage's rows looked up at run time, instead of one loop and one copy of rate
#: per stage. That loop is not vectorised (N = 5: 3.5x slower), but from N ~ 10 the
#: per-stage loops gain nothing (N = 10: 1.0 vs 1.1 M trajectory-steps/s) and
#: compile about twice as long.
SINGLE_SITE_MIN = 9
#: Up to this N the stages of a step run in one lane loop, the stage loop inside it
#: (``stage_source(fused=True)``): numba types and lowers rate once instead of once
#: per stage, and LLVM, unrolling the four stages, gets the per-stage loops' constant
#: rows back. Measured on the two-bar kernel: the same observations bit for bit,
#: compile time 5.2-5.3 -> 4.1-4.2 s CPU, throughput 1.05-1.06x the per-stage loops
#: (paired rounds in one process). Not for chains: at N = 3 and 5 the fused lane loop
#: (with the LDL^T solve) is not vectorised, 0.20x and 0.30x the per-stage loops
#: (compile 9.3 -> 6.1 s, 16.7 -> 9.0 s). None: per-stage loops for every N.
#: Off (None): the gain depends on LLVM fully unrolling the stage loop, which it does
#: only while the inlined rate stays under its unrolling threshold: one more per-run
#: constant read in the two-bar rate (a pivot floor) made the same kernel 0.18x the
#: per-stage loops (35 vs 190 M trajectory-steps/s), the two-bar chain 0.21x
#: (25 vs 120). A model's size must not decide between 1x and 0.2x silently.
FUSED_STAGES_MAX: int | None = None
#: Where the tests and the bench switch the fused loop on.
FUSED_STAGES_TRIAL = 2
#: The update of a lane in a step where some velocity reverses, q1 crosses zero
#: upwards or the lane escapes (about 1 step in 250 per lane on the workload) is
#: deferred to a scalar, not inlined function (``_rare_update``); the SIMD loop of
#: every other lane then has neither the dense output's divisions nor the turn,
#: crossing and escape-time bookkeeping (measured in the README, Performance).
#: Off: every lane takes the full update.
DEFER_RARE = True
#: With ``DEFER_RARE``, the tail maxima are taken in a lane loop of their own, run only
#: in the steps from the first tail start among the block's runs on (the last
#: tail_fraction of a run): before its tail a lane's maxima are overwritten at the
#: tail's first step anyway, so the common update loop carries no tail maxima
#: (two loads, maxima and stores per lane-step for N = 2). Off: every step takes them.
TAIL_APART = True
#: With ``DEFER_RARE``, the update loop marks the lanes it leaves to ``_rare_update``
#: as the bits of one integer per step (blocks of at most 64 lanes), and the rare
#: loop visits only the marked lanes, lowest first, by their trailing-zero counts;
#: off (or larger blocks): a RARE row written for every lane every step and a scan
#: of every lane's row in the steps with a mark (about one block-step in four on the
#: bench's workload). Measured (README, Performance): 1.03x, the same observations
#: bit for bit.
RARE_BITS = True
#: With ``DEFER_RARE``, the common update tests "inside" as one compare per |q_i|
#: against the radius and the finiteness on the sum of the velocities only (the q_i
#: are bounded by then), and writes the turn and crossing tests as the negated
#: ``calm`` chain, from which both the advance and the mark follow: the update loop
#: 67 -> 61 instructions per 8 lanes (N = 2), 1.02x (README, Performance); the same
#: lanes are marked, so the same observations bit for bit. Off: the previous tests
#: (``peak <= radius`` and the sum of the whole state, the ``special`` select).
CALM_CHAIN = True
#: Lanes once fewer than this fraction of the active ones would still step, the
#: finished ones are moved behind the rest (compaction), unless only a few are left.
REPACK_FRACTION = 0.5
REPACK_MIN_LANES = 16


#: Byte alignment of the arrays compiled code allocates (the kernels' block work
#: arrays): one cache line. numba's own is 32 bytes
#: (``BaseContext.get_preferred_array_alignment``); with 64-byte AVX-512 vectors a
#: work array at an odd multiple of 32 splits every vector load and store across two
#: cache lines, and where the allocator put it decided a whole process's speed:
#: the same cached two-bar kernel ran at 122-151 M trajectory-steps/s in some
#: processes and 188-194 M in others (the bare reference 166-171 vs 230-240); at 64,
#: five of five processes ran at 189-197 M (bare 230-241). Applied process-wide by
#: ``numba_engine`` at import (part of the generator's digest: changing it renames
#: the cached kernels).
ARRAY_ALIGNMENT = 64


#: What the kernel imports for ``RARE_BITS``: LLVM's count of trailing zeros (numba
#: has no public name for it).
_TRAILING_ZEROS = "numba.cpython.unsafe.numbers", "trailing_zeros"


@functools.cache
def _trailing_zeros_available() -> bool:
    """Whether this numba has the trailing-zero intrinsic ``RARE_BITS`` uses."""
    import importlib

    try:
        return hasattr(importlib.import_module(_TRAILING_ZEROS[0]), _TRAILING_ZEROS[1])
    except ImportError:
        return False


def _trailing_zeros_import() -> str:
    """The kernel module's import line of the trailing-zero count, as ``_trailing_zeros``."""
    return f"from {_TRAILING_ZEROS[0]} import {_TRAILING_ZEROS[1]} as _trailing_zeros\n"


def rare_bits(n_dof: int) -> bool:
    """Whether the kernel of N degrees of freedom marks its rare lanes as bits
    (``RARE_BITS``: deferred rare updates, blocks of at most 64 lanes, the intrinsic
    available)."""
    return DEFER_RARE and RARE_BITS and block_size(n_dof) <= 64 and _trailing_zeros_available()


def block_size(n_dof: int) -> int:
    """Trajectories per block: the work array should stay near the L1/L2 caches (for
    N = 2, 57 rows x 64 lanes x 8 bytes = 29 KiB of this machine's 48 KiB L1d; 128
    lanes, 58 KiB, did not fit and measured slower, README Performance)."""
    if n_dof <= 3:
        return 64
    if n_dof <= 10:
        return 64
    return 32


@functools.cache
def _sources_digest() -> str:
    """Digest of this file and of the window arithmetic and dense output the kernels
    call (read once)."""
    h = hashlib.sha256()
    for path in (__file__, windows.__file__, dense.__file__):
        h.update(Path(path).read_bytes())
    return h.hexdigest()


def generator_digest(tableau: ButcherTableau = RK4) -> str:
    """Digest of what a kernel is made from besides the model: this generator and its
    settings (as they are now, so that a patched setting makes another kernel), the
    window arithmetic it calls, the tableau and numba's version."""
    settings = (
        sorted(FASTMATH), LDL_UNROLL_MAX, SINGLE_SITE_MIN, FUSED_STAGES_MAX, REPACK_FRACTION, REPACK_MIN_LANES,
        DEFER_RARE, TAIL_APART, RARE_BITS, CALM_CHAIN,
    )  # fmt: skip
    blocks = [block_size(n) for n in range(1, 65)]
    parts = [_sources_digest(), repr(tableau), numba.__version__, repr((settings, blocks))]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]


class Layout:
    """Rows of the block work array for N degrees of freedom, n_k constants and an
    s-stage tableau."""

    SCALARS = (
        "DT", "N_STEPS", "T_END", "TAIL_FIRST", "SETTLE_FIRST", "ESCAPE", "COUNT", "FIRST_TIME", "LAST_TIME",
        "CURRENT", "WINDOW", "BOUNDARY", "ORIGIN", "STOPPED", "FLOOR", "HOLD", "QUIET", "DECAY", "STOP", "TURNS",
        "RARE",
    )  # fmt: skip

    def __init__(self, n_dof: int, n_constants: int, tableau: ButcherTableau):
        self.n = n_dof
        self.dim = 2 * n_dof
        self.rows: dict[str, int] = {"STATE": 0}
        row = self.dim
        self.rows["KON"] = row
        row += n_constants
        for name in self.SCALARS:
            self.rows[name] = row
            row += 1
        self.rows["AMP"] = row
        row += n_dof
        # Stage i >= 1 with non-zero a_ij: its state (q rows, then v rows: the rows
        # rate reads; its v rows are also k_i's slope of q). Every stage: the
        # accelerations (k_i's slope of v).
        self.stage_state: list[int | None] = []
        self.accel: list[int] = []
        for i, a_row in enumerate(tableau.a):
            if i and any(a_row):
                self.stage_state.append(row)
                row += self.dim
            else:
                self.stage_state.append(None)  # the stage is the state itself
        for _ in tableau.a:
            self.accel.append(row)
            row += n_dof
        self.fields = row

    def slope_q(self, j: int, r: int) -> str:
        """Row of k_j's slope of q_r (the stage's velocity)."""
        base = self.stage_state[j]
        return f"{(0 if base is None else base) + self.n + r}"

    def slope_v(self, j: int, r: int) -> str:
        return f"{self.accel[j] + r}"


class StepLayout(Layout):
    """Rows of a kernel that only steps (the shooting's flow, the bench's bare
    reference): state, constants, DT, stages."""

    SCALARS = ("DT",)


def _maximum_chain(terms: list[str]) -> str:
    """max of the terms (NaN if any is) by nested _maximum calls."""
    expr = terms[0]
    for term in terms[1:]:
        expr = f"_maximum({expr}, {term})"
    return expr


def ldl_source(n: int) -> str:
    """``ldl_solve(scratch, n, floor)``: M a = F for the symmetric M whose upper triangle is in
    scratch[:, :n], F in scratch[:, n]; the solution replaces F. LDL^T without
    pivoting (M is positive definite): elimination on the upper triangle with the
    forward substitution fused, then back substitution, n^3/6 multiply-adds. A pivot
    k at or below both floor[k] (a tuple: the model's per-run floors, MASS_PIVOT_FLOOR
    x the pivots of M0; NaN for an M0 that is not positive definite) and
    MASS_PIVOT_FLOOR x its diagonal entry makes the solution NaN."""
    if n <= LDL_UNROLL_MAX:
        lines = ["@numba.njit(inline='always')", "def ldl_solve(scratch, n, floor):"]
        for i in range(n):
            for j in range(i, n):
                lines.append(f"    s{i}_{j} = scratch[{i}, {j}]")
            lines.append(f"    f{i} = scratch[{i}, {n}]")
        for k in range(n):
            # a pivot at or below the floor (M singular or indefinite): NaN, an escape
            relative = f"s{k}_{k} > {MASS_PIVOT_FLOOR!r} * scratch[{k}, {k}]"
            valid = f"(s{k}_{k} > floor[{k}]) | ((floor[{k}] > 0.0) & ({relative}))"
            lines.append(f"    r{k} = 1.0 / s{k}_{k} if {valid} else math.nan")
            for i in range(k + 1, n):
                lines.append(f"    t = s{k}_{i} * r{k}")
                for j in range(i, n):
                    lines.append(f"    s{i}_{j} = s{i}_{j} - t * s{k}_{j}")
                lines.append(f"    f{i} = f{i} - t * f{k}")
        for i in reversed(range(n)):
            terms = "".join(f" - s{i}_{j} * x{j}" for j in range(i + 1, n))
            lines.append(f"    x{i} = (f{i}{terms}) * r{i}")
            lines.append(f"    scratch[{i}, {n}] = x{i}")
        lines.append("    return None")
        return "\n".join(lines) + "\n"
    return f"""@numba.njit(inline='always')
def ldl_solve(scratch, n, floor):
    diagonal = np.empty({n})
    for k in range({n}):
        diagonal[k] = scratch[k, k]
    for k in range({n}):
        pivot = scratch[k, k]
        valid = (pivot > floor[k]) | ((floor[k] > 0.0) & (pivot > {MASS_PIVOT_FLOOR!r} * diagonal[k]))
        r = 1.0 / pivot if valid else math.nan
        scratch[k, k] = r
        for i in range(k + 1, {n}):
            t = scratch[k, i] * r
            for j in range(i, {n}):
                scratch[i, j] -= t * scratch[k, j]
            scratch[i, {n}] -= t * scratch[k, {n}]
    for i in range({n} - 1, -1, -1):
        x = scratch[i, {n}]
        for j in range(i + 1, {n}):
            x -= scratch[i, j] * scratch[j, {n}]
        scratch[i, {n}] = x * scratch[i, i]
    return None
"""


def _stage_state_lines(layout: Layout, tableau: ButcherTableau, i: int, indent: str) -> list[str]:
    """Body lines (for one lane) of stage i's state y + sum_j (a_ij dt) k_j, non-zero
    a_ij only, in j order; none when the stage is the state itself."""
    n, rows = layout.n, layout.rows
    terms = [(j, a) for j, a in enumerate(tableau.a[i]) if a]
    src = layout.stage_state[i]
    if not terms:
        return []
    out = [f"{indent}h = w[{rows['DT']}, lane]"]
    for j, a in terms:
        out.append(f"{indent}f{j} = {a!r} * h")
    for r in range(layout.dim):
        if r < n:
            slopes = [f"f{j} * w[{layout.slope_q(j, r)}, lane]" for j, _ in terms]
        else:
            slopes = [f"f{j} * w[{layout.slope_v(j, r - n)}, lane]" for j, _ in terms]
        out.append(f"{indent}w[{src + r}, lane] = w[{r}, lane] + {' + '.join(slopes)}")
    return out


def stage_source(
    layout: Layout, tableau: ButcherTableau, scratch: str, single_site: bool, fused: bool = False
) -> list[str]:
    """The stages of one step. Either one lane loop per stage (its state, then rate
    into its acceleration rows: rate inlined once per stage, every offset a constant);
    or, with ``fused``, one lane loop over the stages of the lane (its rows looked up
    from the stage tables by the stage number: rate inlined once; LLVM unrolls the
    short stage loop, so the offsets are constants again and the lane loop is SIMD;
    ``FUSED_STAGES``); or, with ``single_site``, a loop over the stages whose lane
    loop calls rate once with the stage's rows looked up (a quarter of the code to
    compile, for the large N where the solve's loops keep the lane loop scalar anyway)."""
    kon = layout.rows["KON"]
    sources = [0 if base is None else base for base in layout.stage_state]
    if fused and not single_site:
        out = ["            for lane in range(active):", "                for stage in range(STAGES):"]
        first = True
        for i in range(tableau.stages):
            body = _stage_state_lines(layout, tableau, i, " " * 24)
            if body:
                out.append(f"                    {'if' if first else 'elif'} stage == {i}:")
                out += body
                first = False
        rows = f"STAGE_SOURCE[stage], STAGE_ACCELERATION[stage], {kon}"
        out.append(f"                    rate(w, lane, {rows}, {scratch})")
        return out
    if not single_site:
        out = []
        for i in range(tableau.stages):
            out.append("            for lane in range(active):")
            out += _stage_state_lines(layout, tableau, i, " " * 16)
            out.append(f"                rate(w, lane, {sources[i]}, {layout.accel[i]}, {kon}, {scratch})")
        return out
    out = ["            for stage in range(STAGES):"]
    first = True
    for i in range(tableau.stages):
        body = _stage_state_lines(layout, tableau, i, " " * 24)
        if body:
            out.append(f"                {'if' if first else 'elif'} stage == {i}:")
            out.append("                    for lane in range(active):")
            out += body
            first = False
    out.append("                src = STAGE_SOURCE[stage]")
    out.append("                dst = STAGE_ACCELERATION[stage]")
    out.append("                for lane in range(active):")
    out.append(f"                    rate(w, lane, src, dst, {kon}, {scratch})")
    return out


def weighted_update_lines(layout: Layout, tableau: ButcherTableau, indent: str) -> list[str]:
    """Body lines (for one lane) of the new state n0 .. n{2N-1} = y + h sum_i b_i k_i,
    equal weights grouped (``weight_groups``); h is read from the lane's DT row."""
    n = layout.n
    out = [f"{indent}h = w[{layout.rows['DT']}, lane]"]
    groups = weight_groups(tableau.b)
    for g, (b, _) in enumerate(groups):
        out.append(f"{indent}g{g} = {b!r} * h")
    for r in range(layout.dim):
        parts = []
        for g, (_, members) in enumerate(groups):
            slope = [f"w[{layout.slope_q(j, r) if r < n else layout.slope_v(j, r - n)}, lane]" for j in members]
            total = slope[0] if len(slope) == 1 else "(" + " + ".join(slope) + ")"
            parts.append(f"{total} * g{g}")
        out.append(f"{indent}n{r} = w[{r}, lane] + ({' + '.join(parts)})")
    return out


def _update_lines(layout: Layout, tableau: ButcherTableau) -> list[str]:
    """The lane loop after the stages: the new state from the grouped weights, the
    escape test (freeze), and the observers on the (possibly frozen) state, for
    every lane (``DEFER_RARE`` off), or the common case for every lane and the rare
    one deferred to ``_rare_update`` (see ``DEFER_RARE``). Either way ``escaped``
    counts the lanes that escaped in this step (their STOP is lowered to it)."""
    if not DEFER_RARE:
        return [
            "            escaped = 0  # lanes that escaped in this step",
            "            for lane in range(active):",
            *_full_update_body(layout, tableau, " " * 16),
        ]
    rows = layout.rows
    out = [
        "            escaped = 0  # lanes that escaped in this step",
        "            rare = 0  # lanes whose update is deferred to _rare_update (RARE_BITS: a bit each)",
        "            for lane in range(active):",
        *_common_update_body(layout, tableau, " " * 16),
        *(_tail_lines(layout) if TAIL_APART else []),
    ]
    if rare_bits(layout.n):
        return out + [
            "            marks = rare",
            "            while marks:  # the marked lanes, lowest first",
            "                lane = _trailing_zeros(marks)",
            "                marks &= marks - 1",
            "                escaped += _rare_update(w, lane, t_step, radius)",
        ]
    return out + [
        "            if rare:",
        "                for lane in range(active):",
        f"                    if w[{rows['RARE']}, lane] != 0.0:",
        "                        escaped += _rare_update(w, lane, t_step, radius)",
    ]


def _common_update_body(layout: Layout, tableau: ButcherTableau, indent: str) -> list[str]:
    """One lane's update in the common case: the lane is running, its new state stays
    inside the radius with finite velocities, no velocity reverses and q1 does not
    cross zero upwards within the step. Then the cubic Hermite peak of every
    coordinate is the larger end value (``dense.hermite_peak`` with s = 0, exactly),
    the turn counter, the zero-crossing observer and the escape time do not change,
    and none of their divisions is needed. Only the new state's values are tested and
    added to the maxima: the old state was tested in the previous step (a start
    outside the radius escapes at step 1 without stepping: set so when the block is
    loaded), and its values are already in the window's maximum (a window
    starts with the state it starts from, ``_enter_windows``) and in the tail maxima
    (set to the state at the tail's first step). A running lane where anything else
    happens (rare: a turn, a crossing, an escape) is marked (its bit of ``rare``, or
    its RARE row: ``RARE_BITS``) and left as it was, for ``_rare_update``; a lane that
    does not run (escaped, finished or decayed) is left as it is, and its maxima too
    (they already hold its frozen state)."""
    n, dim, r_ = layout.n, layout.dim, layout.rows
    out = weighted_update_lines(layout, tableau, indent)
    for r in range(dim):
        out.append(f"o{r} = w[{r}, lane]")
    for r in range(n):
        out.append(f"an{r} = abs(n{r})")
    # The window maximum's peak: for finite values max(|q_i|) is exact.
    peak = "an0"
    for r in range(1, n):
        peak = f"max({peak}, an{r})"
    # A velocity that reverses: some product v_old v_new < 0, i.e. their minimum < 0.
    products = [f"o{n + r} * n{n + r}" for r in range(n)]
    turned = products[0]
    for product in products[1:]:
        turned = f"min({turned}, {product})"
    # Inside: every |q_i| at most the radius (False for NaN, so the q_i are finite) and
    # the sum of the velocities finite (non-finite if any is, or, harmlessly, if it
    # overflows: the lane takes the full update). ``calm`` (inside, no turn, no upward
    # crossing) is tested as one chain of compares, and ``advance`` and the mark are
    # ``running`` and ``calm`` and not ``calm``: one STOP compare, no select of the
    # marks (CALM_CHAIN).
    if CALM_CHAIN:
        bounds = " & ".join(f"(an{r} <= radius)" for r in range(n))
        velocities = " + ".join(f"n{r}" for r in range(n, dim))
        inside = f"{bounds} & (abs({velocities}) < np.inf)"
        tests = [
            f"inside = {inside}",
            f"calm = inside & (not ({turned} < 0.0)) & (not ((o0 < 0.0) & (n0 >= 0.0)))",
            "advance = running & calm",
        ]
        special = "running & (not calm)"
    else:
        tests = [
            f"inside = (peak <= radius) & (abs({' + '.join(f'n{r}' for r in range(dim))}) < np.inf)",
            f"special = running & ((not inside) | ({turned} < 0.0) | ((o0 < 0.0) & (n0 >= 0.0)))",
        ]
        special = "special"
    out += [
        f"running = t_step <= w[{r_['STOP']}, lane]",
        f"peak = {peak}",
        *tests,
        *(
            [f"rare |= (1 << lane) if {special} else 0"]
            if rare_bits(n)
            else [
                f"marked = {special}",
                "rare += 1 if marked else 0",
                f"w[{r_['RARE']}, lane] = 1.0 if marked else 0.0",
            ]
        ),
        *([] if CALM_CHAIN else ["advance = running & (not special)"]),
    ]
    for r in range(dim):
        out.append(f"w[{r}, lane] = n{r} if advance else o{r}")
    # An advancing lane's values are finite (tested above): a plain max is exact there;
    # other lanes add 0.0, which changes no maximum (they are >= 0, or NaN: the select
    # keeps the old value when the comparison fails).
    out += [
        "peak = peak if advance else 0.0",
        f"current = w[{r_['CURRENT']}, lane]",
        f"w[{r_['CURRENT']}, lane] = peak if peak > current else current",
    ]
    if not TAIL_APART:
        for r in range(n):
            amp = r_["AMP"] + r
            out.append(f"x{r} = an{r} if advance else 0.0")
            out.append(f"m{r} = w[{amp}, lane]")
            out.append(f"w[{amp}, lane] = x{r} if x{r} > m{r} else m{r}")
    return [line if line.startswith(indent) else indent + line for line in out]


def _tail_lines(layout: Layout) -> list[str]:
    """The tail maxima of the lanes the common update advanced (``TAIL_APART``), in
    the steps from ``tail_from`` on: a lane advanced if it runs (its STOP, which the
    common update does not change) and was not marked RARE; its state rows hold the
    new state then (marked: its bit of ``rare`` or its RARE row, ``RARE_BITS``). The
    values are those the common update would have taken."""
    n, r_ = layout.n, layout.rows
    unmarked = "((rare >> lane) & 1) == 0" if rare_bits(n) else f"w[{r_['RARE']}, lane] == 0.0"
    out = [
        "            if t_step >= tail_from:  # some lane may be in its tail",
        "                for lane in range(active):",
        f"                    advance = (t_step <= w[{r_['STOP']}, lane]) & ({unmarked})",
    ]
    for r in range(n):
        amp = r_["AMP"] + r
        out.append(f"                    x{r} = abs(w[{r}, lane]) if advance else 0.0")
        out.append(f"                    m{r} = w[{amp}, lane]")
        out.append(f"                    w[{amp}, lane] = x{r} if x{r} > m{r} else m{r}")
    return out


def rare_update_source(layout: Layout, tableau: ButcherTableau) -> str:
    """``_rare_update(w, lane, t_step, radius)``: the full update of one lane (dense
    output, turns, zero crossing), not inlined, so that the SIMD loop of the common
    case carries none of its code; returns 1 if the lane escaped in this step."""
    lines = [
        "@numba.njit(inline='never', error_model='numpy', fastmath=FASTMATH)",
        "def _rare_update(w, lane, t_step, radius):",
        "    escaped = 0",
        *_full_update_body(layout, tableau, " " * 4),
        "    return escaped",
    ]
    return "\n".join(lines) + "\n"


def _full_update_body(layout: Layout, tableau: ButcherTableau, indent: str) -> list[str]:
    """One lane's update: new state, escape test with the dense output's peaks, the
    freeze (an escaping lane's STOP becomes this step; adds 1 to ``escaped``), and
    every observer. The tail maxima take every step (before the tail they are
    overwritten at its first step, ``_enter_windows``)."""
    n, dim, rows = layout.n, layout.dim, layout.rows
    r_ = rows
    out = [*weighted_update_lines(layout, tableau, " " * 16)]
    out += [
        f"                stop = w[{r_['STOP']}, lane]",
        "                running = t_step <= stop  # an escaped lane's STOP is its escape step",
        "                # max_i |q_i| <= radius is False for NaN; the sum of the velocities",
        "                # is non-finite if any is.",
        "                # The largest |q_i| within the step (cubic Hermite dense output).",
    ]
    for r in range(n):
        out.append(f"                p{r} = hermite_peak(w[{r}, lane], n{r}, w[{n + r}, lane], n{n + r}, h)")
    out += [
        f"                inside = {_maximum_chain([f'p{r}' for r in range(n)])} <= radius",
        f"                vsum = {' + '.join(f'n{r}' for r in range(n, dim))}",
        "                keep = running & inside & (abs(vsum) < np.inf)",
        "                leaving = running & (not keep)",
        f"                w[{r_['ESCAPE']}, lane] = h * t_step if leaving else w[{r_['ESCAPE']}, lane]",
        f"                w[{r_['STOP']}, lane] = t_step if leaving else stop",
        "                escaped += 1 if leaving else 0",
        "                previous = w[0, lane]",
        "                # A step in which some velocity reversed (a frozen lane turns no more).",
        f"                turned = {' | '.join(f'(w[{n + r}, lane] * n{n + r} < 0.0)' for r in range(n))}",
        f"                w[{r_['TURNS']}, lane] += 1.0 if keep & turned else 0.0",
    ]
    for r in range(dim):
        out.append(f"                x{r} = n{r} if keep else w[{r}, lane]")
        out.append(f"                w[{r}, lane] = x{r}")
    out.append("                # Observers see the (possibly frozen) state, as in the numpy engine.")
    for r in range(n):
        out.append(f"                a{r} = p{r} if keep else abs(x{r})")
    out.append(
        f"                w[{r_['CURRENT']}, lane] = _maximum(w[{r_['CURRENT']}, lane], "
        f"{_maximum_chain([f'a{r}' for r in range(n)])})"
    )
    for r in range(n):
        amp = r_["AMP"] + r
        out.append(f"                w[{amp}, lane] = _maximum(w[{amp}, lane], a{r})")
    out += [
        "                # Upward zero crossing of q1, its time interpolated linearly within",
        "                # the step (computed for every lane, kept where it happened).",
        f"                crossed = (t_step >= w[{r_['SETTLE_FIRST']}, lane]) & (previous < 0.0) & (x0 >= 0.0)",
        "                fraction = previous / (previous - x0)",
        f"                when = min(h * t_step, w[{r_['T_END']}, lane]) - h * (1.0 - fraction)",
        f"                count = w[{r_['COUNT']}, lane]",
        f"                first_time = w[{r_['FIRST_TIME']}, lane]",
        f"                last_time = w[{r_['LAST_TIME']}, lane]",
        f"                w[{r_['FIRST_TIME']}, lane] = when if crossed & (count == 0.0) else first_time",
        f"                w[{r_['LAST_TIME']}, lane] = when if crossed else last_time",
        f"                w[{r_['COUNT']}, lane] = count + 1.0 if crossed else count",
    ]
    return [indent + line[16:] for line in out]


_HEADER = """N_DOF = {n}
DIM = {dim}
N_CONSTANTS = {n_constants}
N_PARAMETERS = {n_parameters}
BLOCK = {block}
FIELDS = {fields}
STAGES = {stages}
STAGE_SOURCE = {stage_source!r}
STAGE_ACCELERATION = {stage_acceleration!r}
{row_constants}

# ---- the model's lane code (pipeline.models.codegen.numba_rate) ----
{model_source}
# ---- end of the model's lane code ----

{ldl}"""


@dataclass(frozen=True)
class KernelHeader:
    """What every generated kernel of a model shares (the engine's integrator, the
    shooting's flow, the bench's bare reference): ``text`` is the module's constants
    (sizes, the stage tables, the row of every field of ``layout``), the model's lane
    code (``model.numba_source()``) and for N >= 3 the LDL^T solve; ``stages`` the
    stage loops of one step (``stage_source``, the names they use are in ``text``),
    ``scratch_shape`` the shape of the solve's per-block scratch array (a kernel
    allocates ``scratch = np.empty((scratch_shape))``)."""

    layout: Layout
    text: str
    stages: str
    scratch_shape: str


def kernel_header(model, layout_class: type[Layout] = Layout, tableau: ButcherTableau = RK4) -> KernelHeader:
    """The shared part of the kernels of ``model`` with rows ``layout_class`` (see
    ``KernelHeader``): one printer, so that a change of the stage generator's names
    is followed in one place."""
    model_source, n_constants = model.numba_source()
    n = model.n_dof
    layout = layout_class(n, n_constants, tableau)
    if n >= 3:
        scratch_shape, scratch_arg = f"{n}, {n + 1}, BLOCK", "scratch[:, :, lane]"
        ldl = ldl_source(n)
    else:
        scratch_shape, scratch_arg = "1, 1, 1", "scratch[:, :, 0]"
        ldl = ""
    text = _HEADER.format(
        n=n,
        dim=layout.dim,
        n_constants=n_constants,
        n_parameters=len(model.parameter_names),
        block=block_size(n),
        fields=layout.fields,
        stages=tableau.stages,
        stage_source=tuple(0 if b is None else b for b in layout.stage_state),
        stage_acceleration=tuple(layout.accel),
        row_constants="\n".join(f"{name} = {row}" for name, row in layout.rows.items()),
        model_source=model_source,
        ldl=ldl,
    )
    fused = FUSED_STAGES_MAX is not None and n <= FUSED_STAGES_MAX
    stages = stage_source(layout, tableau, scratch_arg, n >= SINGLE_SITE_MIN, fused)
    return KernelHeader(layout, text, "\n".join(stages), scratch_shape)


def step_update_lines(layout: Layout, tableau: ButcherTableau) -> list[str]:
    """The body (for one lane, 16 spaces in) of a plain update: the new state from
    the weights (``weighted_update_lines``) stored over the old one, nothing tested."""
    update = weighted_update_lines(layout, tableau, " " * 16)
    return update + [f"                w[{r}, lane] = n{r}" for r in range(layout.dim)]


def fastmath_flags(enabled: bool = True) -> str:
    """The njit ``fastmath`` argument as printed: the engine's flags (``FASTMATH``),
    or False (numba's strict IEEE arithmetic)."""
    flags = sorted(FASTMATH) if enabled else []
    return "{" + ", ".join(repr(flag) for flag in flags) + "}" if flags else "False"


_TEMPLATE = '''"""Compiled engine kernel of model {key}, generated by pipeline.engines.numba_codegen: do not edit."""
import math

import numba
import numpy as np

from pipeline.engines import dense as _dense
from pipeline.engines import windows as _windows
{imports}
{header}
REPACK_FRACTION = {repack_fraction!r}
REPACK_MIN_LANES = {repack_min}
MODEL_KEY = {key!r}
FASTMATH = {fastmath}

# The window arithmetic the numpy observers use, compiled as it is (scalar code).
# (Helpers stay inline="always": as functions of their own each costs numba about
# 0.1-0.2 s of fixed compile overhead, more than typing their bodies at each site.)
window_of = numba.njit(inline="always")(_windows.window_of)
next_boundary = numba.njit(inline="always")(_windows.next_boundary)
# The dense output of a step, compiled as it is (the numpy engine runs it on arrays).
hermite_peak = numba.njit(inline="always", error_model="numpy")(_dense.hermite_peak)


@numba.njit(inline="always")
def _maximum(a, b):
    """np.maximum for two floats: the larger one, NaN if either is NaN."""
    return a if (a >= b or a != a) else b


{rare_update}

@numba.njit(inline="always")
def _repack(w, active, t_step):
    """Move the lanes among the first ``active`` that will not step again (escaped,
    finished or decayed by step ``t_step``: STOP at most t_step) behind those that will (which keep
    their order); each done lane remembers ``t_step`` as its stopping step. Returns
    the new number of active lanes."""
    keep = 0
    for lane in range(active):
        if w[STOP, lane] > t_step:
            if lane != keep:
                for field in range(FIELDS):
                    w[field, keep], w[field, lane] = w[field, lane], w[field, keep]
            keep += 1
        else:
            w[STOPPED, lane] = t_step
    return keep


@numba.njit(inline="always")
def _lane_event(w, lane, t_step):
    """The next step after ``t_step`` at which the lane enters a window or its tail."""
    tail = w[TAIL_FIRST, lane]
    return min(w[BOUNDARY, lane], tail) if tail > t_step else w[BOUNDARY, lane]


@numba.njit(inline="always")
def _next_event(w, active, t_step):
    """The next step after ``t_step`` at which some active lane enters a window or its tail."""
    next_event = np.inf
    for lane in range(active):
        next_event = min(next_event, _lane_event(w, lane, t_step))
    return next_event


@numba.njit(inline="always")
def _peak_now(w, lane):
    """max_i |q_i| of the lane's state (NaN if any is)."""
    peak = abs(w[0, lane])
    for r in range(1, N_DOF):
        peak = _maximum(peak, abs(w[r, lane]))
    return peak


@numba.njit(inline="never")
def _enter_windows(w, active, step, start, position, envelope_out, n_windows, decay_ratio):
    """Lanes entering a new envelope window at ``step`` store the finished one (rare:
    n_windows times per run; a function of its own, not inlined, keeps the step loop
    free of its code), start the new one with the state they start the step from (the
    update then adds only the new state), and, with decay on, stop if their last HOLD
    complete windows stayed at or below the floor (they take this step, then stop).
    Lanes whose tail starts at ``step`` set their tail maxima to that state likewise.
    Returns the next step at which some lane enters a window or its tail."""
    t_step = float(step)
    next_event = np.inf
    # The lanes of a block mostly have one length (sorted by it): the window
    # arithmetic (two integer divisions) is done once per length met in a row.
    known_steps = -1
    window = 0
    boundary = 0
    for lane in range(active):
        if w[BOUNDARY, lane] == t_step:
            steps = int(w[N_STEPS, lane])
            if steps != known_steps:
                known_steps = steps
                window = window_of(step, steps, n_windows)
                boundary = next_boundary(window, steps, n_windows)
            envelope_out[int(w[WINDOW, lane]), position[start + int(w[ORIGIN, lane])]] = w[CURRENT, lane]
            if decay_ratio > 0.0:
                quiet = w[QUIET, lane] + 1.0 if w[CURRENT, lane] <= w[FLOOR, lane] else 0.0
                w[QUIET, lane] = quiet
                if quiet >= w[HOLD, lane] and t_step < w[STOP, lane]:
                    w[DECAY, lane] = w[DT, lane] * t_step
                    w[STOP, lane] = t_step
            w[WINDOW, lane] = window
            w[CURRENT, lane] = _peak_now(w, lane)
            w[BOUNDARY, lane] = boundary
        if w[TAIL_FIRST, lane] == t_step:
            for r in range(N_DOF):
                w[AMP + r, lane] = abs(w[r, lane])
        next_event = min(next_event, _lane_event(w, lane, t_step))
    return next_event


@numba.njit(inline="never")
def _census(w, active, t_step):
    """The number of lanes that will step after step ``t_step`` (STOP above it) and the
    lowest STOP among them (inf if none): until then, that number does not change
    unless a lane escapes or decays."""
    alive = 0
    next_stop = np.inf
    for lane in range(active):
        stop = w[STOP, lane]
        if stop > t_step:
            alive += 1
            next_stop = min(next_stop, stop)
    return alive, next_stop


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={fastmath})
def _integrate(
    y0, prm, dt, n_steps, tail_first, settle_first, position, decay_windows, radius, decay_ratio,
    n_windows, last_step, block_from, block_to,
    y_out, escape_out, envelope_out, amplitude_out, count_out, first_out, last_out, decay_out, turns_out,
):
    """Integrate and observe blocks block_from .. block_to - 1 of the batch ``y0``
    (DIM, n) (inputs sorted by run length; input g goes to output position[g])."""
    n = y0.shape[1]
    w = np.empty((FIELDS, BLOCK))
    scratch = np.empty(({scratch_shape}))
    for block in range(block_from, block_to):
        start = block * BLOCK
        width = min(BLOCK, n - start)
        block_last = 0
        tail_from = np.inf  # the first step of a tail among the block's runs
        for lane in range(BLOCK):
            g = start + lane if lane < width else start
            steps = n_steps[g]
            for r in range(DIM):
                w[r, lane] = y0[r, g]
            lane_constants(prm[:, g], w, lane, KON)
            current = abs(y0[0, g])
            for r in range(1, N_DOF):
                current = _maximum(current, abs(y0[r, g]))
            w[CURRENT, lane] = current  # window 0 holds the initial amplitude
            w[DT, lane] = dt[g]
            w[N_STEPS, lane] = steps
            w[T_END, lane] = dt[g] * steps
            w[TAIL_FIRST, lane] = tail_first[g]
            w[SETTLE_FIRST, lane] = settle_first[g]
            w[BOUNDARY, lane] = next_boundary(0, steps, n_windows)
            w[FLOOR, lane] = decay_ratio * current
            w[HOLD, lane] = decay_windows[g]
            w[STOP, lane] = steps
            w[ESCAPE, lane] = np.nan
            if not current <= radius:  # a start outside (or NaN): escapes at step 1, unmoved
                w[STOP, lane] = 0.0
                w[ESCAPE, lane] = dt[g]
            for r in range(N_DOF):
                w[AMP + r, lane] = 0.0  # set at the tail's first step
            w[COUNT, lane] = 0.0
            w[TURNS, lane] = 0.0
            w[FIRST_TIME, lane] = np.nan
            w[LAST_TIME, lane] = np.nan
            w[WINDOW, lane] = 0.0
            w[ORIGIN, lane] = lane
            w[STOPPED, lane] = 0.0
            w[QUIET, lane] = 0.0
            w[DECAY, lane] = np.nan
            if lane < width:
                block_last = max(block_last, steps)
                tail_from = min(tail_from, float(tail_first[g]))
        active = width  # lanes 0 .. active-1 are stepped; the others are done
        next_event = _next_event(w, active, 0.0)  # the next step at which some lane enters a window or its tail
        # Lanes that will still step, and the lowest STOP among them: counted again
        # only when a lane reaches its STOP, escapes or decays.
        alive, next_stop = _census(w, active, 0.0)

        step = 0
        while alive and step < block_last:
            step += 1
            t_step = float(step)
            if t_step == next_event:
                next_event = _enter_windows(w, active, step, start, position, envelope_out, n_windows, decay_ratio)
                if decay_ratio > 0.0:
                    next_stop = min(next_stop, t_step)  # a lane may have decayed: count again
            # One step as SIMD loops over the lanes for the stages, then the update with
            # escape test and observers (generated from the tableau).
{stages_code}
{update_code}
            if escaped:
                next_stop = min(next_stop, t_step)
            if t_step < next_stop:
                continue
            alive, next_stop = _census(w, active, t_step)
            if alive == 0:
                break
            if alive < REPACK_FRACTION * active and active > REPACK_MIN_LANES:
                # Compaction: lanes that escaped, finished or decayed leave the active
                # lanes (moved behind them, order kept), so later steps cost only the rest.
                active = _repack(w, active, t_step)
                next_event = _next_event(w, active, t_step)
        for lane in range(active):
            w[STOPPED, lane] = step

        for lane in range(width):
            g = start + int(w[ORIGIN, lane])  # input index (sorted order)
            o = position[g]  # output index (batch order)
            stopped = int(w[STOPPED, lane])
            steps = int(w[N_STEPS, lane])
            window = int(w[WINDOW, lane])
            envelope_out[window, o] = w[CURRENT, lane]
            # The numpy observers keep seeing this frozen state in the steps
            # stopped+1 .. last_step of the batch: add it to the windows those fall in...
            frozen = _peak_now(w, lane)
            later = stopped + 1
            while later <= last_step:
                window = window_of(later, steps, n_windows)
                envelope_out[window, o] = _maximum(envelope_out[window, o], frozen)
                if window == n_windows - 1:
                    break
                later = next_boundary(window, steps, n_windows)
            # ...and to the tail maxima if any of those steps is in the tail.
            seen = max(stopped + 1, tail_first[g]) <= last_step
            tail_started = tail_first[g] <= stopped  # the lane's tail maxima were set
            for r in range(N_DOF):
                amplitude = w[AMP + r, lane] if tail_started else 0.0
                amplitude_out[r, o] = _maximum(amplitude, abs(w[r, lane])) if seen else amplitude
            for r in range(DIM):
                y_out[r, o] = w[r, lane]
            escape_out[o] = w[ESCAPE, lane]
            decay_out[o] = w[DECAY, lane]
            count_out[o] = int(w[COUNT, lane])
            turns_out[o] = int(w[TURNS, lane])
            first_out[o] = w[FIRST_TIME, lane]
            last_out[o] = w[LAST_TIME, lane]
'''


def kernel_source(model, tableau: ButcherTableau = RK4) -> str:
    """The kernel module of ``model`` (see the module docstring)."""
    header = kernel_header(model, Layout, tableau)
    layout = header.layout
    return _TEMPLATE.format(
        key=model.key,
        header=header.text,
        repack_fraction=REPACK_FRACTION,
        repack_min=REPACK_MIN_LANES,
        fastmath=fastmath_flags(bool(FASTMATH)),
        scratch_shape=header.scratch_shape,
        stages_code=header.stages,
        update_code="\n".join(_update_lines(layout, tableau)),
        rare_update=rare_update_source(layout, tableau) if DEFER_RARE else "",
        imports=_trailing_zeros_import() if rare_bits(layout.n) else "",
    )
