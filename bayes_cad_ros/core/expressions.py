"""Affine expressions over named problem variables.

A link parameter or an entity dimension is ``const + sum_i coef_i * var_i``.  This lets
several links share one physical parameter: the box's size ``sx`` places both ``+x``
(``tx = sx / 2``) and ``-x`` (``tx = -sx / 2``); one arm's joint zero ``delta_1`` enters
every contact's first joint (``rz = q_k + offset + delta_1``); an IK joint is
``rz = q (X) + offset + delta (L)``.
"""

from __future__ import annotations

import numbers
from typing import Any, Iterable, Mapping, Union, cast

import numpy as np

#: what ``Expr.of`` accepts: a number, a variable name or an expression
ExprLike = Union["Expr", str, float]
#: an expression's value: a scalar, or an array when the variables are arrays
Value = Union[float, np.ndarray]


class Expr:
    """``const + sum(coefs[name] * name)``; immutable."""

    __slots__ = ("const", "coefs")
    const: float
    coefs: dict[str, float]

    def __init__(self, const: float = 0.0, coefs: Mapping[str, float] | None = None) -> None:
        object.__setattr__(self, "const", float(const))
        object.__setattr__(self, "coefs", dict(coefs or {}))

    def __setattr__(self, key: str, value: Any) -> None:
        raise AttributeError("Expr is immutable")

    def __reduce__(self) -> tuple[type[Expr], tuple[float, dict[str, float]]]:
        # pickling (process pools, Dask workers) rebuilds through __init__: slot assignment is refused
        return (Expr, (self.const, self.coefs))

    @staticmethod
    def of(value: ExprLike) -> Expr:
        """Coerce a number, a variable name or an Expr to an Expr."""
        if isinstance(value, Expr):
            return value
        if isinstance(value, str):
            return Expr(0.0, {value: 1.0})
        if isinstance(value, numbers.Real):
            return Expr(float(value))
        raise TypeError(f"expected a number, a variable name or an Expr, got {type(value).__name__}")

    @property
    def is_const(self) -> bool:
        """True when no variable appears."""
        return not self.coefs

    def variables(self) -> set[str]:
        """Names of the variables that appear."""
        return set(self.coefs)

    def __add__(self, other: ExprLike) -> Expr:
        other = Expr.of(other)
        coefs = dict(self.coefs)
        for k, v in other.coefs.items():
            coefs[k] = coefs.get(k, 0.0) + v
        return Expr(self.const + other.const, coefs)

    __radd__ = __add__

    def __neg__(self) -> Expr:
        return Expr(-self.const, {k: -v for k, v in self.coefs.items()})

    def __sub__(self, other: ExprLike) -> Expr:
        return self + (-Expr.of(other))

    def __rsub__(self, other: ExprLike) -> Expr:
        return Expr.of(other) - self

    def __mul__(self, k: float) -> Expr:
        if not isinstance(k, numbers.Real):
            return NotImplemented
        return Expr(self.const * k, {n: v * k for n, v in self.coefs.items()})

    __rmul__ = __mul__

    def __truediv__(self, k: float) -> Expr:
        return self * (1.0 / k)

    def __eq__(self, other: object) -> bool:
        try:
            other = Expr.of(cast(ExprLike, other))      # anything else raises TypeError
        except TypeError:
            return NotImplemented
        return self.const == other.const and self.coefs == other.coefs

    def __hash__(self) -> int:
        return hash((self.const, tuple(sorted(self.coefs.items()))))

    def __repr__(self) -> str:
        terms = [f"{v:+g}*{k}" for k, v in self.coefs.items()]
        return "Expr(" + " ".join([f"{self.const:g}"] + terms) + ")"

    def evaluate(self, values: Mapping[str, Value]) -> Value:
        """Value for a dict of variable values.

        Parameters
        ----------
        values : mapping
            Every variable's value: floats, or arrays of one broadcastable shape (...).

        Returns
        -------
        float or (...) array
        """
        out: Value = self.const
        for k, v in self.coefs.items():
            out = out + v * values[k]
        return out


class AffineMap:
    """A stack of expressions compiled against X and L variable orderings.

    ``value = const + X @ ax.T + L @ al.T`` for X (..., dx) and L (..., dl), with the
    expression axis last.  Shapes: const (m,), ax (m, dx), al (m, dl).
    """

    def __init__(self, exprs: Iterable[Expr], x_index: Mapping[str, int], l_index: Mapping[str, int]) -> None:
        exprs = list(exprs)
        self.const = np.array([e.const for e in exprs], dtype=float)
        self.ax = np.zeros((len(exprs), len(x_index)))
        self.al = np.zeros((len(exprs), len(l_index)))
        for i, e in enumerate(exprs):
            for name, c in e.coefs.items():
                if name in x_index:
                    self.ax[i, x_index[name]] += c
                elif name in l_index:
                    self.al[i, l_index[name]] += c
                else:
                    raise KeyError(name)
        self.uses_x = bool(np.any(self.ax))
        self.uses_l = bool(np.any(self.al))

    def __call__(self, X: np.ndarray | None = None, L: np.ndarray | None = None) -> np.ndarray:
        """Evaluate the stack of expressions.

        Parameters
        ----------
        X : (..., dx) array, optional
            Unknowns; may be None when the map does not use them.
        L : (..., dl) array, optional
            Free variables; may be None when the map does not use them.

        Returns
        -------
        (..., m) array
            One value per expression (``(m,)`` when neither is used).
        """
        out = self.const
        if self.uses_x:
            out = out + cast(np.ndarray, X) @ self.ax.T
        if self.uses_l:
            out = out + cast(np.ndarray, L) @ self.al.T
        return np.asarray(out, dtype=float)
