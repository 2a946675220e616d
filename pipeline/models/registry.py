"""The registered models by name, and the one way to get a ready ``Model``.

Besides the shipped models, a model of one's own is registered three ways: by
``register_model(module)`` in Python, by a config's ``model.module`` (the sweep
imports and registers it, in every worker too), or by an installed package that
names its model modules under the entry-point group ``pipeline.models``
(``[project.entry-points."pipeline.models"] pendulum = "my_models.pendulum"``), which
makes them known to every command, the CLI's ``--model`` included.
"""

from __future__ import annotations

import warnings
from importlib.metadata import entry_points

from pipeline.models import chain, ziegler
from pipeline.models.model import Definition, Model, definition_from_module, forget_instances, instance

#: The registered models by name (the shipped ones first).
REGISTRY: dict[str, Definition] = {module.NAME: definition_from_module(module) for module in (ziegler, chain)}
#: The shipped models.
MODEL_NAMES: tuple[str, ...] = tuple(REGISTRY)
DEFAULT_MODEL = "ziegler"


def get_model(name: str = DEFAULT_MODEL, variant: str = "cubic", n_links: int | None = None) -> Model:
    """The model ``name`` ('ziegler' or 'chain') in ``variant`` ('cubic' or 'exact')
    with ``n_links`` links (the model's default when None): one instance per
    (name, variant, n_links) in a process."""
    if name not in REGISTRY:
        raise ValueError(f"unknown model {name!r}; allowed: {tuple(REGISTRY)}")
    definition = REGISTRY[name]
    return instance(definition, variant, definition.default_n_links if n_links is None else int(n_links))


def register_model(module) -> Definition:
    """Register the model stated by ``module`` (NAME, DESCRIPTION, PARAMETERS,
    ``lagrangian(n_links)``, INITIAL or ``initial(n_links)``, optional N_LINKS_RANGE
    and DEFAULT_N_LINKS) under its NAME; returns its Definition. A name already
    taken by another module is refused. (Worker processes of a sweep unpickle models
    by their definition, so the registering module must be importable there.)"""
    definition = definition_from_module(module)
    if definition.name in REGISTRY and REGISTRY[definition.name].source != definition.source:
        raise ValueError(f"a model called {definition.name!r} is registered already")
    REGISTRY[definition.name] = definition
    return definition


def _register_entry_points() -> None:
    """Register the models that installed packages name under ``pipeline.models``;
    one that fails to load is skipped with a warning, never fatal."""
    for point in entry_points(group="pipeline.models"):
        try:
            register_model(point.load())
        except Exception as error:  # a broken plug-in must not break the tool
            warnings.warn(f"model plug-in {point.name!r} ({point.value}) not loaded: {error}", stacklevel=2)


def unregister_model(name: str) -> None:
    """Remove a registered model (not a shipped one) and forget its instances."""
    if name in MODEL_NAMES:
        raise ValueError(f"{name!r} is a shipped model")
    REGISTRY.pop(name, None)
    forget_instances()


_register_entry_points()
