"""The probabilistic kinematic graph (paper 3.1): frames, links, variables, cycles.

Frames are vertices; a :class:`Link` from parent to child holds the child's pose in the
parent frame (``child2parent``) as six parameters ``(tx ty tz rx ry rz)``.  Each parameter
is one of

* **Fixed** (F): a number;
* **Unknown** (X): an expression of unknown variables (``graph.add_unknown``), the
  quantities the solver looks for;
* **Free** (L): a local law (``laws={"rz": Gaussian(0, 0.01)}``), or an expression of
  shared free variables (``graph.add_free``) such as an arm's joint zeros, which every
  contact of one physical arm shares.

``Link.from_status("box", "XXFFFX", [...])`` is the paper's ``New_Link(status, dist)``.

``compile()`` finds a spanning tree and ``p = m - n + 1`` fundamental cycles.  Each cycle
is closed on a link with no X parameter and no shared variable (a relation between
entities, or a link whose six parameters all have laws): that link's pose ``O_i`` is
computed from the rest of the cycle and its laws become ``p_Oi`` (paper eq. 2).
"""

from __future__ import annotations

from collections import deque

from typing import Any, Iterable, Mapping, Optional, Sequence, cast

import numpy as np

from .distributions import Distribution, Fixed
from .expressions import Expr, ExprLike
from .geometry import Entity
from .poses import PARAMS, UNITS
from .relations import PoseLaws, Relation, relation_for


class GraphError(ValueError):
    """A graph that cannot be built or solved, with a message naming the culprit."""


class Variable:
    """A named problem variable: unknown (X) or shared free (L)."""

    def __init__(self, name: str, kind: str, prior: Distribution, unit: str = "m",
                 bounds: Optional[tuple[float, float]] = None, resolution: Optional[float] = None,
                 local: bool = False) -> None:
        if kind not in ("X", "L"):
            raise GraphError(f"variable {name!r}: kind must be 'X' or 'L', got {kind!r}")
        if not isinstance(prior, Distribution):
            raise GraphError(f"variable {name!r}: prior must be a distribution, got {type(prior).__name__}")
        self.name = name
        self.kind = kind
        self.prior = prior
        self.unit = unit
        self.local = local
        self.bounds: Optional[tuple[float, float]]
        self.resolution: Optional[float]
        if kind == "X":
            lo, hi = bounds if bounds is not None else prior.search_range()
            lo, hi = float(lo), float(hi)
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise GraphError(f"unknown {name!r}: search bounds must be finite with low < high, got [{lo}, {hi}]")
            self.bounds = (lo, hi)
            self.resolution = float(resolution if resolution is not None else (1e-4 if unit == "rad" else 1e-6))
        else:
            self.bounds = None
            self.resolution = None

    def __repr__(self) -> str:
        return f"Variable({self.name!r}, {self.kind}, {self.prior!r}, unit={self.unit!r})"


