"""Geometric entities, each with the frame attached to it (paper 5.1.1).

An entity is placed in the graph by attaching its frame to a part frame with a link.
Dimensions are :class:`~bayes_cad_ros.core.expressions.Expr`, so a face's extent can
depend on unknowns (the calibrated box's sizes).

Frame conventions:

* ``Vertex``: origin at the point.
* ``Edge``: from ``a`` to ``b``, both given in the edge frame.
* ``Face``: planar convex polygon in the frame's ``z = 0`` plane, vertices counter-clockwise
  seen from ``+z``; ``+z`` is the outward normal.
* ``Sphere``: origin at the centre.
* ``Cylinder``: origin at the centre of the axis, ``+z`` along the axis, ``length`` total.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .expressions import Expr, ExprLike
from .poses import vect


class Entity:
    """Base class: a named entity whose frame is called ``name``."""

    kind = "entity"

    def __init__(self, name: str) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError("an entity needs a non-empty name")
        self.name = name

    @property
    def frame(self) -> str:
        """Name of the entity's frame."""
        return self.name

    def variables(self) -> set[str]:
        """Variables its dimensions depend on."""
        return set()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class Vertex(Entity):
    """A point (e.g. a probe tip)."""

    kind = "vertex"


class Edge(Entity):
    """A segment between two points given in the entity frame."""

    kind = "edge"

    def __init__(self, name: str, a: ArrayLike, b: ArrayLike) -> None:
        super().__init__(name)
        self.a = np.asarray(a, dtype=float)
        self.b = np.asarray(b, dtype=float)
        if self.a.shape != (3,) or self.b.shape != (3,):
            raise ValueError(f"edge {name!r}: end points must be 3-vectors")


class Face(Entity):
    """A planar convex polygon; vertices (x, y) in the face frame, CCW about +z."""

    kind = "face"

    def __init__(self, name: str, vertices: Iterable[Sequence[ExprLike]]) -> None:
        super().__init__(name)
        self.half_sizes: tuple[Expr, Expr] | None = None
        verts = [(Expr.of(x), Expr.of(y)) for x, y in vertices]
        if len(verts) < 3:
            raise ValueError(f"face {name!r}: a polygon needs at least 3 vertices, got {len(verts)}")
        self.vertices = verts
        if not any(e.coefs for v in verts for e in v):
            self._check_convex_ccw()

    def _check_convex_ccw(self) -> None:
        p = np.array([[v[0].const, v[1].const] for v in self.vertices])
        e = np.roll(p, -1, axis=0) - p
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if not np.all(cross > 0):
            raise ValueError(f"face {self.name!r}: vertices must form a convex polygon, "
                             "counter-clockwise seen from the outward normal (+z)")

    @classmethod
    def rectangle(cls, name: str, half_x: ExprLike, half_y: ExprLike) -> Face:
        """Rectangle centred on the frame origin.

        Parameters
        ----------
        name : str
        half_x, half_y : float, variable name or Expr
            Half sizes along the frame's x and y.

        Returns
        -------
        Face
            With ``half_sizes`` set (the relations' cheaper rectangle test).
        """
        hx, hy = Expr.of(half_x), Expr.of(half_y)
        face = cls(name, [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)])
        face.half_sizes = (hx, hy)    # lets relations use the cheaper |x| <= hx, |y| <= hy test
        return face

    @classmethod
    def from_points(cls, name: str, points: ArrayLike) -> tuple[Face, np.ndarray]:
        """Face from 3-D vertices in a part frame (the paper's ``New_Face``).

        Parameters
        ----------
        name : str
        points : array_like (V, 3)
            At least 3 coplanar, non-collinear vertices, in order.

        Returns
        -------
        face : Face
            Its vertices (V, 2) in its own frame.
        placement : (6,) array
            The pose 6-vector of its frame in the part frame (origin at the centroid, ``x``
            along the first edge, ``z`` the normal by the right-hand rule of the vertex order).
        """
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
            raise ValueError(f"face {name!r}: expected a list of at least 3 points (x, y, z)")
        c = P.mean(axis=0)
        n = np.zeros(3)
        for i in range(len(P)):
            n += np.cross(P[i] - c, P[(i + 1) % len(P)] - c)
        if np.linalg.norm(n) < 1e-12:
            raise ValueError(f"face {name!r}: points are collinear")
        z = n / np.linalg.norm(n)
        x = P[1] - P[0]
        x = x - z * (x @ z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], axis=1)
        T[:3, 3] = c
        local = (P - c) @ T[:3, :3]
        if np.max(np.abs(local[:, 2])) > 1e-9:
            raise ValueError(f"face {name!r}: points are not coplanar")
        return cls(name, [tuple(p) for p in local[:, :2]]), vect(T)

    def variables(self) -> set[str]:
        """Variables the vertices depend on."""
        return set[str]().union(*(e.variables() for v in self.vertices for e in v))

    def scale(self) -> float:
        """Return a nominal size (m) used to relax the in-polygon inequalities."""
        p = np.array([[v[0].const, v[1].const] for v in self.vertices])
        ext = p.max(axis=0) - p.min(axis=0)
        size = float(np.max(ext))
        if size <= 0:
            # dimensions are unknowns: use the coefficient magnitudes as a nominal size
            size = 0.0
            for v in self.vertices:
                for e in v:
                    size = max(size, abs(e.const) + sum(abs(c) for c in e.coefs.values()))
            size = 2.0 * size
        return size if size > 0 else 1.0


class Sphere(Entity):
    """A sphere of a given radius about the frame origin."""

    kind = "sphere"

    def __init__(self, name: str, radius: ExprLike) -> None:
        super().__init__(name)
        self.radius = Expr.of(radius)

    def variables(self) -> set[str]:
        """Variables the radius depends on."""
        return self.radius.variables()


class Cylinder(Entity):
    """A cylinder about the frame's z axis, centred on the origin."""

    kind = "cylinder"

    def __init__(self, name: str, radius: ExprLike, length: ExprLike) -> None:
        super().__init__(name)
        self.radius = Expr.of(radius)
        self.length = Expr.of(length)

    def variables(self) -> set[str]:
        """Variables the dimensions depend on."""
        return self.radius.variables() | self.length.variables()


class Part:
    """A named set of entities sharing one frame (paper's ``New_Part``)."""

    def __init__(self, name: str, entities: Iterable[Entity] = ()) -> None:
        self.name = name
        self.entities = list(entities)

    @property
    def frame(self) -> str:
        """Name of the part's frame."""
        return self.name
