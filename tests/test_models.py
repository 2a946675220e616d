"""The models package: derivation against model.md, chain N = 2 = ziegler, energy
balance, the cubic truncation, the generated-code cache."""

from __future__ import annotations

import numpy as np
import pytest
import sympy
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from pipeline.models import MODEL_NAMES, get_model
from pipeline.models.derive import homogeneous_parts, truncate

RNG = np.random.default_rng(20261214)


def _random_ziegler_point(n: int, gravity: bool = True) -> dict[str, np.ndarray]:
    return {
        "lam": RNG.uniform(0, 6, n),
        "mu": RNG.uniform(0, 2, n),
        "c": RNG.uniform(0.3, 4, n),
        "kappa": RNG.uniform(0.2, 3, n),
        "beta": RNG.uniform(0, 3, n),
        "gamma": RNG.uniform(-1, 1, n) if gravity else np.zeros(n),
    }


def model_md_accelerations(variant: str, p: dict[str, np.ndarray], y: np.ndarray) -> np.ndarray:
    """The two-bar equations exactly as model.md's table prints them, solved per run:
    M q'' + h + mu D q' + c K q - gamma G g(q) = lam c f(q)."""
    q1, q2, v1, v2 = y
    d = q1 - q2
    if variant == "exact":
        m12, s, f1, g = np.cos(d), np.sin(d), np.sin(d), (np.sin(q1), np.sin(q2))
    else:
        m12, s, f1, g = 1 - d**2 / 2, d, d - d**3 / 6, (q1, q2)
    lam, mu, c, kappa, beta, gamma = (p[k] for k in ("lam", "mu", "c", "kappa", "beta", "gamma"))
    out = np.empty((2, q1.size))
    for i in range(q1.size):
        mass = np.array([[3, m12[i]], [m12[i], 1]])
        damping = np.array([[1 + beta[i], -beta[i]], [-beta[i], beta[i]]])
        stiffness = np.array([[1 + kappa[i], -kappa[i]], [-kappa[i], kappa[i]]])
        h = np.array([s[i] * v2[i] ** 2, -s[i] * v1[i] ** 2])
        rhs = (lam[i] * c[i] * np.array([f1[i], 0.0]) - h - mu[i] * damping @ np.array([v1[i], v2[i]])
               - c[i] * stiffness @ np.array([q1[i], q2[i]]) + gamma[i] * np.array([3 * g[0][i], g[1][i]]))  # fmt: skip
        out[:, i] = np.linalg.solve(mass, rhs)
    return out


@pytest.mark.parametrize("variant", ["exact", "cubic"])
def test_ziegler_derivation_matches_model_md(variant):
    model = get_model("ziegler", variant)
    # The cubic column of model.md prints g(q) = q (linear gravity): compare it at gamma = 0,
    # and its consistent third-order gravity separately below.
    p = _random_ziegler_point(40, gravity=variant == "exact")
    y = RNG.uniform(-1.2, 1.2, (4, 40))
    got = model.accelerations(model.batch(**p), y)
    np.testing.assert_allclose(got, model_md_accelerations(variant, p, y), rtol=1e-12, atol=1e-12)


def test_cubic_gravity_is_the_third_order_truncation_of_the_exact_one():
    exact, cubic = get_model("ziegler", "exact"), get_model("ziegler", "cubic")
    p = _random_ziegler_point(20)
    scale = 1e-2  # near q = 0 the two agree to fourth order in the state
    y = RNG.uniform(-1, 1, (4, 20)) * scale
    difference = exact.accelerations(exact.batch(**p), y) - cubic.accelerations(cubic.batch(**p), y)
    assert np.max(np.abs(difference)) < 50 * scale**5


