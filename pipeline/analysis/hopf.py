"""The Hopf bifurcation of q = 0 at the damped flutter boundary.

With damping (mu > 0) the vertical position loses stability at lam_cr through a
simple pair of eigenvalues s = +-i omega crossing the imaginary axis: a Hopf
bifurcation. Whether the cycle born there is stable (supercritical: the bounded
limit-cycle flutter of the paper) or unstable (subcritical: below lam_cr a large
enough disturbance already escapes, so the outcome depends on the initial state) is
decided by the sign of the first Lyapunov coefficient l1, computed here with
Kuznetsov's formula for n-dimensional systems (Elements of Applied Bifurcation
Theory, 3rd ed., sec. 3.5, eq. 3.20):

    A q = i w q,  A^T p = -i w p,  <q, q> = 1,  <p, q> = 1,  <p, q> = conj(p) . q
    l1 = 1/(2 w) Re[ <p, C(q, q, qbar)> - 2 <p, B(q, A^-1 B(q, qbar))>
                     + <p, B(qbar, (2 i w I - A)^-1 B(q, q))> ]

where A, B, C are the first, second and third derivatives (Jacobian, bilinear and
trilinear forms) of the vector field F(y) = ``pipeline.models.legacy.derivative`` at y = 0,
y = [q1, q2, v1, v2] in rad and rad/s. B and C are obtained two independent ways:

* ``analytic``: the third-order Taylor expansion of F = [v; M(d)^-1 r(q, v)] worked
  out by hand (Leibniz rule on W = M^-1 and r, ``_analytic_forms``) from the Taylor
  coefficients at 0 of the four model functions (``TAYLOR``);
* ``numeric``: sign-weighted central differences of ``pipeline.models.legacy.derivative``
  itself along the state axes, Richardson-extrapolated (``_numeric_forms``).

Both models are odd in y, so B = 0 identically (it is computed, not assumed); at
gamma = 0 they agree up to third order, so they share l1 (gravity's sin q1 against
q1 makes them differ at gamma != 0).

Units: lam dimensionless, omega rad/s, growth_rate_slope = d(Re s)/d lam in 1/s. l1
is in Kuznetsov's normalisation: l1 = Re c1 / omega for the complex normal form
z' = (alpha + i omega) z + c1 z |z|^2 with y ~ 2 Re(z q) and <q, q> = 1 taken on the
state in rad and rad/s. Because that norm mixes angles and rates, the magnitude of
l1 changes with the time scale c (the rate components of q grow like sqrt(c)); its
sign and the predicted amplitudes do not. The cycle of the normal form has
|z|^2 = -alpha / (omega l1) with
alpha = growth_rate_slope (lam - lam_cr), and y ~ 2 Re(z q), so the amplitude of
q_k is 2 |q_k| |z|:

    amplitude_qk ~ 2 |q_k| sqrt(-growth_rate_slope / (omega l1)) sqrt(lam - lam_cr).

(The omega in the square root comes from l1 being Re c1 / omega, not Re c1.)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from pipeline.analysis.linear import eigenvalues, flutter_load, jacobian
from pipeline.models.legacy import MODELS, PARAMETER_NAMES, Parameters, derivative

#: Base step of the finite-difference derivative forms: rad along q, FD_STEP sqrt(c)
#: rad/s along v (the rates scale with the time scale); halved FD_LEVELS - 1 times and
#: Richardson-extrapolated.
FD_STEP = 1e-2
#: Levels of the Richardson table of the finite-difference forms (error O(h^(2 levels))).
FD_LEVELS = 3
#: Load step of the central difference of Re s in lam (dimensionless), Richardson once.
SLOPE_STEP = 1e-4
#: |l1| (Kuznetsov's normalisation) at or below which the bifurcation counts as degenerate (l1 ~ 0:
#: the second Lyapunov coefficient would decide, not computed here).
DEGENERATE_L1 = 1e-8
#: |Im s| / sqrt(c) below which the critical eigenvalue counts as real (no Hopf point).
REAL_EIGENVALUE = 1e-8
#: |Re s| / sqrt(c) above which the critical pair is not on the imaginary axis (the
#: flutter load search did not converge onto a Hopf point).
AXIS_TOLERANCE = 1e-7

METHODS: tuple[str, ...] = ("analytic", "numeric")
TYPES: tuple[str, ...] = ("supercritical", "subcritical", "degenerate")

Form = Callable[..., np.ndarray]


@dataclass(frozen=True)
class TaylorCoefficients:
    """Derivatives of order 0, 1, 2, 3 at 0 of the model functions of
    ``pipeline.models.legacy.ModelTerms`` (coupling m12(d), gyroscopic s(d), follower f(d),
    gravity g(x)), worked out by hand from their definitions."""

    coupling: tuple[float, float, float, float]
    gyroscopic: tuple[float, float, float, float]
    follower: tuple[float, float, float, float]
    gravity: tuple[float, float, float, float]


#: exact: cos, sin, sin, sin; cubic: 1 - d^2/2, d, d - d^3/6, x.
TAYLOR: dict[str, TaylorCoefficients] = {
    "exact": TaylorCoefficients(
        coupling=(1.0, 0.0, -1.0, 0.0),
        gyroscopic=(0.0, 1.0, 0.0, -1.0),
        follower=(0.0, 1.0, 0.0, -1.0),
        gravity=(0.0, 1.0, 0.0, -1.0),
    ),
    "cubic": TaylorCoefficients(
        coupling=(1.0, 0.0, -1.0, 0.0),
        gyroscopic=(0.0, 1.0, 0.0, 0.0),
        follower=(0.0, 1.0, 0.0, -1.0),
        gravity=(0.0, 1.0, 0.0, 0.0),
    ),
}


@dataclass(frozen=True)
class HopfPoint:
    """The Hopf bifurcation of q = 0 at the flutter load of one parameter point.

    lam_cr              critical follower load (dimensionless)
    omega               frequency of the critical pair +-i omega, rad/s
    l1                  first Lyapunov coefficient (Kuznetsov's normalisation, see the
                        module docstring); only its sign is independent of c
    type                'supercritical' (l1 < 0: a stable cycle for lam > lam_cr),
                        'subcritical' (l1 > 0: an unstable cycle for lam < lam_cr) or
                        'degenerate' (|l1| <= DEGENERATE_L1)
    growth_rate_slope   d(Re s)/d lam at lam_cr, 1/s: the linear growth rate of the
                        oscillation is about growth_rate_slope (lam - lam_cr)
    amplitude_q1_coeff  predicted amplitude of q1 per sqrt(lam - lam_cr), rad
    amplitude_q2_coeff  the same for q2; both NaN unless supercritical
    """

    mu: float
    c: float
    kappa: float
    beta: float
    gamma: float
    model: str
    lam_cr: float
    omega: float
    l1: float
    type: str
    growth_rate_slope: float
    amplitude_q1_coeff: float
    amplitude_q2_coeff: float

    def to_dict(self) -> dict:
        """Every field as a plain Python value; NaN becomes None so that the result
        passes ``json.dumps(..., allow_nan=False)``."""
        out = {}
        for key, value in asdict(self).items():
            if isinstance(value, float) and not math.isfinite(value):
                value = None
            out[key] = value
        return out

    def predicted_amplitude(self, lam: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted limit-cycle amplitudes (q1, q2) in rad at the loads ``lam``:
        coeff sqrt(lam - lam_cr) above lam_cr, 0 at or below it (the equilibrium
        attracts), NaN everywhere unless the bifurcation is supercritical. Valid to
        leading order as lam -> lam_cr+."""
        lam = np.asarray(lam, dtype=np.float64)
        if self.type != "supercritical":
            nan = np.full(lam.shape, np.nan)
            return nan, nan.copy()
        root = np.sqrt(np.maximum(lam - self.lam_cr, 0.0))
        return self.amplitude_q1_coeff * root, self.amplitude_q2_coeff * root


