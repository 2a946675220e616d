"""A batch of parameter sets: one float64 array of shape (n,) per model parameter."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

ArrayLike = float | np.ndarray


class Parameters:
    """Parameter arrays by name, all of one length n (one entry per trajectory),
    read as attributes (``params.lam``) or with ``arrays()`` in the model's order.

    Immutable: the arrays are private copies, and the batch is picklable (it travels
    to worker processes).
    """

    __slots__ = ("_names", "_values")

    def __init__(self, values: Mapping[str, np.ndarray]):
        object.__setattr__(self, "_names", tuple(values))
        object.__setattr__(self, "_values", dict(values))

    @classmethod
    def batch(cls, n: int | None = None, *, model, **values: ArrayLike) -> Parameters:
        """Broadcast scalars and arrays to one common length n.

        Parameters not given take the defaults of ``model`` (a ``Model``; usually
        called as ``model.batch(...)``); ``n`` forces the length when every value is
        a scalar. Raises TypeError for a name the model does not have.
        """
        names = model.parameter_names
        unknown = set(values) - set(names)
        if unknown:
            raise TypeError(f"unknown parameter(s) {sorted(unknown)} of model {model.key}; allowed: {names}")
        defaults = model.defaults
        arrays = [np.asarray(values.get(name, defaults[name]), dtype=np.float64) for name in names]
        shape = np.broadcast_shapes(*(a.shape for a in arrays), (n,) if n is not None else ())
        if len(shape) > 1:
            raise ValueError(f"parameters must be scalars or 1-d arrays, got shape {shape}")
        shape = shape or (1,)
        # Copies, never views: the batch must not change when the caller's arrays do.
        return cls({name: np.array(np.broadcast_to(a, shape), dtype=np.float64, order="C")
                    for name, a in zip(names, arrays, strict=True)})  # fmt: skip

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f"no parameter {name!r}; this batch has {self._names}") from None

    def __setattr__(self, name: str, value) -> None:
        raise AttributeError("Parameters is immutable")

    def __getstate__(self):
        return self._values

    def __setstate__(self, state) -> None:
        object.__setattr__(self, "_names", tuple(state))
        object.__setattr__(self, "_values", dict(state))

    def __len__(self) -> int:
        return next(iter(self._values.values())).shape[0]

    def __repr__(self) -> str:
        return f"Parameters(n={len(self)}, names={self._names})"

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def take(self, index: np.ndarray | slice) -> Parameters:
        """The sub-batch at ``index`` (a boolean mask, integer array or slice)."""
        return Parameters({name: np.ascontiguousarray(a[index]) for name, a in self._values.items()})

    def with_values(self, **values: ArrayLike) -> Parameters:
        """A copy with some parameters replaced (broadcast to this batch's length)."""
        merged = dict(self._values)
        for name, value in values.items():
            if name not in merged:
                raise TypeError(f"unknown parameter {name!r}; allowed: {self._names}")
            merged[name] = np.array(np.broadcast_to(np.asarray(value, np.float64), (len(self),)), dtype=np.float64)
        return Parameters(merged)

    def arrays(self, names: Sequence[str] | None = None) -> tuple[np.ndarray, ...]:
        """The arrays in the order of ``names`` (default: the batch's own order)."""
        return tuple(self._values[name] for name in (names or self._names))

    def as_dict(self) -> dict[str, np.ndarray]:
        return dict(self._values)
