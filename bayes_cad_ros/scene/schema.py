"""Typed access to untrusted YAML with errors that name the file and the key path.

Every value read from a scene goes through a :class:`Node`, which knows where it came
from (``links.box_on_table.distribution.tz.sigma``), so any error is one message:
``FILE: KEY.PATH: expected WHAT, got WHAT``.

Numbers are bounded before any work starts: every number and every coefficient of an
expression is finite and within :data:`MAX_MAGNITUDE` (SI units: a million metres or
radians), every positive quantity (a law's spread, a resolution) is at least
:data:`MIN_SPREAD` (a denormal sigma would make its precision infinite and the solver's
temperature search loop on NaN), and the ``solver:`` options are type- and range-checked
field by field (:func:`check_solver_options`) before the engine sees them.
"""

import builtins
import math
import numbers
from collections.abc import Collection, Iterable
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from ..core import distributions as D
from ..core.expressions import Expr
from ..core.genetic import GAOptions
from ..core.poses import PARAMS
from ..core.solver import SolverOptions
from ..errors import BayesCadError
from .exprs import ExprSyntaxError, constant, parse_expr


class SceneError(BayesCadError, ValueError):
    """A scene file that cannot be loaded; the message names the file and key path."""


MAX_MAGNITUDE = 1e6        # any number of a scene (m, rad), and any coefficient of an expression
MIN_SPREAD = 1e-12         # the least positive spread, width or resolution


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
        return f"the string {_short(v)}"
    return f"{type(v).__name__} {v!r}"


def _short(text: str, n: int = 60) -> str:
    """``repr`` of a text value, cut to about ``n`` characters (a huge value in a message helps nobody)."""
    return repr(text) if len(text) <= n else repr(text[:n]) + f"... ({len(text)} characters)"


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
        k = str(key) if len(str(key)) <= 60 else str(key)[:60] + "..."
        path = f"{self.path}.{k}" if self.path else k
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
            except ExprSyntaxError as exc:
                raise self.error(f"a number ({exc})", got=_short(v)) from None
            if not e.is_const:
                raise self.error("a number (no variables)")
            v = constant(e)
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise self.error("a finite number")
        v = float(v)
        if abs(v) > MAX_MAGNITUDE:
            raise self.error(f"a number within +-{MAX_MAGNITUDE:g} (SI units)")
        if positive and v <= 0:
            raise self.error("a positive number")
        if positive and v < MIN_SPREAD:
            raise self.error(f"a positive number of at least {MIN_SPREAD:g} (smaller ones underflow in the solver)")
        if nonnegative and v < 0:
            raise self.error("a number >= 0")
        return v

    def integer(self, minimum: int | None = None, maximum: int | None = None) -> int:
        """Return an int (an integral float such as ``1e3`` is accepted as one)."""
        v = self.value
        if isinstance(v, float) and math.isfinite(v) and v.is_integer() and abs(v) < 2 ** 63:
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error("an integer")
        if minimum is not None and v < minimum:
            raise self.error(f"an integer >= {minimum}")
        if maximum is not None and v > maximum:
            raise self.error(f"an integer <= {maximum}")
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
            return Expr(self.number())
        try:
            e = parse_expr(v)
        except ExprSyntaxError as exc:
            raise self.error(f"an affine expression ({exc})", got=_short(v)) from None
        terms = [constant(e), *e.coefs.values()]
        if any(abs(t) > MAX_MAGNITUDE for t in terms):
            raise self.error(f"an expression whose numbers are within +-{MAX_MAGNITUDE:g}", got=_short(v))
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
        if kind == "uniform" and not args["high"] - args["low"] >= MIN_SPREAD:
            raise self.get("high").error(f"high > low ({args['low']}) by at least {MIN_SPREAD:g}")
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