class Link:
    """A probabilistic kinematic link (an edge): the child's pose in the parent frame.

    ``pose`` maps parameter names to numbers, variable names or :class:`Expr`; ``laws``
    maps parameter names to distributions of local free parameters.  When the link joins
    two entities, ``laws`` holds the relation's laws instead (``tz``; ``tz, rx, ry`` for
    face-on-face; ``distance`` for spheres and cylinders).  Unnamed parameters are 0.
    """

    def __init__(self, name: str, pose: Optional[Mapping[str, ExprLike]] = None,
                 laws: Optional[Mapping[str, Distribution]] = None) -> None:
        if not isinstance(name, str) or not name:
            raise GraphError("a link needs a non-empty name")
        self.name = name
        pose = dict(pose or {})
        laws = dict(laws or {})
        for key in pose:
            if key not in PARAMS:
                raise GraphError(f"link {name!r}: unknown pose parameter {key!r}; expected one of {PARAMS}")
        for key, law in laws.items():
            if not isinstance(law, Distribution):
                raise GraphError(f"link {name!r}: law {key!r} must be a distribution, got {type(law).__name__}")
        both = set(pose) & set(laws)
        if both:
            raise GraphError(f"link {name!r}: parameters {sorted(both)} have both a value and a law")
        try:
            self.pose = {k: Expr.of(v) for k, v in pose.items()}
        except TypeError as exc:
            raise GraphError(f"link {name!r}: {exc}") from None
        self.laws = laws
        self.unknowns: dict[str, tuple[Distribution, str]] = {}   # X variables created by from_status: name -> (prior, unit)
        self.parent: Optional[str] = None
        self.child: Optional[str] = None
        self.relation: Optional[Relation] = None

    @classmethod
    def from_status(cls, name: str, status: Iterable[str], values: Iterable[Any]) -> Link:
        """Return the paper's ``New_Link(status_vector, distribution)``.

        ``status`` is six letters X/L/F (a string or list); ``values`` six entries: the
        prior of an X parameter, the law of an L parameter, the number of an F one.  X
        parameters become unknowns named ``<link>.<param>``.
        """
        status = list(status)
        if len(status) != 6:
            raise GraphError(f"link {name!r}: status vector {''.join(map(str, status))!r} has "
                             f"{len(status)} entries, expected 6 (tx ty tz rx ry rz)")
        values = list(values)
        if len(values) != 6:
            raise GraphError(f"link {name!r}: expected 6 values/distributions, got {len(values)}")
        pose: dict[str, ExprLike] = {}
        laws: dict[str, Distribution] = {}
        unknowns: dict[str, tuple[Distribution, str]] = {}
        for p, s, v, unit in zip(PARAMS, status, values, UNITS):
            if s == "F":
                if isinstance(v, Fixed):
                    v = v.value
                if not isinstance(v, (int, float)):
                    raise GraphError(f"link {name!r}: fixed parameter {p} needs a number, got {v!r}")
                pose[p] = float(v)
            elif s == "L":
                if not isinstance(v, Distribution):
                    raise GraphError(f"link {name!r}: free parameter {p} needs a distribution, got {v!r}")
                laws[p] = v
            elif s == "X":
                if not isinstance(v, Distribution):
                    raise GraphError(f"link {name!r}: unknown parameter {p} needs a prior distribution, got {v!r}")
                var = f"{name}.{p}"
                pose[p] = var
                unknowns[var] = (v, unit)
            else:
                raise GraphError(f"link {name!r}: status {s!r} for {p}; expected X, L or F")
        link = cls(name, pose=pose, laws=laws)
        link.unknowns = unknowns
        return link

    def variables(self) -> set[str]:
        """Names of variables the pose expressions use."""
        return set[str]().union(*(e.variables() for e in self.pose.values())) if self.pose else set()

    def __repr__(self) -> str:
        return f"Link({self.name!r}: {self.parent} -> {self.child})"


class Structure:
    """What ``compile`` finds: tree, cycles, variables, in evaluation order."""

    def __init__(self) -> None:
        self.order: list[str] = []          # frames in tree order (root first)
        self.tree_link: dict[str, tuple[Link, int]] = {}   # frame -> (link, direction) reaching it from its tree parent
        self.tree_parent: dict[str, str] = {}    # frame -> parent frame in the tree
        self.depth: dict[str, int] = {}
        self.closing: list[Link] = []        # links closing one cycle each
        self.cycles: list[list[str]] = []    # list of link-name lists, one per closing link
        self.tree_relations: list[Link] = []  # relation links inside the tree
        self.params: dict[str, list[Expr]] = {}   # link name -> 6 Exprs (tree links)
        self.x_vars: list[Variable] = []
        self.l_vars: list[Variable] = []