@pytest.mark.parametrize("variant", ["exact", "cubic"])
def test_chain_with_two_links_is_ziegler(variant):
    ziegler, chain = get_model("ziegler", variant), get_model("chain", variant, 2)
    p = _random_ziegler_point(50)
    y = RNG.uniform(-1.5, 1.5, (4, 50))
    np.testing.assert_allclose(
        chain.accelerations(chain.batch(**p), y), ziegler.accelerations(ziegler.batch(**p), y), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(chain.energy(chain.batch(**p), y), ziegler.energy(ziegler.batch(**p), y), rtol=1e-12)
    for a, b in zip(chain.linear_matrices(chain.batch(**p)), ziegler.linear_matrices(ziegler.batch(**p)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_linearisation_is_model_md_for_the_paper_case():
    model = get_model("ziegler")
    mass, damping, stiffness, symmetric = (m[0] for m in model.linear_matrices(model.batch(lam=2.0, mu=0.3, c=1.5)))
    np.testing.assert_array_equal(mass, [[3, 1], [1, 1]])
    np.testing.assert_allclose(damping, 0.3 * np.array([[2, -1], [-1, 1]]))
    np.testing.assert_allclose(stiffness, 1.5 * (np.array([[2, -1], [-1, 1]]) - 2.0 * np.array([[1, -1], [0, 0]])))
    np.testing.assert_allclose(symmetric, 1.5 * np.array([[2, -1], [-1, 1]]))


def _energy_rate(model, params, y, h=1e-6):
    """dH/dt along the flow, by a central difference of H along the vector field."""
    f = model.derivative(params, y)
    return (model.energy(params, y + h * f) - model.energy(params, y - h * f)) / (2 * h)


@pytest.mark.parametrize("n_links", [1, 3, 6])
@pytest.mark.parametrize("variant", ["exact", "cubic"])
def test_chain_conserves_energy_without_damping_load_and_gravity(n_links, variant):
    model = get_model("chain", variant, n_links)
    free = {"c": RNG.uniform(0.5, 3, 8), "kappa": RNG.uniform(0.5, 2, 8), "tip_mass": RNG.uniform(0, 1, 8),
            "tip_inertia": RNG.uniform(0, 0.1, 8)}  # fmt: skip
    params = model.batch(n=8, lam=0.0, mu=0.0, eta=0.0, gamma=0.0, **free)
    y = RNG.uniform(-0.4, 0.4, (2 * n_links, 8))
    scale = np.abs(model.energy(params, y)).max()
    assert np.max(np.abs(_energy_rate(model, params, y))) < 1e-7 * scale


@pytest.mark.parametrize("n_links", [2, 4])
def test_chain_with_gravity_conserves_energy_and_damping_dissipates_twice_rayleigh(n_links):
    model = get_model("chain", "exact", n_links)
    y = RNG.uniform(-0.5, 0.5, (2 * n_links, 6))
    conservative = model.batch(n=6, lam=0.0, mu=0.0, gamma=RNG.uniform(-1, 1, 6))
    assert np.max(np.abs(_energy_rate(model, conservative, y))) < 1e-7
    # With damping and no load: dH/dt = -2 R (Rayleigh), R from the model's own statement.
    damped = model.batch(n=6, lam=0.0, mu=RNG.uniform(0.1, 1, 6), eta=RNG.uniform(0, 0.5, 6), beta=0.7)
    lagrangian = model.lagrangian
    rayleigh = sympy.lambdify(
        [*lagrangian.coordinates, *lagrangian.velocities, *lagrangian.parameters.values()], lagrangian.dissipation
    )
    r = rayleigh(*y, *damped.arrays(model.parameter_names))
    np.testing.assert_allclose(_energy_rate(model, damped, y), -2 * r, rtol=1e-6, atol=1e-9)


def test_rk4_converges_at_fourth_order_on_a_five_link_chain():
    from pipeline.engines.numpy_engine import rk_step

    model = get_model("chain", "exact", 5)
    params = model.batch(lam=0.5, mu=0.05)
    y0 = model.initial_state(1, q1_0=0.3, q3_0=-0.2, v5_0=0.1)
    t_end = 2.0
    reference = solve_ivp(lambda t, y: model.derivative(params, y[:, None])[:, 0], (0, t_end), y0[:, 0],
                          method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]  # fmt: skip
    errors, steps = [], [0.1, 0.05, 0.025]
    for dt in steps:
        y = y0.copy()
        for _ in range(round(t_end / dt)):
            y = rk_step(model, params, y, np.array([dt]))
        errors.append(np.max(np.abs(y[:, 0] - reference)))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert 3.7 < slope < 4.3, (errors, slope)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.integers(0, 3))
def test_truncate_keeps_the_taylor_polynomial(a, b, order):
    x, y, t = sympy.symbols("x y t")
    expr = sympy.sin(x - 2 * y) * sympy.cos(y) + x**2 * y
    poly = truncate(expr, (x, y), order)
    reference = sympy.series(expr.subs({x: t * x, y: t * y}), t, 0, order + 1).removeO().subs(t, 1)
    assert abs(float((poly - reference).subs({x: a, y: b}))) < 1e-12


def test_homogeneous_parts_sum_to_the_truncation():
    q = sympy.symbols("q1 q2")
    expr = sympy.cos(q[0] - q[1]) + q[0] * sympy.sin(q[1])
    parts = homogeneous_parts(expr, q, 4)
    assert parts[0] == 1 and parts[1] == 0
    assert sympy.expand(parts[2] - (q[0] * q[1] - (q[0] - q[1]) ** 2 / 2)) == 0


def test_registry_and_metadata():
    assert set(MODEL_NAMES) == {"ziegler", "chain"}
    chain = get_model("chain", "cubic", 3)
    assert chain.key == "chain3-cubic"
    assert chain.coordinate_names == ("q1", "q2", "q3")
    assert chain.initial_names == ("q1_0", "q2_0", "q3_0", "v1_0", "v2_0", "v3_0")
    assert {"eta", "tip_mass", "tip_inertia"} <= set(chain.parameter_names)
    assert get_model("ziegler").key == "ziegler-cubic"
    with pytest.raises(ValueError, match="n_links"):
        get_model("chain", "exact", 0)
    with pytest.raises(ValueError, match="unknown model"):
        get_model("beck")
    with pytest.raises(ValueError, match="variant"):
        get_model("ziegler", "quintic")


def test_models_pickle_by_name():
    import pickle

    model = get_model("chain", "exact", 4)
    assert pickle.loads(pickle.dumps(model)) is model


def test_generated_code_is_cached_and_a_damaged_file_is_regenerated(tmp_path, monkeypatch):
    import sys

    from pipeline.models import codecache

    monkeypatch.setenv("PIPELINE_CACHE_DIR", str(tmp_path))
    codecache.cache_root.cache_clear()
    try:
        calls = []

        def source() -> str:
            calls.append(1)
            return "VALUE = 42\n"

        module = codecache.generated_module("probe-abc", source)
        assert module.VALUE == 42 and calls == [1]
        del sys.modules[module.__name__]
        assert codecache.generated_module("probe-abc", source).VALUE == 42 and calls == [1]  # from disk
        del sys.modules[module.__name__]
        (tmp_path / "models" / "probe-abc.py").write_text("VALUE = (")  # damaged
        assert codecache.generated_module("probe-abc", source).VALUE == 42 and calls == [1, 1]
        del sys.modules[module.__name__]
        # Valid Python that is not what was written (truncated, edited): the seal fails.
        cached = tmp_path / "models" / "probe-abc.py"
        cached.write_text(cached.read_text().replace("42", "43"))
        assert codecache.generated_module("probe-abc", source).VALUE == 42 and calls == [1, 1, 1]
        del sys.modules[module.__name__]
    finally:
        codecache.cache_root.cache_clear()


def test_a_model_added_as_the_docs_say_is_derived_and_runs():
    """docs/adding_a_model.md: a module with parameters and energies, registered."""
    import pickle

    from models_example import pendulum

    from pipeline.models import register_model, unregister_model

    register_model(pendulum)
    try:
        model = get_model("pendulum", "exact")
        assert model.key == "pendulum-exact" and model.initial_names == ("q1_0", "v1_0")
        params = model.batch(n=3, c=2.0, gamma=np.array([0.0, 0.5, 3.0]), lam=1.5, alpha=0.8, mu=0.0)
        # Linear frequency^2 = c - gamma - lam c (1 - alpha): divergence once it is negative.
        mass, _, stiffness, _ = model.linear_matrices(params)
        np.testing.assert_allclose(stiffness[:, 0, 0] / mass[:, 0, 0], 2.0 - params.gamma - 1.5 * 2.0 * 0.2)
        y = np.array([[0.3, 0.3, 0.3], [0.0, 0.0, 0.0]])
        expected = -2.0 * 0.3 + params.gamma * np.sin(0.3) + 1.5 * 2.0 * np.sin(0.2 * 0.3)
        np.testing.assert_allclose(model.accelerations(params, y)[0], expected, rtol=1e-13)
        assert pickle.loads(pickle.dumps(model)) is model  # a worker can rebuild it
    finally:
        unregister_model("pendulum")


# ---------------------------------------------------------------- compact printing


def _rate_ops(model) -> int:
    """sympy.count_ops of the printed rate (units, common subexpressions, mass, forcing)."""
    from pipeline.models import codegen

    assignments, reduced = codegen.rate_program(codegen.KernelExpressions(model.equations))
    return sum(sympy.count_ops(value) for _, value in assignments) + sum(sympy.count_ops(e) for e in reduced)


def test_linear_trig_arguments_stay_units_through_the_cubic_truncation():
    eq = get_model("ziegler", "cubic").equations
    q1, q2 = eq.lagrangian.coordinates
    ((unit, form),) = eq.arguments
    assert sympy.expand(form - (q1 - q2)) == 0
    # F and M are polynomials in the unit (d - d^3/6, 1 - d^2/2), not expanded in q1, q2...
    assert eq.compact_mass[0, 1] == 1 - unit**2 / 2
    assert eq.compact_forcing[0].has(unit**3) and not eq.compact_forcing[0].has(q2**3)
    # ...and with the unit substituted back they are the equations in q.
    for compact, full in zip(eq.compact_forcing, eq.forcing, strict=True):
        assert sympy.expand(compact.subs(unit, form) - full) == 0


@pytest.mark.parametrize("n_links", [2, 3])
def test_cubic_equations_are_the_third_order_truncation_of_the_exact_ones(n_links):
    exact, cubic = get_model("chain", "exact", n_links).equations, get_model("chain", "cubic", n_links).equations
    q, state = exact.lagrangian.coordinates, exact.state
    for i in range(n_links):
        assert sympy.expand(truncate(exact.forcing[i], state, 3) - cubic.forcing[i]) == 0
        for j in range(n_links):
            assert sympy.expand(truncate(exact.mass[i, j], q, 2) - cubic.mass[i, j]) == 0


def test_chain_mass_matrix_uses_the_angle_differences():
    """cos q_i cos q_j + sin q_i sin q_j is cos(q_i - q_j), and sin^2 + cos^2 = 1."""
    exact, cubic = get_model("chain", "exact", 3).equations, get_model("chain", "cubic", 3).equations
    assert all(not exact.mass[i, i].has(sympy.sin, sympy.cos) for i in range(3))
    assert len(cubic.arguments) == 3  # q1 - q2, q1 - q3, q2 - q3


@pytest.mark.parametrize(
    ("name", "variant", "n_links", "most"),
    [("ziegler", "cubic", None, 36), ("ziegler", "exact", None, 32), ("chain", "cubic", 3, 95),
     ("chain", "exact", 3, 120), ("chain", "cubic", 5, 240), ("chain", "exact", 5, 300)],
)  # fmt: skip
def test_printed_rate_stays_compact(name, variant, n_links, most):
    """Regression guard on the printed rate's size (before the units and the state
    factoring: 46, 31, 149, 154, 386, 379)."""
    assert _rate_ops(get_model(name, variant, n_links)) <= most


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, 3), st.integers(0, 3), st.integers(0, 2), st.integers(0, 2)), max_size=8))
def test_factor_state_keeps_the_polynomial(terms):
    from pipeline.models.codegen import factor_state

    x, y, z, k = sympy.symbols("x y z k")
    expr = sympy.Add(*[c * k * x**a * y**b * sympy.sin(z) ** e for c, a, b, e in terms])
    factored = factor_state(expr, {k})
    assert sympy.expand(factored - expr) == 0
    assert sympy.count_ops(factored) <= sympy.count_ops(sympy.expand(expr))


