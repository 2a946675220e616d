"""The Hopf bifurcation of q = 0 at the damped flutter boundary, for any model.

With damping the vertical position loses stability at lam_cr through a simple pair
of eigenvalues s = +-i omega crossing the imaginary axis: a Hopf bifurcation.
Whether the cycle born there is stable (supercritical: the bounded limit-cycle
flutter of the paper) or unstable (subcritical: below lam_cr a large enough
disturbance already escapes, so the outcome depends on the initial state) is
decided by the sign of the first Lyapunov coefficient l1, computed here with
Kuznetsov's formula for n-dimensional systems (Elements of Applied Bifurcation
Theory, 3rd ed., sec. 3.5, eq. 3.20):

    A q = i w q,  A^T p = -i w p,  <q, q> = 1,  <p, q> = 1,  <p, q> = conj(p) . q
    l1 = 1/(2 w) Re[ <p, C(q, q, qbar)> - 2 <p, B(q, A^-1 B(q, qbar))>
                     + <p, B(qbar, (2 i w I - A)^-1 B(q, q))> ]

where A, B, C are the first, second and third derivatives (Jacobian, bilinear and
trilinear forms) of the first-order field G(y) = (v, a(y)), a = M(q)^-1 F(q, v), at
y = 0, y = (q1..qN, v1..vN) in rad and rad/s. Two independent ways to get them:

* ``analytic`` (the default): exactly, from the model's generated Taylor pieces
  (``Model.taylor``: M = M0 + M1 + M2 + ..., F = F1 + F2 + F3 + ..., homogeneous in
  the state). Expanding M a = F order by order gives the homogeneous parts of a,

      a1 = M0^-1 F1,   a2 = M0^-1 (F2 - M1 a1),   a3 = M0^-1 (F3 - M1 a2 - M2 a1),

  and the forms follow by polarisation of G2 = (0, a2) and G3 = (0, a3):

      B(x, y)    = G2(x + y) - G2(x) - G2(y)
      C(x, y, z) = G3(x + y + z) - G3(x + y) - G3(x + z) - G3(y + z) + G3(x) + G3(y) + G3(z)

  (exact for complex vectors too: the pieces are polynomials);
* ``numeric``: sign-weighted central differences of ``Model.derivative`` itself
  along the state axes, Richardson-extrapolated (``_numeric_forms``).

The shipped models are odd in y, so B = 0 identically (it is computed, not
assumed); cubic and exact variants agree to third order at q = 0 and share l1.

Units: lam dimensionless, omega rad/s, growth_rate_slope = d(Re s)/d lam in 1/s. l1
is in Kuznetsov's normalisation: l1 = Re c1 / omega for the complex normal form
z' = (alpha + i omega) z + c1 z |z|^2 with y ~ 2 Re(z q) and <q, q> = 1 taken on the
state in rad and rad/s. Because that norm mixes angles and rates, the magnitude of
l1 changes with the time scale c (the rate components of q grow like sqrt(c)); its
sign and the predicted amplitudes do not. The cycle of the normal form has
|z|^2 = -alpha / (omega l1) with alpha = growth_rate_slope (lam - lam_cr), and
y ~ 2 Re(z q), so the amplitude of q_k is 2 |q_k| |z|:

    amplitude_qk ~ 2 |q_k| sqrt(-growth_rate_slope / (omega l1)) sqrt(lam - lam_cr).

So l1 has no unit of its own (``RESULT_UNITS``: printed without one): it is 1/rad² in
that normalisation only, where the rates' rad/s enter the norm as plain numbers, and
its magnitude follows the time scale (c = 4 and c = 9, mu scaled with sqrt c, give
0.6x and 0.36x the c = 1 value: (1 + omega_0^2) / (1 + omega^2)), while its sign, the
type, and the predicted amplitudes (rad) do not change. Compare l1 only at one c.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.analysis.linear import (
    check_parameters,
    critical_load,
    damping_names,
    eigenvalues,
    rate_scale,
    undamped_points,
)
from pipeline.models import Model

#: Units of HopfPoint's results by ``to_dict`` key ('': none; the parameters have
#: their ParameterSpec's units, the amplitude coefficients AMPLITUDE_UNIT): l1 none
#: (Kuznetsov's normalisation on the state in rad and rad/s; its magnitude depends on
#: the time scale c, its sign does not: module docstring).
RESULT_UNITS: dict[str, str] = {"lam_cr": "", "omega": "rad/s", "l1": "", "growth_rate_slope": "1/s"}
#: Unit of the predicted amplitude per sqrt(lam - lam_cr), amplitude_qk_coeff.
AMPLITUDE_UNIT = "rad"
#: Base step of the finite-difference derivative forms: rad along q, FD_STEP sqrt(c)
#: rad/s along v (the rates scale with the time scale); halved FD_LEVELS - 1 times and
#: Richardson-extrapolated.
FD_STEP = 1e-2
#: Levels of the Richardson table of the finite-difference forms (error O(h^(2 levels))).
FD_LEVELS = 3
#: Load step of the central difference of Re s in lam, relative to lam_cr (at least
#: this much absolute, for lam_cr ~ 0), Richardson once.
SLOPE_STEP = 1e-4
#: |l1| (Kuznetsov's normalisation) at or below which the bifurcation counts as degenerate (l1 ~ 0:
#: the second Lyapunov coefficient would decide, not computed here).
DEGENERATE_L1 = 1e-8
#: |Im s| / sqrt(c) below which the critical eigenvalue counts as real (no Hopf point).
REAL_EIGENVALUE = 1e-8
#: |Re s| / |s| above which the critical pair is not on the imaginary axis (the
#: load search did not converge onto a Hopf point).
AXIS_TOLERANCE = 1e-7

METHODS: tuple[str, ...] = ("analytic", "numeric")
TYPES: tuple[str, ...] = ("supercritical", "subcritical", "degenerate")

Form = Callable[..., np.ndarray]


@dataclass(frozen=True)
class HopfPoint:
    """The Hopf bifurcation of q = 0 at the flutter load of one parameter point.

    model               the model's key (e.g. 'ziegler-cubic', 'chain5-exact')
    parameters          the fixed parameter values (every model parameter but lam)
    lam_cr              critical follower load (dimensionless)
    omega               frequency of the critical pair +-i omega, rad/s
    l1                  first Lyapunov coefficient (Kuznetsov's normalisation, see the
                        module docstring); only its sign is independent of c
    type                'supercritical' (l1 < 0: a stable cycle for lam > lam_cr),
                        'subcritical' (l1 > 0: an unstable cycle for lam < lam_cr) or
                        'degenerate' (|l1| <= DEGENERATE_L1)
    growth_rate_slope   d(Re s)/d lam at lam_cr, 1/s: the linear growth rate of the
                        oscillation is about growth_rate_slope (lam - lam_cr)
    amplitude_coeffs    predicted amplitude of q1..qN per sqrt(lam - lam_cr), rad;
                        NaN unless supercritical (also as ``amplitude_qk_coeff``)
    """

    model: str
    parameters: dict = field(hash=False)
    lam_cr: float
    omega: float
    l1: float
    type: str
    growth_rate_slope: float
    amplitude_coeffs: tuple[float, ...]

    def __getattr__(self, name: str):
        # amplitude_q{k}_coeff and the fixed parameters by name (point.mu).
        if name.startswith("amplitude_q") and name.endswith("_coeff"):
            try:
                k = int(name[len("amplitude_q") : -len("_coeff")])
            except ValueError:
                k = 0
            if 1 <= k <= len(self.amplitude_coeffs):
                return self.amplitude_coeffs[k - 1]
        parameters = self.__dict__.get("parameters", {})
        if name in parameters:
            return parameters[name]
        raise AttributeError(name)

    def to_dict(self) -> dict:
        """Flat plain Python values: model, the parameters, lam_cr, omega, l1, type,
        growth_rate_slope, amplitude_q1_coeff..amplitude_qN_coeff; NaN becomes None
        so that the result passes ``json.dumps(..., allow_nan=False)``."""
        out: dict = {"model": self.model, **{k: float(v) for k, v in self.parameters.items()}}
        out.update(lam_cr=self.lam_cr, omega=self.omega, l1=self.l1, type=self.type,
                   growth_rate_slope=self.growth_rate_slope)  # fmt: skip
        for k, value in enumerate(self.amplitude_coeffs, start=1):
            out[f"amplitude_q{k}_coeff"] = value
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}

    def units(self, model: Model) -> dict[str, str]:
        """The unit of each ``to_dict`` value ('' for dimensionless values, the model's
        key and the type): the parameters' from ``model`` (the one it was computed
        for), the results' RESULT_UNITS, the amplitude coefficients AMPLITUDE_UNIT."""
        units = {name: model.spec(name).unit for name in self.parameters}
        units.update(RESULT_UNITS)
        units.update({f"amplitude_q{k}_coeff": AMPLITUDE_UNIT for k in range(1, len(self.amplitude_coeffs) + 1)})
        return {key: units.get(key, "") for key in self.to_dict()}

    def predicted_amplitude(self, lam: float | np.ndarray) -> np.ndarray:
        """Predicted limit-cycle amplitudes of q1..qN (N, *lam.shape) in rad at the
        loads ``lam``: coeff sqrt(lam - lam_cr) above lam_cr, 0 at or below it (the
        equilibrium attracts), NaN everywhere unless the bifurcation is
        supercritical. Valid to leading order as lam -> lam_cr+."""
        lam = np.asarray(lam, dtype=np.float64)
        coeffs = np.asarray(self.amplitude_coeffs, dtype=np.float64).reshape((-1,) + (1,) * lam.ndim)
        if self.type != "supercritical":
            return np.full((coeffs.shape[0],) + lam.shape, np.nan)
        return coeffs * np.sqrt(np.maximum(lam - self.lam_cr, 0.0))


