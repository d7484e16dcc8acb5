"""The estimator contract every model in ``learning/`` follows (scikit-learn's, see STYLE.md).

:class:`Estimator` gives each model one place for its hyperparameters' types and ranges
(``_parameter_constraints``, checked by :meth:`Estimator._validate_params` at the start of
``fit``), one is-fitted check and one array form of the fitted state
(:meth:`Estimator.to_arrays` / :meth:`Estimator.from_arrays`: a flat ``dict[str, ndarray]``
that ``numpy.savez`` writes as ``arrays.npz`` without pickle). :func:`check_rows` and
:func:`require_arrays` are the input checks the models share.

Example
-------
>>> class Smoother(Estimator):
...     _parameter_constraints = {"window": [Interval(Integral, 1, None)]}
...     _fitted_attribute = "kernel_"
...     def __init__(self, *, window: int = 5) -> None:
...         self.window = window
>>> Smoother(window=0)._validate_params()
Traceback (most recent call last):
learning.errors.ParameterError: window must be an int in [1, inf), got 0
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from numbers import Integral, Real
from typing import Any, ClassVar, Literal

import numpy as np

from learning.errors import NotFittedError, ParameterError

__all__ = [
    "Constraint",
    "Estimator",
    "InstanceOf",
    "Integral",
    "Interval",
    "Options",
    "Real",
    "check_rows",
    "require_arrays",
]


class Interval:
    """Numbers of ``kind`` (``Integral`` or ``Real``) between ``left`` and ``right``.

    ``None`` for a bound means unbounded on that side; ``closed`` says which bounds belong to
    the interval. A bool is never a number here, NaN is in no interval, and ±inf only where
    a closed bound is ±inf.
    """

    def __init__(self, kind: type, left: float | None, right: float | None, *,
                 closed: Literal["left", "right", "both", "neither"] = "left") -> None:
        if kind not in (Integral, Real):
            raise TypeError(f"kind must be Integral or Real, got {kind!r}")
        self.kind = kind
        self.left = left
        self.right = right
        self.closed = closed

    def is_satisfied_by(self, value: Any) -> bool:
        if isinstance(value, bool | np.bool_) or not isinstance(value, self.kind):
            return False
        v = float(value)
        if math.isnan(v):
            return False
        lo = -math.inf if self.left is None else float(self.left)
        hi = math.inf if self.right is None else float(self.right)
        left_ok = v >= lo if self.closed in ("left", "both") else v > lo
        right_ok = v <= hi if self.closed in ("right", "both") else v < hi
        return left_ok and right_ok

    def __str__(self) -> str:
        noun = "an int" if self.kind is Integral else "a number"
        lo = "-inf" if self.left is None else f"{self.left:g}"
        hi = "inf" if self.right is None else f"{self.right:g}"
        lb = "[" if self.closed in ("left", "both") and self.left is not None else "("
        rb = "]" if self.closed in ("right", "both") and self.right is not None else ")"
        return f"{noun} in {lb}{lo}, {hi}{rb}"


class Options:
    """One of a fixed set of values (e.g. ``Options({"full", "diag"})``)."""

    def __init__(self, options: Iterable[Any]) -> None:
        self.options = frozenset(options)

    def is_satisfied_by(self, value: Any) -> bool:
        try:
            return value in self.options
        except TypeError:   # an unhashable value is none of the options
            return False

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(o) for o in sorted(self.options, key=repr))


class InstanceOf:
    """An instance of ``kind`` (for a bool: only ``True`` or ``False``)."""

    def __init__(self, kind: type) -> None:
        self.kind = kind

    def is_satisfied_by(self, value: Any) -> bool:
        if self.kind is bool:
            return isinstance(value, bool | np.bool_)
        if self.kind in (Integral, Real) and isinstance(value, bool | np.bool_):
            return False
        return isinstance(value, self.kind)

    def __str__(self) -> str:
        names = {bool: "a bool", str: "a str", Integral: "an int", Real: "a number"}
        return names.get(self.kind, f"an instance of {self.kind.__name__}")


#: One allowed form of a hyperparameter; ``None`` in a list allows the value None.
Constraint = Interval | Options | InstanceOf | None


def _satisfies(value: Any, constraint: Constraint) -> bool:
    if constraint is None:
        return value is None
    return constraint.is_satisfied_by(value)


class Estimator:
    """Base of the estimators in ``learning/``: validation, is-fitted check, array form.

    A subclass stores its keyword hyperparameters in ``__init__`` and nothing else, declares
    each one's allowed forms in ``_parameter_constraints`` (a list per name; the value must
    satisfy one) and names in ``_fitted_attribute`` an attribute that only ``fit`` or
    ``from_arrays`` sets.
    """

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {}
    _fitted_attribute: ClassVar[str] = ""

    def _validate_params(self) -> None:
        """Raise :class:`ParameterError` naming the first hyperparameter out of its range."""
        for name, allowed in self._parameter_constraints.items():
            value = getattr(self, name)
            if not any(_satisfies(value, c) for c in allowed):
                forms = " or ".join("None" if c is None else str(c) for c in allowed)
                raise ParameterError(f"{name} must be {forms}, got {value!r}")

    def check_is_fitted(self) -> None:
        """Raise :class:`NotFittedError` naming the class unless ``fit`` has run."""
        if not hasattr(self, self._fitted_attribute):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit() or "
                                 "from_arrays() first")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The fitted state as a flat ``{name: array}`` (for ``arrays.npz``, no pickle)."""
        raise NotImplementedError(f"{type(self).__name__} has no array form")

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> Any:
        """The fitted estimator :meth:`to_arrays` returned."""
        raise NotImplementedError(f"{cls.__name__} has no array form")


def require_arrays(arrays: Mapping[str, Any], keys: Iterable[str], owner: str) -> None:
    """Raise :class:`ParameterError` naming the arrays of ``owner`` missing from ``arrays``."""
    missing = [key for key in keys if key not in arrays]
    if missing:
        raise ParameterError(f"{owner} arrays: missing {', '.join(missing)}")


def check_rows(X: Any, n_features: int | None, name: str, *, rows: str = "samples",
               columns: str = "columns", error: type[ParameterError] = ParameterError
               ) -> np.ndarray:
    """``X`` as a finite float (n_rows, n_features) array with at least one row and column.

    An ``error`` (a :class:`ParameterError`) names ``name`` and says what was wrong and
    where; ``rows`` and ``columns`` are the words for them ("frames" and "features" for a
    motion).
    """
    try:
        arr = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(f"{name}: expected an array of numbers, found "
                    f"{type(X).__name__}") from exc
    if arr.ndim != 2:
        raise error(f"{name}: expected a 2-D array (n_{rows}, n_features), found "
                    f"shape {arr.shape}")
    if n_features is not None and arr.shape[1] != n_features:
        raise error(f"{name}: expected {n_features} {columns}, found {arr.shape[1]}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise error(f"{name}: expected {rows} and {columns}, found shape {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        where = np.flatnonzero(bad)
        raise error(f"{name}: {len(where)} row(s) with NaN or infinity, first at row "
                    f"{where[0]}")
    return arr