def test_numba_lane_source_is_cached_and_not_derived_again(tmp_path, monkeypatch):
    import sys

    from pipeline.models import codecache
    from pipeline.models.model import Model

    def forget_loaded() -> None:
        for name in [m for m in sys.modules if m.startswith("pipeline_generated_ziegler_cubic_lane")]:
            del sys.modules[name]

    monkeypatch.setenv("PIPELINE_CACHE_DIR", str(tmp_path))
    codecache.cache_root.cache_clear()
    forget_loaded()  # an earlier test may have loaded it from the real cache
    try:
        model = Model(get_model("ziegler", "cubic").definition, "cubic", 2)  # a fresh instance (nothing derived)
        first = model.numba_source()
        assert "def rate(" in first[0] and first[1] > 0
        assert list((tmp_path / "models").glob("ziegler-cubic-lane-*.py"))
        again = Model(model.definition, "cubic", 2)
        monkeypatch.setattr(Model, "equations", property(lambda self: pytest.fail("derived again")))
        forget_loaded()
        assert again.numba_source() == first
    finally:
        forget_loaded()
        codecache.cache_root.cache_clear()


def test_window_arithmetic_compiles_to_scalars_equal_to_numpy():
    numba = pytest.importorskip("numba")
    from pipeline.engines import windows

    boundary = numba.njit(windows.next_boundary)
    window = numba.njit(windows.window_of)
    steps, n_windows = np.arange(1, 400), 7
    for w in range(n_windows):
        expected = windows.next_boundary(np.full(steps.size, w), steps, n_windows)
        got = [boundary(w, int(s), n_windows) for s in steps]
        assert all(isinstance(g, int) for g in got)
        np.testing.assert_array_equal(got, expected)
    assert window(5, 10, 3) == windows.window_of(5, 10, 3)
    assert windows.next_boundary(n_windows - 1, 10, n_windows) == windows.NEVER


