"""Typed access to untrusted YAML with errors that name the file and the key path.

Every value read from a scene goes through a :class:`Node`, which knows where it came
from (``links.box_on_table.distribution.tz.sigma``), so any error is one message:
``FILE: KEY.PATH: expected WHAT, got WHAT``.
"""

import builtins
import math
import numbers
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field
from typing import Any

from ..core import distributions as D
from ..core.expressions import Expr
from ..core.poses import PARAMS
from ..errors import BayesCadError
from .exprs import ExprSyntaxError, constant, parse_expr


class SceneError(BayesCadError, ValueError):
    """A scene file that cannot be loaded; the message names the file and key path."""


def _kind(v: object) -> str:
    if v is None:
        return "nothing"
    if isinstance(v, bool):
        return f"a boolean ({v})"
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, str):
        return f"the string {v!r}"
    return f"{type(v).__name__} {v!r}"


# per law: field -> (must be positive, default or None when required)
LAW_FIELDS: dict[str, dict[str, tuple[bool, float | None]]] = {
    "gaussian": {"mu": (False, 0.0), "sigma": (True, None)},
    "uniform": {"low": (False, None), "high": (False, None)},
    "half_gaussian": {"sigma": (True, None), "lower": (False, 0.0)},
    "fixed": {"value": (False, None), "scale": (True, 1e-3)}}


