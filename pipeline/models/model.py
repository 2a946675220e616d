"""A model ready to compute with: its metadata and the code generated from its Lagrangian.

``Model`` is what the rest of the package sees. It names the coordinates, the
parameters (with units, defaults and ranges) and the initial-state fields, and it
evaluates the generated numpy functions on batches: accelerations, the first-order
vector field, the energy, the linearisation at q = 0 and its Jacobian. It also
hands the engines the generated numba lane code. The symbolic derivation runs only
when a generated file is missing from the cache (``pipeline.models.codecache``).

State arrays are struct-of-arrays: y has shape (2N, n), rows q1..qN (rad), then
v1..vN (rad/s), one column per trajectory.
"""

from __future__ import annotations

import inspect
import sys
from dataclasses import dataclass
from functools import cached_property, partial
from importlib.metadata import version
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from pipeline import __version__
from pipeline.models import codecache
from pipeline.models.parameters import ArrayLike, Parameters
from pipeline.models.spec import VARIANTS, ParameterSpec

if TYPE_CHECKING:  # sympy loads only when a generated file is missing
    from pipeline.models import derive


@dataclass(frozen=True)
class Definition:
    """A model as registered: its name, description, parameters, a function
    ``lagrangian(n_links)``, the initial state per n_links, and the allowed n_links."""

    name: str
    description: str
    parameters: tuple[ParameterSpec, ...]
    lagrangian: object  # Callable[[int], Lagrangian]
    initial: object  # Callable[[int], dict[str, float]]
    n_links_range: tuple[int, int]
    default_n_links: int
    source: Path  # the file that states it (its text enters the cache digest)


#: The files whose text makes the generated code (their digest names the cache files).
_CODE_FILES = tuple(
    Path(__file__).with_name(name)
    for name in ("derive.py", "codegen.py", "codecache.py", "model.py", "spec.py", "runtime.py", "lane_trig.py")
)
#: Their text, read once when this module is imported, not when a model is first
#: used: a source edited while a process runs must not give the code the process
#: still prints (imported before the edit) the digest of the edited file.
_CODE_TEXTS = tuple(path.read_bytes() for path in _CODE_FILES)


def _codegen():
    """The code printer, imported on demand (it imports sympy)."""
    from pipeline.models import codegen

    return codegen


#: The code printer's switches that a test or the bench may change at run time: their
#: values when a model's code is looked up enter its digest, so that code printed
#: under other switches is cached under another name, never mistaken for the default.
PRINTER_SETTINGS = (
    "STRUCTURED_SOLVE_MIN",
    "QUADRATIC_SOLVE_MIN",
    "STRUCTURED_FORCING_MIN",
    "EXPAND_UNIT_TRIG",
    "LANE_TRIG",
)


def _printer_settings() -> str:
    """'' while the switches are as the printer's source sets them (its text is in the
    digest already; an unimported printer has them so, and sympy is not imported to
    look), else their values."""
    codegen = sys.modules.get("pipeline.models.codegen")
    if codegen is None:
        return ""
    current = {name: getattr(codegen, name) for name in PRINTER_SETTINGS}
    return "" if current == codegen.PRINTER_DEFAULTS else repr(current)