def test_cubic_mass_matrix_singularity_gives_nan_accelerations_and_an_escape():
    """model.md: det M = 3 - m12^2 of the cubic two-bar model vanishes at
    |q1 - q2| = sqrt(2 (1 + sqrt 3)) ~ 2.34 rad. Beyond it the model is meaningless:
    the accelerations are NaN (both kernels), and a run started there escapes at
    once; the exact model, whose M never turns singular, stays finite."""
    from pipeline.engines.registry import get_engine
    from pipeline.engines.request import ObservationRequest
    from pipeline.engines.schedule import Schedule

    singular = np.sqrt(2 * (1 + np.sqrt(3)))
    cubic, exact = get_model(name="ziegler", variant="cubic"), get_model(name="ziegler", variant="exact")
    differences = np.array([singular - 0.01, singular + 0.01])
    y = np.array([differences / 2, -differences / 2, np.zeros(2), np.zeros(2)])
    params = cubic.batch(2, lam=1.0, mu=0.1)
    accelerations = cubic.accelerations(params, y)
    assert np.isfinite(accelerations[:, 0]).all() and np.isnan(accelerations[:, 1]).all()
    assert np.isfinite(exact.accelerations(exact.batch(2, lam=1.0, mu=0.1), y)).all()
    request = ObservationRequest(4, 0.1, 0.5, 10.0)
    for engine in ("numpy", "numba"):
        observed = get_engine(engine)(cubic, params, y, Schedule.from_step(1.0, 0.01), request)
        assert np.isfinite(observed["escape_time"][1]) and observed["escape_time"][1] <= 0.01 + 1e-12, engine