# --------------------------------------------------------------------------- forms


def _parameters(lam: float, mu: float, c: float, kappa: float, beta: float, gamma: float) -> Parameters:
    return Parameters.batch(lam=lam, mu=mu, c=c, kappa=kappa, beta=beta, gamma=gamma)


def _analytic_forms(model: str, params: Parameters) -> tuple[np.ndarray, Form, Form]:
    """The Jacobian A (4, 4) and the forms B(x, y), C(x, y, z) of F at y = 0 from the
    hand-derived Taylor expansion; the forms take complex 4-vectors.

    F = [v; a] with a = W(d) r(q, v), W = M(d)^-1, M = [[3, m(d)], [m(d), 1]],
    d = q1 - q2 and

        r1 = lam c f(d) - s(d) v2^2 - mu ((1 + beta) v1 - beta v2) - c (q1 + kappa d) + 3 gamma g(q1)
        r2 = s(d) v1^2 + mu beta (v1 - v2) + c kappa d + gamma g(q2).

    With r(0) = 0 the Leibniz rule gives, writing D^k for the k-th derivative at 0,

        D a[x]       = W0 Dr[x]
        D2 a[x,y]    = DW[x] Dr[y] + DW[y] Dr[x] + W0 D2r[x,y]
        D3 a[x,y,z]  = sum_3 D2W[x,y] Dr[z] + sum_3 DW[x] D2r[y,z] + W0 D3r[x,y,z]

    where DW[x] = W' d_x with W' = -W0 M' W0, D2W[x,y] = W'' d_x d_y with
    W'' = 2 W0 M' W0 M' W0 - W0 M'' W0, M^(k) = m^(k)(0) [[0, 1], [1, 0]], and

        Dr1[x]      = lam c f1 d - mu ((1 + beta) v1 - beta v2) - c (q1 + kappa d) + 3 gamma g1 q1
        Dr2[x]      = mu beta (v1 - v2) + c kappa d + gamma g1 q2
        D2r1[x,y]   = lam c f2 d_x d_y - 2 s0 v2_x v2_y + 3 gamma g2 q1_x q1_y
        D2r2[x,y]   = 2 s0 v1_x v1_y + gamma g2 q2_x q2_y
        D3r1[x,y,z] = lam c f3 d_x d_y d_z - 2 s1 sym(d v2 v2) + 3 gamma g3 q1_x q1_y q1_z
        D3r2[x,y,z] = 2 s1 sym(d v1 v1) + gamma g3 q2_x q2_y q2_z

    with sym(d v v) = d_x v_y v_z + d_y v_x v_z + d_z v_x v_y and f_k, g_k, s_k, m_k
    the k-th derivatives at 0 (``TAYLOR``). (s(d) v^2 contributes s0 at second and s1
    at third order because v^2 and its first derivative vanish at v = 0.)
    """
    t = TAYLOR[model]
    lam, mu, c, kappa, beta, gamma = (float(getattr(params, name)[0]) for name in PARAMETER_NAMES)
    m0, m1, m2, _ = t.coupling
    s0, s1, _, _ = t.gyroscopic
    f0, f1, f2, f3 = t.follower
    g0, g1, g2, g3 = t.gravity
    if f0 != 0.0 or (gamma != 0.0 and g0 != 0.0):
        raise ValueError("q = 0 is not an equilibrium of these model functions")
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    w0 = np.linalg.inv(np.array([[3.0, m0], [m0, 1.0]]))
    w1 = -m1 * w0 @ swap @ w0
    w2 = 2.0 * m1 * m1 * w0 @ swap @ w0 @ swap @ w0 - m2 * w0 @ swap @ w0

    def parts(x: np.ndarray) -> tuple:
        q1, q2, v1, v2 = x
        return q1, q2, v1, v2, q1 - q2

    def dr(x: np.ndarray) -> np.ndarray:
        q1, q2, v1, v2, d = parts(x)
        return np.array(
            [
                lam * c * f1 * d - mu * ((1.0 + beta) * v1 - beta * v2) - c * (q1 + kappa * d) + 3.0 * gamma * g1 * q1,
                mu * beta * (v1 - v2) + c * kappa * d + gamma * g1 * q2,
            ]
        )

    def d2r(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xq1, xq2, xv1, xv2, xd = parts(x)
        yq1, yq2, yv1, yv2, yd = parts(y)
        return np.array(
            [
                lam * c * f2 * xd * yd - 2.0 * s0 * xv2 * yv2 + 3.0 * gamma * g2 * xq1 * yq1,
                2.0 * s0 * xv1 * yv1 + gamma * g2 * xq2 * yq2,
            ]
        )

    def d3r(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        xq1, xq2, xv1, xv2, xd = parts(x)
        yq1, yq2, yv1, yv2, yd = parts(y)
        zq1, zq2, zv1, zv2, zd = parts(z)
        sym2 = xd * yv2 * zv2 + yd * xv2 * zv2 + zd * xv2 * yv2
        sym1 = xd * yv1 * zv1 + yd * xv1 * zv1 + zd * xv1 * yv1
        return np.array(
            [
                lam * c * f3 * xd * yd * zd - 2.0 * s1 * sym2 + 3.0 * gamma * g3 * xq1 * yq1 * zq1,
                2.0 * s1 * sym1 + gamma * g3 * xq2 * yq2 * zq2,
            ]
        )

    def dee(x: np.ndarray) -> complex:
        return x[0] - x[1]

    def bilinear(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x), np.asarray(y)
        acc = w1 @ dr(y) * dee(x) + w1 @ dr(x) * dee(y) + w0 @ d2r(x, y)
        return np.concatenate([np.zeros(2, dtype=acc.dtype), acc])

    def trilinear(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        x, y, z = np.asarray(x), np.asarray(y), np.asarray(z)
        acc = (
            w2 @ dr(z) * dee(x) * dee(y)
            + w2 @ dr(y) * dee(x) * dee(z)
            + w2 @ dr(x) * dee(y) * dee(z)
            + w1 @ d2r(y, z) * dee(x)
            + w1 @ d2r(x, z) * dee(y)
            + w1 @ d2r(x, y) * dee(z)
            + w0 @ d3r(x, y, z)
        )
        return np.concatenate([np.zeros(2, dtype=acc.dtype), acc])

    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for j in range(4):
        a[2:, j] = w0 @ dr(np.eye(4)[j])
    return a, bilinear, trilinear


def _richardson(levels: list[np.ndarray]) -> np.ndarray:
    """Extrapolate estimates at steps h, h/2, h/4, ... whose error is even in h."""
    table = list(levels)
    for order in range(1, len(levels)):
        factor = 4.0**order
        pairs = zip(table[:-1], table[1:], strict=True)
        table = [(factor * fine - coarse) / (factor - 1.0) for coarse, fine in pairs]
    return table[0]


def _numeric_forms(model: str, params: Parameters) -> tuple[np.ndarray, Form, Form]:
    """A, B, C of F at y = 0 by central differences of ``pipeline.models.legacy.derivative``.

    Along scaled state axes u_j = sigma_j e_j (sigma = 1 for q, sqrt(c) for v, so the
    steps respect the time scale) the tensors are, for step h,

        D F[u_j]           ~ (F(h u_j) - F(-h u_j)) / (2 h)
        D2F[u_j, u_k]      ~ 1/(4 h^2) sum_{s in {-1,1}^2} s1 s2 F(h (s1 u_j + s2 u_k))
        D3F[u_j, u_k, u_l] ~ 1/(8 h^3) sum_{s in {-1,1}^3} s1 s2 s3 F(h (s1 u_j + s2 u_k + s3 u_l))

    each with an error even in h (O(h^2)), removed by Richardson over FD_LEVELS steps
    h = FD_STEP 2^-k; the forms on complex vectors are the tensor contractions.
    """
    terms = MODELS[model]
    rate = float(np.sqrt(params.c[0]))
    sigma = np.array([1.0, 1.0, rate, rate])
    basis = np.diag(sigma)
    signs1 = np.array([[1.0], [-1.0]])
    signs2 = np.array([(a, b) for a in (1.0, -1.0) for b in (1.0, -1.0)])
    signs3 = np.array([(a, b, e) for a in (1.0, -1.0) for b in (1.0, -1.0) for e in (1.0, -1.0)])
    index2 = [(j, k) for j in range(4) for k in range(4)]
    index3 = [(j, k, m) for j in range(4) for k in range(4) for m in range(4)]

    def evaluate(points: np.ndarray) -> np.ndarray:  # points (P, 4) -> F (P, 4)
        return derivative(terms, params, np.ascontiguousarray(points.T)).T

    def tensor(indices: list[tuple[int, ...]], signs: np.ndarray, h: float) -> np.ndarray:
        order = signs.shape[1]
        points = np.array([h * (s @ basis[list(idx)]) for idx in indices for s in signs])
        values = evaluate(points).reshape(len(indices), len(signs), 4)
        weights = np.prod(signs, axis=1)
        result = np.einsum("s,nsi->ni", weights, values) / (len(signs) * h**order)
        return result.reshape((4,) * order + (4,))  # (j, k, ..., i)

    steps = [FD_STEP * 0.5**k for k in range(int(FD_LEVELS))]
    jac = _richardson([tensor([(j,) for j in range(4)], signs1, h) for h in steps])
    bi = _richardson([tensor(index2, signs2, h) for h in steps])
    tri = _richardson([tensor(index3, signs3, h) for h in steps])
    # Undo the axis scaling: T[j..., i] / (sigma_j ...), and put the output index first.
    a = (jac / sigma[:, None]).T
    b_tensor = np.moveaxis(bi / (sigma[:, None, None] * sigma[None, :, None]), -1, 0)
    c_tensor = np.moveaxis(
        tri / (sigma[:, None, None, None] * sigma[None, :, None, None] * sigma[None, None, :, None]), -1, 0
    )

    def bilinear(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("ijk,j,k->i", b_tensor, x, y)

    def trilinear(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.einsum("ijkl,j,k,l->i", c_tensor, x, y, z)

    return a, bilinear, trilinear


def derivative_forms(
    model: str,
    lam: float,
    mu: float,
    c: float = 1.0,
    kappa: float = 1.0,
    beta: float = 1.0,
    gamma: float = 0.0,
    method: str = "analytic",
) -> tuple[np.ndarray, Form, Form]:
    """The Jacobian A (4, 4, 1/s units) and the second / third derivative forms
    B(x, y), C(x, y, z) (complex 4-vectors in, 4-vector out) of the vector field at
    y = 0, by ``method`` 'analytic' or 'numeric'."""
    if model not in MODELS or model not in TAYLOR:
        raise ValueError(f"unknown model {model!r}; allowed: {sorted(MODELS)}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {METHODS}")
    params = _parameters(lam, mu, c, kappa, beta, gamma)
    return (_analytic_forms if method == "analytic" else _numeric_forms)(model, params)


# --------------------------------------------------------------------------- Hopf point


def critical_eigenvectors(a: np.ndarray) -> tuple[complex, np.ndarray, np.ndarray]:
    """The critical eigenvalue s (largest Re, Im > 0) of A and Kuznetsov's vectors:
    A q = s q, A^T p = conj(s) p, normalised <q, q> = 1 and <p, q> = conj(p) . q = 1."""
    values, vectors = np.linalg.eig(a)
    upper = np.flatnonzero(values.imag > 0)
    if upper.size == 0:
        raise ValueError("no complex eigenvalue pair: not a Hopf point")
    k = upper[np.argmax(values.real[upper])]
    s = values[k]
    q = vectors[:, k] / np.linalg.norm(vectors[:, k])
    left_values, left_vectors = np.linalg.eig(a.T)
    p = np.conj(left_vectors[:, np.argmin(np.abs(left_values - s))])  # A^T p = conj(s) p
    p = p / np.conj(np.vdot(p, q))
    return complex(s), q, p


def first_lyapunov_coefficient(a: np.ndarray, bilinear: Form, trilinear: Form) -> tuple[float, float, np.ndarray]:
    """(l1, omega in rad/s, q) by Kuznetsov's eq. 3.20 at the Hopf point of A; q is
    the critical eigenvector with <q, q> = 1."""
    s, q, p = critical_eigenvectors(a)
    omega = s.imag
    qbar = np.conj(q)
    identity = np.eye(a.shape[0])
    cubic = np.vdot(p, trilinear(q, q, qbar))
    mean_flow = np.vdot(p, bilinear(q, np.linalg.solve(a, bilinear(q, qbar))))
    second_harmonic = np.vdot(p, bilinear(qbar, np.linalg.solve(2j * omega * identity - a, bilinear(q, q))))
    l1 = (cubic - 2.0 * mean_flow + second_harmonic).real / (2.0 * omega)
    return float(l1), float(omega), q


def _critical_real_part(params: dict, lam: float, omega: float) -> float:
    s = eigenvalues(_parameters(lam=lam, **params))[0]
    return float(s[np.argmin(np.abs(s - 1j * omega))].real)


def transversality(lam_cr: float, omega: float, mu: float, c: float, kappa: float, beta: float, gamma: float) -> float:
    """d(Re s)/d lam (1/s) of the critical eigenvalue at lam_cr: central differences
    of step SLOPE_STEP and SLOPE_STEP / 2, Richardson-extrapolated (error O(h^4))."""
    params = {"mu": mu, "c": c, "kappa": kappa, "beta": beta, "gamma": gamma}
    estimates = []
    for h in (SLOPE_STEP, 0.5 * SLOPE_STEP):
        upper = _critical_real_part(params, lam_cr + h, omega)
        lower = _critical_real_part(params, lam_cr - h, omega)
        estimates.append(np.array((upper - lower) / (2.0 * h)))
    return float(_richardson(estimates))


def hopf_point(
    mu: float,
    c: float = 1.0,
    kappa: float = 1.0,
    beta: float = 1.0,
    gamma: float = 0.0,
    model: str = "cubic",
    method: str = "analytic",
) -> HopfPoint:
    """The Hopf bifurcation of q = 0 at the flutter load of (mu, c, kappa, beta, gamma).

    Raises ValueError for mu <= 0 (without damping the loss of stability is a Krein
    collision of two frequencies, a double pair +-i omega, not a Hopf point), when no
    flutter load exists (``flutter_load`` gives NaN: unstable already at lam = 0 or
    stable up to its lam_max) or when stability is lost through a real eigenvalue.
    """
    if not mu > 0:
        raise ValueError(
            f"mu must be > 0 for a Hopf point, got {mu!r}: without damping q = 0 loses stability "
            "by a Krein collision (two frequencies merge), not by a simple pair crossing the axis"
        )
    if model not in MODELS or model not in TAYLOR:
        raise ValueError(f"unknown model {model!r}; allowed: {sorted(MODELS)}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {METHODS}")
    lam_cr = float(flutter_load(mu, c, kappa, beta, gamma)[0])
    if not np.isfinite(lam_cr):
        raise ValueError(
            f"no flutter load for mu={mu}, c={c}, kappa={kappa}, beta={beta}, gamma={gamma}: q = 0 is "
            "unstable at lam = 0 or stays stable over the searched range"
        )
    a, bilinear, trilinear = derivative_forms(model, lam_cr, mu, c, kappa, beta, gamma, method)
    s = critical_eigenvectors(jacobian(_parameters(lam_cr, mu, c, kappa, beta, gamma))[0])[0]
    scale = math.sqrt(c)
    if abs(s.imag) <= REAL_EIGENVALUE * scale or abs(s.real) > AXIS_TOLERANCE * scale:
        raise ValueError(f"stability is not lost through a complex pair at lam_cr={lam_cr} (s = {s}): no Hopf point")
    l1, omega, q = first_lyapunov_coefficient(a, bilinear, trilinear)
    slope = transversality(lam_cr, omega, mu, c, kappa, beta, gamma)
    if abs(l1) <= DEGENERATE_L1:
        kind = "degenerate"
    else:
        kind = "supercritical" if l1 < 0 else "subcritical"
    if kind == "supercritical" and slope > 0:
        radius = math.sqrt(-slope / (omega * l1))  # |z| per sqrt(lam - lam_cr)
        coeff1, coeff2 = float(2.0 * abs(q[0]) * radius), float(2.0 * abs(q[1]) * radius)
    else:
        coeff1 = coeff2 = math.nan
    return HopfPoint(
        mu=float(mu),
        c=float(c),
        kappa=float(kappa),
        beta=float(beta),
        gamma=float(gamma),
        model=model,
        lam_cr=lam_cr,
        omega=omega,
        l1=l1,
        type=kind,
        growth_rate_slope=slope,
        amplitude_q1_coeff=coeff1,
        amplitude_q2_coeff=coeff2,
    )