# --------------------------------------------------------------------------- forms


def _point(model: Model, lam: float, fixed: dict) -> dict[str, float]:
    """Every parameter of the model as a float (defaults for what is not fixed)."""
    params = model.batch(lam=lam, **fixed)
    if len(params) != 1:
        raise ValueError("a Hopf point takes scalar parameter values")
    return {name: float(getattr(params, name)[0]) for name in model.parameter_names}


def _taylor_forms(model: Model, point: dict[str, float]) -> tuple[np.ndarray, Form, Form]:
    """A, B, C at y = 0 exactly, from the generated Taylor pieces (module docstring)."""
    params = model.batch(**point)
    mass0 = model.linear_matrices(params)[0][0]
    a = model.jacobian(params)[0]
    dof = model.n_dof

    def series(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a2(y), a3(y)): the quadratic and cubic parts of the accelerations."""
        (m1, m2), (f1, f2, f3) = model.taylor(np.asarray(y, dtype=np.complex128), point)
        m1, m2 = np.array(m1, dtype=np.complex128), np.array(m2, dtype=np.complex128)
        f1, f2, f3 = (np.array(f, dtype=np.complex128) for f in (f1, f2, f3))
        a1 = np.linalg.solve(mass0, f1)
        a2 = np.linalg.solve(mass0, f2 - m1 @ a1)
        a3 = np.linalg.solve(mass0, f3 - m1 @ a2 - m2 @ a1)
        return a2, a3

    def field_part(y: np.ndarray, order: int) -> np.ndarray:
        return series(y)[order - 2]

    def lift(acc: np.ndarray) -> np.ndarray:
        return np.concatenate([np.zeros(dof, dtype=acc.dtype), acc])

    def bilinear(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x), np.asarray(y)
        return lift(field_part(x + y, 2) - field_part(x, 2) - field_part(y, 2))

    def trilinear(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        x, y, z = np.asarray(x), np.asarray(y), np.asarray(z)
        g = lambda u: field_part(u, 3)  # noqa: E731
        return lift(g(x + y + z) - g(x + y) - g(x + z) - g(y + z) + g(x) + g(y) + g(z))

    return a, bilinear, trilinear


def _richardson(levels: list[np.ndarray]) -> np.ndarray:
    """Extrapolate estimates at steps h, h/2, h/4, ... whose error is even in h."""
    table = list(levels)
    for order in range(1, len(levels)):
        factor = 4.0**order
        pairs = zip(table[:-1], table[1:], strict=True)
        table = [(factor * fine - coarse) / (factor - 1.0) for coarse, fine in pairs]
    return table[0]


def _numeric_forms(model: Model, point: dict[str, float]) -> tuple[np.ndarray, Form, Form]:
    """A, B, C of G at y = 0 by central differences of ``Model.derivative``.

    Along scaled state axes u_j = sigma_j e_j (sigma = 1 for q, sqrt(c) for v, so the
    steps respect the time scale) the tensors are, for step h,

        D G[u_j]           ~ (G(h u_j) - G(-h u_j)) / (2 h)
        D2G[u_j, u_k]      ~ 1/(4 h^2) sum_{s in {-1,1}^2} s1 s2 G(h (s1 u_j + s2 u_k))
        D3G[u_j, u_k, u_l] ~ 1/(8 h^3) sum_{s in {-1,1}^3} s1 s2 s3 G(h (s1 u_j + s2 u_k + s3 u_l))

    each with an error even in h (O(h^2)), removed by Richardson over FD_LEVELS steps
    h = FD_STEP 2^-k; the forms on complex vectors are the tensor contractions.
    """
    size = 2 * model.n_dof
    base = model.batch(**point)
    rate = float(rate_scale(model, base)[0])
    sigma = np.array([1.0] * model.n_dof + [rate] * model.n_dof)
    basis = np.diag(sigma)
    signs1 = np.array([[1.0], [-1.0]])
    signs2 = np.array([(a, b) for a in (1.0, -1.0) for b in (1.0, -1.0)])
    signs3 = np.array([(a, b, e) for a in (1.0, -1.0) for b in (1.0, -1.0) for e in (1.0, -1.0)])
    index1 = [(j,) for j in range(size)]
    index2 = [(j, k) for j in range(size) for k in range(size)]
    index3 = [(j, k, m) for j in range(size) for k in range(size) for m in range(size)]

    def evaluate(points: np.ndarray) -> np.ndarray:  # points (P, 2N) -> G (P, 2N)
        params = model.batch(n=points.shape[0], **point)
        return model.derivative(params, np.ascontiguousarray(points.T)).T

    def tensor(indices: list[tuple[int, ...]], signs: np.ndarray, h: float) -> np.ndarray:
        order = signs.shape[1]
        points = np.array([h * (s @ basis[list(idx)]) for idx in indices for s in signs])
        values = evaluate(points).reshape(len(indices), len(signs), size)
        weights = np.prod(signs, axis=1)
        result = np.einsum("s,nsi->ni", weights, values) / (len(signs) * h**order)
        return result.reshape((size,) * order + (size,))  # (j, k, ..., i)

    steps = [FD_STEP * 0.5**k for k in range(int(FD_LEVELS))]
    jac = _richardson([tensor(index1, signs1, h) for h in steps])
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
    model: Model, lam: float, method: str = "analytic", **fixed: float
) -> tuple[np.ndarray, Form, Form]:
    """The Jacobian A (2N, 2N, 1/s units) and the second / third derivative forms
    B(x, y), C(x, y, z) (complex 2N-vectors in, 2N-vector out) of the vector field
    at y = 0 for the load ``lam`` and the ``fixed`` parameters, by ``method``
    'analytic' (generated Taylor pieces) or 'numeric' (finite differences)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {METHODS}")
    check_parameters(model, {"lam": lam, **fixed})
    point = _point(model, lam, fixed)
    return (_taylor_forms if method == "analytic" else _numeric_forms)(model, point)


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