class Model:
    """One variant of one model with a given number of links (see the module docstring)."""

    def __init__(self, definition: Definition, variant: str, n_links: int):
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; allowed: {VARIANTS}")
        low, high = definition.n_links_range
        if not low <= n_links <= high:
            raise ValueError(f"model {definition.name!r} takes n_links from {low} to {high}, got {n_links}")
        self.definition = definition
        self.name = definition.name
        self.variant = variant
        self.n_links = n_links
        self.n_dof = n_links
        self.parameters = definition.parameters
        self.parameter_names = tuple(spec.name for spec in definition.parameters)
        self.defaults = {spec.name: spec.default for spec in definition.parameters}
        self.coordinate_names = tuple(f"q{i}" for i in range(1, n_links + 1))
        self.rate_names = tuple(f"v{i}" for i in range(1, n_links + 1))
        self.state_names = self.coordinate_names + self.rate_names
        self.initial_names = tuple(f"{name}_0" for name in self.state_names)
        self.initial_defaults = dict(definition.initial(n_links))
        fixed_links = low == high
        self.key = f"{self.name}-{variant}" if fixed_links else f"{self.name}{n_links}-{variant}"

    def __repr__(self) -> str:
        return f"Model({self.key!r})"

    def __reduce__(self):
        # Unpickled in a worker, a model is the worker's own instance of it.
        return instance, (self.definition, self.variant, self.n_links)

    def spec(self, name: str) -> ParameterSpec:
        """The parameter called ``name``."""
        for spec in self.parameters:
            if spec.name == name:
                return spec
        raise KeyError(name)

    # ------------------------------------------------------------- symbolic (lazy)

    @cached_property
    def lagrangian(self):
        return self.definition.lagrangian(self.n_links)

    @cached_property
    def equations(self) -> derive.Equations:
        from pipeline.models import derive

        return derive.equations(self.lagrangian, self.variant)

    @cached_property
    def linearisation(self) -> derive.Linearisation:
        from pipeline.models import derive

        return derive.linearisation(self.lagrangian)

    @cached_property
    def taylor_pieces(self) -> derive.TaylorPieces:
        from pipeline.models import derive

        return derive.taylor_pieces(self.equations)

    # ------------------------------------------------------------ generated code

    @cached_property
    def _source_digest(self) -> str:
        texts = [*_CODE_TEXTS, Path(self.definition.source).read_bytes()]
        return codecache.digest([__version__, version("sympy"), self.key, *texts])

    @property
    def _digest(self) -> str:
        return codecache.digest([self._source_digest, _printer_settings()])

    def _module(self, part: str, source) -> ModuleType:
        return codecache.generated_module(f"{self.key}-{part}-{self._digest}", source)

    @cached_property
    def kernel(self) -> ModuleType:
        """The generated numpy kernel (constants, accelerations, energy)."""
        return self._module("numpy", lambda: _codegen().numpy_kernel_module(self.equations))

    @cached_property
    def linear_code(self) -> ModuleType:
        """The generated linearisation (``linear(p, size)``); the same for both variants."""
        return codecache.generated_module(
            f"{self.key.rsplit('-', 1)[0]}-linear-{self._digest}",
            lambda: _codegen().linear_module(self.linearisation, self.parameter_names),
        )

    @cached_property
    def taylor_code(self) -> ModuleType:
        return self._module("taylor", lambda: _codegen().taylor_module(self.equations, self.taylor_pieces))

    def numba_source(self) -> tuple[str, int]:
        """The numba lane code (``codegen.numba_rate``) and the number of constants,
        kept in the generated-code cache (a kernel rebuilt for another tableau or
        engine version does not derive the model again)."""

        def text() -> str:
            source, _, count = _codegen().numba_rate(self.equations)
            return (
                f'"""The numba lane code of model {self.key}, printed by pipeline.models.codegen: do not edit."""\n'
                f"SOURCE = {source!r}\nN_CONSTANTS = {count}\n"
            )

        module = self._module("lane", text)
        return module.SOURCE, module.N_CONSTANTS

    @property
    def code_digest(self) -> str:
        """Digest of everything this model's generated code is made from."""
        return self._digest

    # --------------------------------------------------------------- evaluation

    def batch(self, n: int | None = None, **values: ArrayLike) -> Parameters:
        """A Parameters batch of this model (defaults for what is not given)."""
        return Parameters.batch(n, model=self, **values)

    def initial_state(self, n: int, **values: ArrayLike) -> np.ndarray:
        """The (2N, n) initial state from q{i}_0 / v{i}_0 values (defaults otherwise)."""
        unknown = set(values) - set(self.initial_names)
        if unknown:
            raise TypeError(f"unknown initial value(s) {sorted(unknown)}; allowed: {self.initial_names}")
        y = np.empty((2 * self.n_dof, n))
        for row, name in enumerate(self.initial_names):
            y[row] = values.get(name, self.initial_defaults[name])
        return y

    def constants(self, params: Parameters) -> tuple:
        """The per-run constants of the generated kernel (scalars or (n,) arrays)."""
        return self.kernel.constants(params.arrays(self.parameter_names))

    def accelerations(self, params: Parameters, y: np.ndarray, constants: tuple | None = None) -> np.ndarray:
        """q'' (N, n) in rad/s^2 for the states y (2N, n)."""
        k = self.constants(params) if constants is None else constants
        return np.asarray(self.kernel.accelerations(tuple(y), k))

    def derivative(self, params: Parameters, y: np.ndarray) -> np.ndarray:
        """dy/dt (2N, n) of the first-order system."""
        return np.concatenate([y[self.n_dof :], self.accelerations(params, y)])

    def energy(self, params: Parameters, y: np.ndarray) -> np.ndarray:
        """H = T + V (per unit reference inertia, 1/s^2), conserved when the damping
        and the follower load vanish (the cubic variant's truncated T4 + V4)."""
        return self.kernel.energy(tuple(y), params.arrays(self.parameter_names))

    def linear_matrices(self, params: Parameters) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M0, C, S, K), each (n, N, N): M0 q'' + C q' + S q = 0 about q = 0, with
        K the symmetric (potential) part of S and S - K the circulatory part."""
        return self.linear_code.linear(params.arrays(self.parameter_names), len(params))

    def jacobian(self, params: Parameters) -> np.ndarray:
        """The (n, 2N, 2N) Jacobian of y' = F(y) at y = 0."""
        mass, damping, stiffness, _ = self.linear_matrices(params)
        n, dof = len(params), self.n_dof
        jac = np.zeros((n, 2 * dof, 2 * dof))
        jac[:, :dof, dof:] = np.eye(dof)
        jac[:, dof:, :dof] = -np.linalg.solve(mass, stiffness)
        jac[:, dof:, dof:] = -np.linalg.solve(mass, damping)
        return jac

    def taylor(self, y, point: dict[str, float]):
        """The Taylor pieces ([M1, M2], [F1, F2, F3]) at one state y (complex allowed)
        for one parameter point (floats by name)."""
        return self.taylor_code.taylor(tuple(y), tuple(float(point[name]) for name in self.parameter_names))