# ---------------------------------------------------------------------- solver options
# [low, high] of each option (the engine checks only the lower bounds); an option the engine
# adds later and this table misses is still type-checked by its default's type, and bounded
# by MAX_MAGNITUDE if it is a number
SOLVER_RANGES: dict[str, tuple[float, float]] = {
    "seed": (0, 2 ** 63 - 1), "n_refine": (1, 100_000), "refine_iterations": (0, 1000),
    "refine_points": (0, 100_000), "refine_starts": (1, 100), "n_posterior": (1, 100_000),
    "posterior_draws": (1, 100_000), "posterior_rounds": (1, 100), "n_final": (1, 1_000_000),
    "keep_samples": (1, 100_000), "min_posterior_ess": (1, 1_000_000), "time_budget": (0.0, 1e7)}
GA_RANGES: dict[str, tuple[float, float]] = {
    "population": (4, 10_000), "n0": (1, 100_000), "n_max": (1, 1_000_000), "alpha": (1e-3, 0.999),
    "beta": (1.001, 100.0), "nc1": (1, 1000), "nc2": (1, 1000), "t_eps": (1e-9, 1e6), "t_start": (0.0, 1e9),
    "dT": (1e-6, 1e9), "t_max": (0.0, 1e12), "init_spread": (0.0, 1e9), "mutation": (0.0, 1.0),
    "tournament": (1, 1000), "init_factor": (1, 100)}
SOLVER_CHOICES: dict[str, set[str]] = {"sampler": {"auto", "prior", "laplace"}, "repair": {"auto", "on", "off"},
                                       "posterior": {"auto", "on", "off"}}


def _option(n: Node, default: Any, bounds: tuple[float, float] | None, choices: Collection[str] | None) -> Any:
    """Read one option with the type of its default, within ``bounds`` (numbers) or ``choices`` (text)."""
    if isinstance(default, bool):
        return n.boolean()
    if isinstance(default, int):
        lo, hi = bounds if bounds is not None else (-2 ** 63, 2 ** 63 - 1)
        return n.integer(minimum=int(lo), maximum=int(hi))
    if isinstance(default, float):
        v = n.value
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise n.error("a finite number")
        v = float(v)
        lo, hi = bounds if bounds is not None else (-MAX_MAGNITUDE, MAX_MAGNITUDE)
        if not lo <= v <= hi:
            raise n.error(f"a number in [{lo:g}, {hi:g}]")
        return v
    if isinstance(default, str):
        return n.string(choices=choices)
    return n.value


def _options(n: Node, cls: type, ranges: dict[str, tuple[float, float]], skip: Collection[str] = ()) -> dict[str, Any]:
    known = {f.name: f for f in fields(cls)}
    out = {}
    for key, child in n.items():
        if key in skip or key not in known:      # unknown options: SolverOptions.from_dict names them
            out[key] = child.value
            continue
        f = known[key]
        default = f.default if f.default is not MISSING else None
        out[key] = _option(child, default, ranges.get(key), SOLVER_CHOICES.get(key))
    return out


def check_solver_options(node: Node) -> dict[str, Any]:
    """Type- and range-check a ``solver:`` block field by field; return it with its numbers normalised.

    Integers must be integral (``population: 100.5`` is refused, ``1e3`` read as 1000),
    numbers finite and within :data:`SOLVER_RANGES` / :data:`GA_RANGES`, texts one of
    their choices.

    Parameters
    ----------
    node : Node
        The ``solver:`` mapping.

    Returns
    -------
    dict
        The options (``ga`` a nested dict), for ``SolverOptions.from_dict``.

    Raises
    ------
    SceneError
        Naming the option's key path.
    """
    node.mapping()
    out = _options(node, SolverOptions, SOLVER_RANGES, skip=("ga",))
    if node.has("ga"):
        ga = node.get("ga").mapping()
        out["ga"] = _options(ga, GAOptions, GA_RANGES)
        g = {f.name: f.default for f in fields(GAOptions)} | out["ga"]
        if g["n_max"] < g["n0"]:
            raise ga.child("n_max", g["n_max"]).error(f"an integer >= n0 ({g['n0']})")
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