def _critical_real_part(model: Model, fixed: dict, lam: float, omega: float) -> float:
    s = eigenvalues(model, model.batch(lam=lam, **fixed))[0]
    return float(s[np.argmin(np.abs(s - 1j * omega))].real)


def transversality(model: Model, lam_cr: float, omega: float, **fixed: float) -> float:
    """d(Re s)/d lam (1/s) of the critical eigenvalue at lam_cr: central differences
    of step h = SLOPE_STEP max(lam_cr, 1) and h / 2, Richardson-extrapolated (error O(h^4))."""
    step = SLOPE_STEP * max(abs(lam_cr), 1.0)
    estimates = []
    for h in (step, 0.5 * step):
        upper = _critical_real_part(model, fixed, lam_cr + h, omega)
        lower = _critical_real_part(model, fixed, lam_cr - h, omega)
        estimates.append(np.array((upper - lower) / (2.0 * h)))
    return float(_richardson(estimates))


def hopf_point(model: Model, method: str = "analytic", **fixed: float) -> HopfPoint:
    """The Hopf bifurcation of q = 0 at the critical load of the parameter point
    ``fixed`` (any of the model's parameters but lam, scalars; defaults otherwise).

    Raises ValueError without damping (C = 0: q = 0 then loses stability by a Krein
    collision of two frequencies, a double pair +-i omega, not a Hopf point), for a
    damping value outside its range, when no critical load exists (unstable already
    at lam = 0 or stable over the searched range) or when stability is lost through a
    real eigenvalue (divergence).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {METHODS}")
    names = damping_names(model)
    # Finite and in range before any numerics (ParameterError); a damping value that is
    # not > 0 (zero, negative, NaN) gets the Krein message below instead.
    positive = {k: v for k, v in fixed.items() if k in names and np.all(np.asarray(v, dtype=float) > 0)}
    check_parameters(model, {**{k: v for k, v in fixed.items() if k not in names}, **positive})
    point = _point(model, 0.0, fixed)
    bad = [n for n in names if not model.spec(n).admits(point[n])]
    base = model.batch(**point)
    if bad or undamped_points(model, base)[0]:
        shown = ", ".join(f"{n}={point[n]!r}" for n in names)
        raise ValueError(
            f"the damping ({shown}) must be > 0 for a Hopf point: without damping q = 0 loses stability "
            "by a Krein collision (two frequencies merge), not by a simple pair crossing the axis"
        )
    fixed = {k: v for k, v in point.items() if k != "lam"}
    lam, kind = critical_load(model, **fixed)
    lam_cr = float(lam[0])
    if kind[0] == "unresolved":
        shown = ", ".join(f"{n}={point[n]!r}" for n in names)
        raise ValueError(
            f"the damping ({shown}) is below what float64 eigenvalues resolve (linear.RESOLVED_DAMPING); allowed: "
            "a damping ratio of at least that (boundary --limit gives the vanishing-damping load)"
        )
    if not np.isfinite(lam_cr):
        shown = ", ".join(f"{k}={v:g}" for k, v in fixed.items())
        raise ValueError(
            f"no flutter load for {shown}: q = 0 is stable at no load of the searched range or stays stable over it"
        )
    if kind[0] != "flutter":
        raise ValueError(f"stability is lost by {kind[0]} at lam_cr={lam_cr} (a real eigenvalue): no Hopf point")
    a, bilinear, trilinear = derivative_forms(model, lam_cr, method, **fixed)
    s = critical_eigenvectors(model.jacobian(model.batch(lam=lam_cr, **fixed))[0])[0]
    scale = float(rate_scale(model, base)[0])
    if abs(s.imag) <= REAL_EIGENVALUE * scale or abs(s.real) > AXIS_TOLERANCE * abs(s):
        raise ValueError(f"stability is not lost through a complex pair at lam_cr={lam_cr} (s = {s}): no Hopf point")
    l1, omega, q = first_lyapunov_coefficient(a, bilinear, trilinear)
    slope = transversality(model, lam_cr, omega, **fixed)
    if abs(l1) <= DEGENERATE_L1:
        kind_of = "degenerate"
    else:
        kind_of = "supercritical" if l1 < 0 else "subcritical"
    dof = model.n_dof
    if kind_of == "supercritical" and slope > 0:
        radius = math.sqrt(-slope / (omega * l1))  # |z| per sqrt(lam - lam_cr)
        coeffs = tuple(float(2.0 * abs(q[k]) * radius) for k in range(dof))
    else:
        coeffs = (math.nan,) * dof
    return HopfPoint(
        model=model.key,
        parameters=fixed,
        lam_cr=lam_cr,
        omega=omega,
        l1=l1,
        type=kind_of,
        growth_rate_slope=slope,
        amplitude_coeffs=coeffs,
    )