class Node:
    """A value of the scene document with its key path."""

    def __init__(self, value: Any, file: str, path: str = "") -> None:
        self.value = value
        self.file = file
        self.path = path

    def error(self, expected: str, got: str | None = None) -> "SceneError":
        """Return a SceneError at this node: ``FILE: KEY.PATH: expected EXPECTED, got GOT``.

        Parameters
        ----------
        expected : str
            What the value should have been.
        got : str, optional
            What it was (default: a description of the node's value).

        Returns
        -------
        SceneError
            To raise.
        """
        where = self.path or "(top level)"
        got = f", got {got}" if got is not None else f", got {_kind(self.value)}"
        return SceneError(f"{self.file}: {where}: expected {expected}{got}")

    def child(self, key: object, value: Any) -> "Node":
        """Node for ``key`` below this one."""
        path = f"{self.path}.{key}" if self.path else str(key)
        return Node(value, self.file, path)

    # ---------------------------------------------------------------- containers
    def mapping(self, allowed: Collection[str] | None = None, required: Iterable[str] = ()) -> "Node":
        """Check this is a mapping with only ``allowed`` keys and all ``required`` ones.

        Parameters
        ----------
        allowed : collection of str, optional
            Keys the mapping may hold (None: any).
        required : iterable of str
            Keys it must hold.

        Returns
        -------
        Node
            This node, for chaining.
        """
        if not isinstance(self.value, dict):
            raise self.error("a mapping")
        for k in self.value:
            if not isinstance(k, str):
                raise self.child(k, None).error("string keys", got=_kind(k))
        if allowed is not None:
            bad = [k for k in self.value if k not in allowed]
            if bad:
                raise self.child(bad[0], self.value[bad[0]]).error(
                    f"no key {bad[0]!r} here; allowed keys: {', '.join(sorted(allowed))}", got="an unknown key")
        for k in required:
            if k not in self.value:
                raise self.child(k, None).error(f"a required key {k!r}", got="nothing")
        return self

    def items(self) -> builtins.list[tuple[str, "Node"]]:
        """(key, Node) pairs of a mapping."""
        self.mapping()
        return [(k, self.child(k, v)) for k, v in self.value.items()]

    def get(self, key: str, default: Any = None) -> "Node":
        """Node of ``key`` (``default`` wrapped when missing)."""
        self.mapping()
        return self.child(key, self.value.get(key, default))

    def has(self, key: str) -> bool:
        """Whether the mapping holds ``key``."""
        return isinstance(self.value, dict) and key in self.value

    def list(self, length: int | None = None, min_length: int | None = None) -> builtins.list["Node"]:
        """Return the items of a list as Nodes.

        Parameters
        ----------
        length : int, optional
            The exact length required.
        min_length : int, optional
            The least length allowed.

        Returns
        -------
        list of Node
        """
        if not isinstance(self.value, list):
            raise self.error("a list" + (f" of {length}" if length else ""))
        if length is not None and len(self.value) != length:
            raise self.error(f"a list of {length}")
        if min_length is not None and len(self.value) < min_length:
            raise self.error(f"a list of at least {min_length}")
        return [self.child(i, v) for i, v in enumerate(self.value)]

    # ---------------------------------------------------------------- scalars
    def number(self, positive: bool = False, nonnegative: bool = False) -> float:
        """Return a finite float (a number, or a constant expression such as ``pi/2``).

        Parameters
        ----------
        positive : bool
            Require > 0.
        nonnegative : bool
            Require >= 0.

        Returns
        -------
        float
        """
        v = self.value
        if isinstance(v, str):
            try:
                e = parse_expr(v)
            except ExprSyntaxError:
                raise self.error("a number") from None
            if not e.is_const:
                raise self.error("a number (no variables)")
            v = constant(e)
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise self.error("a finite number")
        v = float(v)
        if positive and v <= 0:
            raise self.error("a positive number")
        if nonnegative and v < 0:
            raise self.error("a number >= 0")
        return v

    def integer(self, minimum: int | None = None) -> int:
        """Return an int."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error("an integer")
        if minimum is not None and v < minimum:
            raise self.error(f"an integer >= {minimum}")
        return v

    def string(self, choices: Collection[str] | None = None) -> str:
        """Return a non-empty text value, optionally one of ``choices``."""
        if not isinstance(self.value, str) or not self.value:
            raise self.error("a non-empty string" if choices is None else f"one of {sorted(choices)}")
        if choices is not None and self.value not in choices:
            raise self.error(f"one of {sorted(choices)}")
        return self.value

    def boolean(self) -> bool:
        """Return a bool."""
        if not isinstance(self.value, bool):
            raise self.error("true or false")
        return self.value

    def expr(self, variables: Collection[str] | None = None) -> Expr:
        """Return an affine expression (number, variable name or text such as ``0.5*sx``)."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, (numbers.Real, str)):
            raise self.error("a number or an affine expression such as '0.5*sx'")
        if isinstance(v, numbers.Real):
            if not math.isfinite(v):
                raise self.error("a finite number")
            return Expr(float(v))
        try:
            e = parse_expr(v)
        except ExprSyntaxError as exc:
            raise self.error(f"an affine expression ({exc})", got=repr(v)) from None
        if variables is not None:
            for name in e.variables():
                if name not in variables:
                    raise self.error(f"variables declared under unknowns/free (one of {sorted(variables)})",
                                     got=f"unknown variable {name!r}")
        return e

    # ---------------------------------------------------------------- composites
    def distribution(self) -> D.Distribution:
        """Return a law: ``{type: gaussian, mu: 0, sigma: 0.01}`` etc."""
        self.mapping(required=("type",))
        kind = self.get("type").string(choices=set(D.KINDS) - {"inequality"})
        fields = LAW_FIELDS[kind]
        self.mapping(allowed={"type"} | set(fields))
        args: dict[str, float] = {}
        for name, (positive, default) in fields.items():
            if not self.has(name):
                if default is None:
                    raise self.child(name, None).error(f"a required key {name!r} for a {kind} law", got="nothing")
                args[name] = default
                continue
            args[name] = self.get(name).number(positive=positive)
        if kind == "uniform" and not args["low"] < args["high"]:
            raise self.get("high").error(f"high > low ({args['low']})")
        return D.KINDS[kind](**args)

    def pose(self, variables: Collection[str] | None = None) -> dict[str, Expr]:
        """Return a pose: list of 6 (tx ty tz rx ry rz) or a mapping of some of those keys."""
        if isinstance(self.value, list):
            return dict(zip(PARAMS, (n.expr(variables) for n in self.list(length=6))))
        self.mapping(allowed=set(PARAMS))
        return {k: n.expr(variables) for k, n in self.items()}

    def number_pose(self) -> builtins.list[float]:
        """Return a constant pose as a 6-vector."""
        out = [0.0] * 6
        for k, e in self.pose().items():
            if not e.is_const:
                raise self.child(k, self.value[k] if isinstance(self.value, dict) else None).error("a number")
            out[PARAMS.index(k)] = constant(e)
        return out


@dataclass
class ParseContext:
    """What the sections parsed so far declared, for the checks of the later ones.

    Attributes
    ----------
    file : str
        The scene file (error messages).
    base_dir : str
        Directory relative paths in the scene (URDF files) are resolved against.
    variables : set of str
        Names of unknowns and free variables declared so far (expressions may use them).
    frames : set of str
        Frames and entities declared so far, plus every link's child (a link may hang
        below a frame a later link creates).
    ahead : set of str
        Frames declared further down the file (link children and entity names), for
        references that may point forward (a robot's base parent).
    specs : dict
        The specs parsed so far, by section key.
    """

    file: str
    base_dir: str
    variables: set[str] = field(default_factory=set)
    frames: set[str] = field(default_factory=set)
    ahead: set[str] = field(default_factory=set)
    specs: dict[str, Any] = field(default_factory=dict)
