"""Models: each stated once, as its Lagrangian (``spec``), everything else derived.

``get_model(name, variant, n_links)`` returns a ready ``Model``; ``MODEL_NAMES`` lists
the shipped ones. A new model is a module like ``ziegler`` or ``chain`` (its
parameters and its energies) passed to ``register_model`` (docs/adding_a_model.md).
"""

from __future__ import annotations

from pipeline.models.model import Definition, Model
from pipeline.models.parameters import Parameters
from pipeline.models.registry import DEFAULT_MODEL, MODEL_NAMES, REGISTRY, get_model, register_model, unregister_model
from pipeline.models.spec import VARIANTS, ParameterSpec

__all__ = [
    "DEFAULT_MODEL",
    "MODEL_NAMES",
    "REGISTRY",
    "VARIANTS",
    "Definition",
    "Model",
    "ParameterSpec",
    "Parameters",
    "get_model",
    "register_model",
    "unregister_model",
]