_INSTANCES: dict[tuple[str, Path, str, int], Model] = {}


def instance(definition: Definition, variant: str, n_links: int) -> Model:
    """The one Model of ``definition`` in ``variant`` with ``n_links`` links in this
    process (its generated code is loaded once)."""
    key = (definition.name, definition.source, variant, n_links)
    if key not in _INSTANCES:
        _INSTANCES[key] = Model(definition, variant, n_links)
    return _INSTANCES[key]


def forget_instances() -> None:
    """Drop every cached Model (after the registry changed)."""
    _INSTANCES.clear()


def _fixed_initial(state: dict[str, float], n_links: int) -> dict[str, float]:
    return dict(state)


def definition_from_module(module) -> Definition:
    """A Definition from a model module with NAME, DESCRIPTION, PARAMETERS,
    ``lagrangian(n_links)`` and INITIAL (dict) or ``initial(n_links)``, and optional
    N_LINKS_RANGE / DEFAULT_N_LINKS (a fixed number of links otherwise)."""
    n_links = getattr(module, "N_LINKS_RANGE", None)
    if n_links is None:
        fixed = len(inspect.signature(module.lagrangian).parameters) and module.lagrangian.__defaults__[0]
        n_links = (fixed, fixed)
    initial = getattr(module, "initial", None)
    if initial is None:
        initial = partial(_fixed_initial, dict(module.INITIAL))
    return Definition(
        name=module.NAME,
        description=module.DESCRIPTION,
        parameters=module.PARAMETERS,
        lagrangian=module.lagrangian,
        initial=initial,
        n_links_range=tuple(n_links),
        default_n_links=getattr(module, "DEFAULT_N_LINKS", n_links[0]),
        source=Path(module.__file__),
    )
