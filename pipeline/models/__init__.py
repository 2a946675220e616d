"""Models: each stated once, as its Lagrangian (``spec``), everything else derived.

``get_model(name, variant, n_links)`` returns a ready ``Model``; ``MODEL_NAMES`` lists
the registered ones. A new model is a module like ``ziegler`` or ``chain`` (its
parameters and its energies) added to ``REGISTRY``.
"""

from __future__ import annotations

from functools import cache

from pipeline.models import chain, ziegler
from pipeline.models.model import Definition, Model, definition_from_module
from pipeline.models.parameters import Parameters
from pipeline.models.spec import VARIANTS, ParameterSpec

#: The registered models by name.
REGISTRY: dict[str, Definition] = {module.NAME: definition_from_module(module) for module in (ziegler, chain)}
MODEL_NAMES: tuple[str, ...] = tuple(REGISTRY)
DEFAULT_MODEL = "ziegler"


@cache
def get_model(name: str = DEFAULT_MODEL, variant: str = "cubic", n_links: int | None = None) -> Model:
    """The model ``name`` ('ziegler' or 'chain') in ``variant`` ('cubic' or 'exact')
    with ``n_links`` links (the model's default when None)."""
    if name not in REGISTRY:
        raise ValueError(f"unknown model {name!r}; allowed: {MODEL_NAMES}")
    definition = REGISTRY[name]
    return Model(definition, variant, definition.default_n_links if n_links is None else int(n_links))


__all__ = ["MODEL_NAMES", "REGISTRY", "VARIANTS", "Model", "ParameterSpec", "Parameters", "get_model"]