def test_an_unwritable_cache_directory_falls_back_with_one_line(tmp_path, monkeypatch, capsys):
    from pipeline.models import codecache

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("PIPELINE_CACHE_DIR", str(blocker / "below"))  # a directory cannot be made under a file
    codecache.cache_root.cache_clear()
    try:
        root = codecache.cache_root()
        assert "not writable" in capsys.readouterr().err
        assert root.parent.name.startswith("pipeline-") and codecache._writable(root)
    finally:
        codecache.cache_root.cache_clear()


def _numpy_accelerations_printed(model, expand: bool, params, y) -> tuple[np.ndarray, str]:
    """The numpy kernel of ``model`` printed with codegen.EXPAND_UNIT_TRIG = expand (not
    cached), evaluated at (params, y), and its source."""
    from printed_kernels import printed_accelerations

    return printed_accelerations(model, params, y, EXPAND_UNIT_TRIG=expand)


@pytest.mark.parametrize("n_links", [3, 4])
def test_exact_chain_follower_force_reuses_the_links_sines_and_cosines(n_links):
    """sin(q_j - q_N) = sin q_j cos q_N - cos q_j sin q_N (sympy's expand_trig, applied
    by codegen): 2N sin/cos calls per evaluation, not 3N - 1, and the same accelerations."""
    model = get_model("chain", "exact", n_links)
    lane, _ = model.numba_source()
    rate = lane[lane.index("def rate(") :]  # after lane_trig's definitions
    assert rate.count("lane_sincos(") == n_links and "lane_sin(" not in rate and "lane_cos(" not in rate
    params = model.batch(n=30, lam=RNG.uniform(0, 3, 30), mu=RNG.uniform(0, 1, 30), gamma=RNG.uniform(-1, 1, 30),
                         eta=0.2, tip_mass=0.3)  # fmt: skip
    y = RNG.uniform(-1.5, 1.5, (2 * n_links, 30))
    before, old = _numpy_accelerations_printed(model, False, params, y)
    after, new = _numpy_accelerations_printed(model, True, params, y)

    def sines(source: str) -> int:  # in accelerations(), not energy()
        return source[source.index("def accelerations") : source.index("def energy")].count("numpy.sin(")

    assert sines(old) == 2 * n_links - 1 and sines(new) == n_links
    np.testing.assert_allclose(after, before, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.accelerations(params, y), after, rtol=1e-12, atol=1e-12)