class KinematicGraph:
    """Frames, links and variables of one geometric problem."""

    def __init__(self, root: str = "world") -> None:
        self.root = root
        self.frames: dict[str, Optional[Entity]] = {root: None}          # name -> entity or None
        self.links: dict[str, Link] = {}
        self.variables: dict[str, Variable] = {}
        self.constraints: list = []               # (name, Expr, low, high) inequalities on X
        self._structure: Optional[Structure] = None

    # ----------------------------------------------------------------- variables
    def add_unknown(self, name: str, prior: Distribution, unit: str = "m", bounds: Optional[tuple] = None,
                    resolution: Optional[float] = None) -> Expr:
        """Declare an unknown (X) variable with its prior.

        Parameters
        ----------
        name : str
        prior : Distribution
        unit : str
            ``"m"`` or ``"rad"`` (the default resolution depends on it).
        bounds : (low, high), optional
            The GA's search box (default: the prior's :meth:`~.Distribution.search_range`).
        resolution : float, optional
            The GA's step (default 1e-6 m, 1e-4 rad).

        Returns
        -------
        Expr
            The variable, for use in link parameters and entity dimensions.
        """
        self._new_var(Variable(name, "X", prior, unit=unit, bounds=bounds, resolution=resolution))
        return Expr.of(name)

    def add_free(self, name: str, prior: Distribution, unit: str = "rad") -> Expr:
        """Declare a shared free (L) variable with its law.

        Parameters
        ----------
        name : str
        prior : Distribution
        unit : str

        Returns
        -------
        Expr
        """
        self._new_var(Variable(name, "L", prior, unit=unit))
        return Expr.of(name)

    def add_constraint(self, name: str, expr: ExprLike, low: float, high: float) -> None:
        """Add an inequality ``low <= expr <= high`` on unknowns (e.g. a joint limit).

        Parameters
        ----------
        name : str
        expr : float, variable name or Expr
            An affine expression of unknowns (X) only.
        low, high : float
            With ``low < high``.
        """
        expr = Expr.of(expr)
        if not low < high:
            raise GraphError(f"constraint {name!r}: needs low < high, got [{low}, {high}]")
        self.constraints.append((name, expr, float(low), float(high)))
        self._structure = None

    def _new_var(self, var: Variable) -> None:
        if var.name in self.variables:
            raise GraphError(f"variable {var.name!r} is declared twice")
        self.variables[var.name] = var
        self._structure = None

    # ----------------------------------------------------------------- frames and links
    def add_frame(self, name: str, entity: Optional[Entity] = None) -> str:
        """Declare a frame (attach() declares frames implicitly)."""
        if name in self.frames and self.frames[name] is not None and entity is not None \
                and self.frames[name] is not entity:
            raise GraphError(f"frame {name!r} already holds entity {self.frames[name]!r}")
        if name not in self.frames or entity is not None:
            self.frames[name] = entity
        self._structure = None
        return name

    def attach(self, parent: Any, child: Any, link: "Link") -> "Link":
        """``Attach(parent, child, link)``: frames or entities; entities add their relation.

        Parameters
        ----------
        parent, child : str or Entity
            Frame names, or entities (whose frames are their names).
        link : Link
            Holds the child's pose in the parent frame; for two entities, the relation's laws.

        Returns
        -------
        Link
            ``link``, with ``parent``, ``child`` (and ``relation``) set.
        """
        if not isinstance(link, Link):
            raise GraphError(f"attach: expected a Link, got {type(link).__name__}")
        if link.name in self.links:
            raise GraphError(f"link {link.name!r} is attached twice")
        pname = parent.frame if isinstance(parent, Entity) else parent
        cname = child.frame if isinstance(child, Entity) else child
        if not isinstance(pname, str) or not isinstance(cname, str):
            raise GraphError(f"link {link.name!r}: parent and child must be frame names or entities")
        if pname == cname:
            raise GraphError(f"link {link.name!r}: parent and child are the same frame {pname!r}")
        if isinstance(parent, Entity) and isinstance(child, Entity):
            try:
                link.relation = relation_for(parent, child, link.laws)
            except ValueError as exc:
                raise GraphError(f"link {link.name!r}: {exc}") from None
            link.laws = {k: v for k, v in link.laws.items() if k in PARAMS and k not in _relation_law_names(link)}
        for var, (prior, unit) in link.unknowns.items():
            self.add_unknown(var, prior, unit=unit)
        self.add_frame(pname, parent if isinstance(parent, Entity) else None)
        self.add_frame(cname, child if isinstance(child, Entity) else None)
        link.parent, link.child = pname, cname
        self.links[link.name] = link
        self._structure = None
        return link

    # ----------------------------------------------------------------- structure
    def closable(self, link: Link) -> bool:
        """Tell whether this link can be the computed pose O_i of a cycle."""
        if link.relation is not None:
            return not link.pose and not link.laws
        return not link.pose and all(p in link.laws for p in PARAMS)

    def compile(self) -> "Structure":
        """Check the graph and find its tree, cycles and closing links (cached)."""
        if self._structure is not None:
            return self._structure
        s = Structure()
        self._check_variables()
        names = list(self.frames)
        tree, closing = self._spanning_tree(names)
        self._breadth_first(s, names, tree)
        for lk in closing:
            cycle = self._cycle(s, lk)
            if not self.closable(lk):
                raise GraphError(
                    f"the cycle through link {lk.name!r} cannot be closed: each of its links "
                    f"({', '.join(cycle)}) has an unknown (X) parameter, a shared free variable, or a "
                    "parameter without a law; give one link of the cycle a law on every parameter")
            s.closing.append(lk)
            s.cycles.append(cycle)
        for lk in tree:
            s.params[lk.name] = self._tree_params(lk, s)
            if lk.relation is not None:
                s.tree_relations.append(lk)
        for lk in closing:
            if lk.relation is None:
                lk.relation = PoseLaws(lk.laws)
        s.x_vars = [v for v in self.variables.values() if v.kind == "X"]
        s.l_vars = [v for v in self.variables.values() if v.kind == "L"] + s.l_vars
        expected = len(self.links) - len(names) + 1
        assert len(s.closing) == expected, (len(s.closing), expected)
        self._structure = s
        return s

    def _spanning_tree(self, names: Sequence[str]) -> tuple[list[Link], list[Link]]:
        """Kruskal over the links: (tree links, closing links)."""
        index = {n: i for i, n in enumerate(names)}
        parent = list(range(len(names)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        # non-closable links first, so that the links left out of the tree (the closing
        # ones) are closable whenever any choice makes them so
        links = sorted(self.links.values(), key=lambda lk: self.closable(lk))
        tree: list[Link] = []
        closing: list[Link] = []
        for lk in links:
            assert lk.parent is not None and lk.child is not None     # attached links only
            a, b = find(index[lk.parent]), find(index[lk.child])
            if a == b:
                closing.append(lk)
            else:
                parent[a] = b
                tree.append(lk)
        return tree, closing

    def _breadth_first(self, s: Structure, names: Sequence[str], tree: Sequence[Link]) -> None:
        """Depths, tree parents and links of every frame from the root; GraphError if one is unreached."""
        adj: dict[str, list[tuple[str, Link, int]]] = {n: [] for n in names}
        for lk in tree:
            assert lk.parent is not None and lk.child is not None
            adj[lk.parent].append((lk.child, lk, +1))
            adj[lk.child].append((lk.parent, lk, -1))
        s.depth[self.root] = 0
        queue = deque([self.root])
        while queue:
            f = queue.popleft()
            s.order.append(f)
            for g, lk, d in adj[f]:
                if g not in s.depth:
                    s.depth[g] = s.depth[f] + 1
                    s.tree_parent[g] = f
                    s.tree_link[g] = (lk, d)
                    queue.append(g)
        unreached = [n for n in names if n not in s.depth]
        if unreached:
            raise GraphError(f"frame {unreached[0]!r} is not connected to the root frame {self.root!r}"
                             + (f" (and {len(unreached) - 1} more)" if len(unreached) > 1 else ""))

    def _cycle(self, s: Structure, lk: Link) -> list[str]:
        """Names of the links of the fundamental cycle that ``lk`` closes."""
        def path(f: str) -> list[str]:
            out = []
            while f != self.root:
                out.append(f)
                f = s.tree_parent[f]
            return out + [self.root]
        assert lk.parent is not None and lk.child is not None
        pu, pv = path(lk.parent), path(lk.child)
        common = set(pu) & set(pv)
        links = [lk.name]
        for p in (pu, pv):
            for f in p:
                if f in common:
                    break
                links.append(s.tree_link[f][0].name)
        return links

    def _tree_params(self, lk: Link, s: Structure) -> list[Expr]:
        """Return the six expressions of a tree link; local laws become local L variables."""
        defaults = lk.relation.default_params() if lk.relation is not None else None
        exprs = []
        for p in PARAMS:
            if p in lk.pose:
                exprs.append(lk.pose[p])
                continue
            law = lk.laws.get(p)
            if law is None and lk.relation is not None and p in _relation_law_names(lk):
                law = dict(zip(_relation_law_names(lk), lk.relation.laws())).get(p)
            if law is None and defaults and lk.pose == {} and p in defaults:
                law = defaults[p]
            if law is None:
                exprs.append(Expr(0.0))
                continue
            name = f"{lk.name}.{p}"
            if name in self.variables:
                raise GraphError(f"link {lk.name!r}: local parameter name {name!r} clashes with a variable")
            var = Variable(name, "L", law, unit="rad" if p.startswith("r") else "m", local=True)
            s.l_vars.append(var)
            exprs.append(Expr.of(name))
        return exprs

    def _check_variables(self) -> None:
        for lk in self.links.values():
            for p, e in lk.pose.items():
                for v in e.variables():
                    if v not in self.variables:
                        raise GraphError(f"link {lk.name!r}: parameter {p} refers to undeclared variable {v!r}")
            if lk.relation is not None:
                for v in lk.relation.variables():
                    if v not in self.variables:
                        raise GraphError(f"link {lk.name!r}: relation dimensions refer to undeclared variable {v!r}")
                    if self.variables[v].kind == "L":
                        raise GraphError(f"link {lk.name!r}: entity dimensions may depend on unknowns only, "
                                         f"not on free variable {v!r}")
        for name, e, _, _ in self.constraints:
            for v in e.variables():
                if v not in self.variables or self.variables[v].kind != "X":
                    raise GraphError(f"constraint {name!r}: {v!r} is not a declared unknown")

    def complexity(self) -> dict:
        """Return the paper's Table 1/2 figures for this graph."""
        s = self.compile()
        # every closing and tree-relation link has a relation once compiled
        ineq = sum(cast(Relation, lk.relation).inequality_count() for lk in list(s.closing) + list(s.tree_relations))
        return {
            "integration_dim": len(s.l_vars),
            "optimization_dim": len(s.x_vars),
            "cycles": len(s.closing),
            "frames": len(self.frames),
            "links": len(self.links),
            "inequality_constraints": ineq + len(self.constraints),
        }


def _relation_law_names(link: Link) -> list[str]:
    """Names of the relation's laws, in the relation's order."""
    kind = link.relation.kind if link.relation is not None else None
    names: dict[Optional[str], list[str]] = {"point_on_face": ["tz"], "face_on_face": ["tz", "rx", "ry"],
                                             "point_on_sphere": ["distance"], "point_on_cylinder": ["distance"]}
    return names.get(kind, [])
