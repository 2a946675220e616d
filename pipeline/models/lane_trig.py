"""sin and cos for the numba lane code, as straight-line arithmetic that LLVM vectorises.

numba has no vector math library: every ``math.sin`` in a lane loop is a scalar libm
call, and one call keeps the whole loop scalar. The exact models need sin and cos of
their coordinates at every evaluation (2N calls per rate for the exact chain), so
their kernels ran scalar while the cubic ones, polynomials only, ran 4-8 lanes wide.
``lane_sin`` and ``lane_cos`` are Cephes' double-precision sin and cos written
without branches (both polynomials evaluated, the quadrant chosen by selects), so
that LLVM inlines them and vectorises the loop:

* reduction: y = the even integer nearest above floor(|x| 4 / pi), z = |x| - y pi/4
  in three parts (Cody-Waite: DP1 + DP2 + DP3 = pi/4, DP1 and DP2 with short
  mantissas, so y DP1 and y DP2 are exact for y < 2^29), |z| <= pi/4;
* sin z = z + z^3 P(z^2), cos z = 1 - z^2 / 2 + z^4 Q(z^2), P and Q of degree 5
  (Cephes' minimax coefficients, SIN_COEFFICIENTS and COS_COEFFICIENTS);
* the octant j = y mod 8 in {0, 2, 4, 6} picks sin z or cos z and the sign.

Accuracy (against libm, measured in tests/test_lane_trig.py). Compiled strictly: within
2 ulp at every |x| < DOMAIN (2^29 pi / 4, where y DP1 stops being exact), except
where the result is below 1e-10 (x within that of a multiple of pi / 2), where the
reduction's absolute error, at most 2.2e-15 ulp(x), exceeds the result's last places.
Outside the domain, and for NaN or inf, the result is NaN: a lane whose angle is
beyond 4e8 rad has run away long before, and NaN makes it an escape, where a
reduction losing its digits would return a plausible wrong number.

The functions are inlined into the rate by numba (inline='always'): left to LLVM's
own inliner, which runs after the loop vectoriser, the exact two-bar rate's lane loop
stayed scalar (39.5 against 9.5 ns a lane, measured). Inlined, their operations take
the kernel's fastmath flags, and with 'reassoc' LLVM folds the three-part reduction
into one product by fl(pi / 4): the absolute error is then |x| |pi/4 - fl(pi/4)| 4/pi,
below 0.2 ulp(x), so the result is the sine of an angle within a fifth of the last
bit of x, under the rounding every state carries anyway (measured: 7.5e-16 at
|x| <= 20 rad; states after whole runs within 1.2e-14 of kernels compiled without
'reassoc', which ran 0.84-0.93x as fast: the kernels keep their flags).
"""

from __future__ import annotations

#: pi / 4 in three parts (Cephes sin.c: DP1 + DP2 + DP3 = pi/4 to 3 x 53 bits).
REDUCTION = (7.85398125648498535156e-1, 3.77489470793079817668e-8, 2.69515142907905952645e-15)
#: 4 / pi, the octant scale.
FOUR_OVER_PI = 1.27323954473516268615
#: Coefficients of P in sin z = z + z^3 P(z^2), highest power first (Cephes sincof).
SIN_COEFFICIENTS = (
    1.58962301576546568060e-10,
    -2.50507477628578072866e-8,
    2.75573136213857245213e-6,
    -1.98412698295895385996e-4,
    8.33333333332211858878e-3,
    -1.66666666666666307295e-1,
)
#: Coefficients of Q in cos z = 1 - z^2 / 2 + z^4 Q(z^2), highest power first (Cephes coscof).
COS_COEFFICIENTS = (
    -1.13585365213876817300e-11,
    2.08757008419747316778e-9,
    -2.75573141792967388112e-7,
    2.48015872888517045348e-5,
    -1.38888888888730564116e-3,
    4.16666666666665929218e-2,
)
#: |x| from which the result is NaN: 2^29 octants (y DP1 exact below it), 4.2e8 rad.
DOMAIN = 2.0**29 / FOUR_OVER_PI


def _horner(coefficients: tuple[float, ...], variable: str) -> str:
    text = repr(coefficients[0])
    for value in coefficients[1:]:
        text = f"({text}) * {variable} + {value!r}"
    return text


def _reduction_lines() -> list[str]:
    dp1, dp2, dp3 = REDUCTION
    return [
        "    a = abs(x)",
        f"    y = np.floor(a * {FOUR_OVER_PI!r})",
        "    y = y + (y - 2.0 * np.floor(0.5 * y))  # an odd octant: the next, even one",
        "    j = y - 8.0 * np.floor(0.125 * y)  # 0, 2, 4 or 6",
        f"    z = ((a - y * {dp1!r}) - y * {dp2!r}) - y * {dp3!r}",
        "    zz = z * z",
        f"    s = z + z * zz * ({_horner(SIN_COEFFICIENTS, 'zz')})",
        f"    c = 1.0 - 0.5 * zz + zz * zz * ({_horner(COS_COEFFICIENTS, 'zz')})",
    ]


def source() -> str:
    """The numba source of ``lane_sin(x)``, ``lane_cos(x)`` and ``lane_sincos(x)`` (both,
    one reduction; x in rad), printed into
    a model's lane code when its rate uses them (``pipeline.models.codegen``; the
    modules it is printed into import numpy as np and math). ``np.floor``, not
    ``math.floor``: numba's math.floor returns an int64, a float -> int -> float round
    trip that AVX2 code does lane by lane (sin and cos 5.6 against 2.45 ns an element
    there, 1.45 against 1.17 with AVX-512; review 57)."""
    head = "@numba.njit(inline='always', error_model='numpy')"
    sine = [
        head,
        "def lane_sin(x):",
        *_reduction_lines(),
        "    r = c if (j == 2.0) | (j == 6.0) else s",
        "    r = (-r if j >= 4.0 else r) * math.copysign(1.0, x)  # odd: sin(-0) = -0 too",
        f"    return r if a < {DOMAIN!r} else math.nan",
    ]
    cosine = [
        head,
        "def lane_cos(x):",
        *_reduction_lines(),
        "    r = s if (j == 2.0) | (j == 6.0) else c",
        "    r = -r if (j == 2.0) | (j == 4.0) else r",
        f"    return r if a < {DOMAIN!r} else math.nan",
    ]
    both = [
        head,
        "def lane_sincos(x):",
        *_reduction_lines(),
        "    r = c if (j == 2.0) | (j == 6.0) else s",
        "    r = (-r if j >= 4.0 else r) * math.copysign(1.0, x)",
        "    o = s if (j == 2.0) | (j == 6.0) else c",
        "    o = -o if (j == 2.0) | (j == 4.0) else o",
        f"    inside = a < {DOMAIN!r}",
        "    return (r if inside else math.nan), (o if inside else math.nan)",
    ]
    return "\n".join([*sine, "", "", *cosine, "", "", *both, "", ""])


#: The names the printed rate calls: lane_sincos where it needs both of one argument
#: (one reduction), else lane_sin or lane_cos.
FUNCTIONS = {"sin": "lane_sin", "cos": "lane_cos", "sincos": "lane_sincos"}


def uses(code: str) -> bool:
    """Whether lane code calls ``lane_sin`` or ``lane_cos``."""
    return any(f"{name}(" in code for name in FUNCTIONS.values())