def test_unit_trig_is_kept_where_expanding_it_would_add_calls():
    """The two-bar column's sin(q1 - q2), cos(q1 - q2) stay (it has no cos q_i to reuse)."""
    from pipeline.models.codegen import expand_unit_trig

    eq = get_model("ziegler", "exact").equations
    exprs = list(eq.compact_mass) + list(eq.compact_forcing)
    assert expand_unit_trig(exprs, eq.arguments) == exprs
    q1, q2 = sympy.symbols("q1 q2", real=True)
    ((unit, form),) = eq.arguments
    # With sin and cos of both coordinates present, sin u is rewritten from them.
    rewritten = expand_unit_trig([sympy.sin(unit) + sympy.sin(q1) * sympy.cos(q2) + sympy.cos(q1) * sympy.sin(q2)],
                                 eq.arguments)  # fmt: skip
    assert not rewritten[0].has(unit)
    assert sympy.simplify(rewritten[0] - sympy.sin(form) - sympy.sin(q1 + q2)) == 0


def _numpy_accelerations(model, params, y, structured_from: int | None) -> np.ndarray:
    """The numpy kernel of ``model`` printed (not cached) with the structured solve
    from ``structured_from`` links on (None: the dense solve), evaluated at y."""
    from printed_kernels import printed_accelerations

    accelerations, source = printed_accelerations(model, params, y, STRUCTURED_SOLVE_MIN=structured_from)
    structured = "solve_cosine(" in source.split("def energy")[0]
    assert structured == (structured_from is not None and model.n_dof >= structured_from)
    return accelerations


@pytest.mark.parametrize("n_links", [5, 6])
def test_the_linear_time_solve_is_the_dense_solve(n_links):
    """M_ij = M0_ij cos(q_i - q_j) with M0^-1 tridiagonal (the exact chain, with a tip
    mass and inertia, at large angles): runtime.solve_cosine with the kernel's
    closed-form alpha (its last per-run constants) solves M a = F as the dense solve
    of the derived M does, to 1e-12 relative (both are ~1e-14 off a 40-digit solve
    at these states)."""
    from pipeline.models import codegen
    from pipeline.models.runtime import solve_cosine

    model = get_model("chain", "exact", n_links)
    eq = model.equations
    assert codegen.has_cosine_structure(eq)
    size = 20
    params = model.batch(n=size, kappa=RNG.uniform(0.5, 2, size), tip_mass=RNG.uniform(0, 2, size),
                         tip_inertia=RNG.uniform(0, 0.3, size))  # fmt: skip
    q, f = RNG.uniform(-2, 2, (n_links, size)), RNG.uniform(-10, 10, (n_links, size))
    alpha_names = [f"ad{i}" for i in range(n_links)] + [f"au{i}" for i in range(n_links - 1)]
    assert model.kernel.CONSTANTS[-(2 * n_links - 1) :] == tuple(alpha_names)
    alpha = [np.broadcast_to(v, (size,)) for v in model.constants(params)[-(2 * n_links - 1) :]]
    got = np.array(solve_cosine(alpha[:n_links], alpha[n_links:], list(np.cos(q)), list(np.sin(q)), list(f)))
    mass = sympy.lambdify([*eq.lagrangian.coordinates, *eq.lagrangian.parameters.values()], eq.mass, "numpy")
    values = [np.broadcast_to(v, (size,)) for v in params.arrays(model.parameter_names)]
    for k in range(size):
        dense = np.linalg.solve(np.array(mass(*q[:, k], *[v[k] for v in values]), dtype=float), f[:, k])
        np.testing.assert_allclose(got[:, k], dense, rtol=0, atol=1e-12 * np.abs(dense).max())


@pytest.mark.slow  # prints a 7-link kernel twice: 2.8 s
def test_the_exact_chain_kernel_solves_in_linear_time():
    """The shipped kernels of the exact chain from STRUCTURED_SOLVE_CROSSOVER links on
    never form M (no LDL^T), and give the dense kernel's accelerations: to 1e-11 of
    the largest (4e-13 seen), the forcing being summed in another order (rounding of
    terms ~100 x |F| at these states, amplified by cond(M) ~ 1e3) at |q|, |v| <= 1.5,
    light tips (tip_mass <= 2; heavy tips: tests/test_structured_solve.py)."""
    from pipeline.models import codegen

    model = get_model("chain", "exact", 7)
    lane = model.numba_source()[0]
    assert "ldl_solve(" not in lane and "scratch[" not in lane and "solve_cosine" not in lane
    params = model.batch(n=40, lam=RNG.uniform(0, 3, 40), mu=RNG.uniform(0, 1, 40), gamma=RNG.uniform(-1, 1, 40),
                         eta=0.2, kappa=RNG.uniform(0.5, 2, 40), tip_mass=RNG.uniform(0, 2, 40),
                         tip_inertia=RNG.uniform(0, 0.3, 40))  # fmt: skip
    y = RNG.uniform(-1.5, 1.5, (14, 40))
    dense = _numpy_accelerations(model, params, y, None)
    structured = _numpy_accelerations(model, params, y, codegen.STRUCTURED_SOLVE_CROSSOVER)
    np.testing.assert_allclose(structured, dense, rtol=0, atol=1e-11 * np.abs(dense).max())
    np.testing.assert_allclose(model.accelerations(params, y), structured, rtol=0, atol=0)


def test_the_structured_solve_is_used_only_where_it_holds_and_pays():
    from pipeline.models import codegen

    assert codegen.STRUCTURED_SOLVE_MIN == codegen.STRUCTURED_SOLVE_CROSSOVER  # on by default
    assert not codegen.has_cosine_structure(get_model("chain", "cubic", 5).equations)  # 1 - (q_i - q_j)^2 / 2
    assert not codegen.KernelExpressions(get_model("chain", "cubic", 5).equations).structured
    assert not codegen.KernelExpressions(get_model("chain", "exact", 4).equations).structured  # below the crossover
    assert codegen.KernelExpressions(get_model("chain", "exact", 5).equations).structured


def test_traced_lines_print_the_arithmetic_of_a_helper():
    from pipeline.models.codegen import traced_lines

    lines, results = traced_lines(lambda a, b: [a[0] * b[0] + 2.0, 1.0 / (a[0] - b[0])], ["p"], ["q"])
    namespace = {"p": 3.0, "q": 0.5}
    exec("\n".join(lines), namespace)
    assert [namespace[name] for name in results] == [3.0 * 0.5 + 2.0, 1.0 / 2.5]
