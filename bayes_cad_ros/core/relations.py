"""Geometric relations: the equality laws and inequality constraints an attachment adds.

Attaching two entities (paper 5.1.3) puts a relation on the link between their frames.
The link's six parameters describe the relation's natural pose (for face-on-face, the
pose of face B's *mating* frame, B's frame turned by pi about x, in face A's frame, so
that the zero pose means coplanar with opposite normals).  ``post`` is the fixed
transform from that natural pose to the child frame.

Each relation evaluates, batched over a stack of relations of one signature,

* ``log_terms``: the log of its laws and relaxed inequality kernels on the closing pose;
* ``gauss_features``: the features whose laws are Gaussian-like (for the Laplace proposal).

Arrays: the closing pose (child frame in parent frame) arrives as its translation ``t``
(B, ..., 3) and, for relations that need it (``rotation_features``), its rotation ``R``
(B, ..., 3, 3), else ``None``; ``geom`` is (B, ..., m) (the relation's dimension
expressions evaluated); laws are stacked with parameters of shape (B,).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence, cast

import numpy as np
from numpy.typing import ArrayLike

from .distributions import Distribution, FloatOrArray, HalfGaussian, Inequality, Uniform
from .expressions import Expr
from .poses import PARAMS, euler_from_matrix, wrap_angle

if TYPE_CHECKING:
    from .geometry import Cylinder, Entity, Face, Sphere

#: ``(features, laws)`` of :meth:`Relation.batch_gauss`: features (B, ...) and their laws
GaussFeatures = tuple[list[np.ndarray], list[Distribution]]
#: ``(features, targets, scales)`` of :meth:`Relation.batch_repair`, each a list of (B, ...) arrays
RepairTerms = tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]

FLIP = np.diag([1.0, -1.0, -1.0, 1.0])


def polygon_inequalities(x: np.ndarray, y: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Signed distances outside each edge of convex CCW polygons; <= 0 inside.

    Parameters
    ----------
    x, y : (...,) arrays
        Points.
    verts : (..., V, 2) array
        Polygon vertices, counter-clockwise, broadcastable against the points.

    Returns
    -------
    (..., V) array
        Distance of each point outside each edge's line (negative inside).
    """
    nx, ny, off = _edge_lines(verts)
    return nx * x[..., None] + ny * y[..., None] - off


def _edge_lines(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outward unit normals and offsets of the polygon edges: c = n . p - off."""
    e = np.roll(verts, -1, axis=-2) - verts
    length = np.sqrt(np.sum(e * e, axis=-1))
    length = np.where(length > 0, length, 1.0)
    nx, ny = e[..., 1] / length, -e[..., 0] / length
    return nx, ny, nx * verts[..., 0] + ny * verts[..., 1]


def _polygon_log(x: np.ndarray, y: np.ndarray, verts: np.ndarray, scale: ArrayLike, T: float) -> np.ndarray:
    """Sum over edges of relaxed in-polygon kernels, (...); ``scale`` per batch (B,)."""
    nx, ny, off = _edge_lines(verts)
    if T <= 0.0:
        inside = np.ones(np.broadcast_shapes(x.shape, verts.shape[:-2]), dtype=bool)
        for i in range(verts.shape[-2]):
            inside &= nx[..., i] * x + ny[..., i] * y <= off[..., i]
        return np.where(inside, 0.0, -np.inf)
    acc: FloatOrArray = 0.0
    for i in range(verts.shape[-2]):
        c = np.maximum(nx[..., i] * x + ny[..., i] * y - off[..., i], 0.0)
        acc = acc + c * c
    w = np.asarray(scale, dtype=float).reshape((-1,) + (1,) * (np.ndim(acc) - 1)) * T
    return -0.5 * acc / (w * w)


def _rectangle_log(x: np.ndarray, y: np.ndarray, half: np.ndarray, scale: ArrayLike, T: float) -> np.ndarray:
    """Relaxed in-rectangle kernel for centred rectangles, ``half`` (..., 2) half sizes.

    Same value as :func:`_polygon_log` on the four edges (opposite edges cannot both be
    violated), with two tests instead of four.
    """
    # in place on the fresh |x|, |y| (x, y are strided views of (..., 3) poses): the plain
    # formula's operations in its order, bit for bit, with a third of the full-size passes
    # and allocations (~300 calls on 10^5 elements per paper calibration solve)
    dx = _into(np.subtract, np.abs(x), half[..., 0])
    dy = _into(np.subtract, np.abs(y), half[..., 1])
    if T <= 0.0:
        return np.where((dx <= 0.0) & (dy <= 0.0), 0.0, -np.inf)
    np.maximum(dx, 0.0, out=dx)
    np.maximum(dy, 0.0, out=dy)
    dx *= dx
    dy *= dy
    s = _into(np.add, dx, dy)
    s *= -0.5
    w = np.asarray(scale, dtype=float).reshape((-1,) + (1,) * (np.ndim(s) - 1)) * T
    s /= w * w
    return s


def _into(op: np.ufunc, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``op(a, b)``, written into ``a`` (a temporary of the caller's) when the result has its shape."""
    if np.broadcast_shapes(a.shape, np.shape(b)) == a.shape:
        return op(a, b, out=a)
    return op(a, b)


def _in_face_log(face: Face, t: np.ndarray, geom: np.ndarray, scale: ArrayLike, T: float) -> np.ndarray:
    """Relaxed kernel of ``(tx, ty)`` inside a face (rectangle fast path or convex polygon)."""
    if face.half_sizes is not None:
        return _rectangle_log(t[..., 0], t[..., 1], geom, scale, T)
    return _polygon_log(t[..., 0], t[..., 1], geom.reshape(geom.shape[:-1] + (-1, 2)), scale, T)


def _ineq_log(c: np.ndarray, scale: ArrayLike, T: float) -> np.ndarray:
    """Sum over the last axis of relaxed ``c <= 0`` kernels with per-batch scale (B,)."""
    return cast(np.ndarray, Inequality(scale).log_kernel(c, T)).sum(axis=-1)


class Relation:
    """Base class of a relation between the frames of a link."""

    kind = "relation"
    post = np.eye(4)
    rotation_features = False

    def exprs(self) -> list[Expr]:
        """Dimension expressions (vertex coordinates, radii), evaluated into ``geom``."""
        return []

    def laws(self) -> list[Distribution]:
        """Return the relation's laws, in a fixed order."""
        return []

    def inequality_count(self) -> int:
        """Return the number of scalar inequality constraints."""
        return 0

    def inequality_scale(self) -> float:
        """Length scale of the inequalities' relaxation."""
        return 1.0

    def signature(self) -> tuple[Any, ...]:
        """Relations with equal signatures are evaluated in one batch."""
        return (self.kind, len(self.exprs())) + tuple(type(law) for law in self.laws())

    def variables(self) -> set[str]:
        """Variables the dimensions depend on."""
        return set[str]().union(*(e.variables() for e in self.exprs())) if self.exprs() else set()

    def default_params(self) -> Optional[dict[str, Distribution]]:
        """Return the sampling laws of the link parameters when the link is not a closing link."""
        return {}

    # Batched evaluation: called on one representative of a batch with the batch's stacked
    # laws (parameters (B,)), inequality scales (B,) and geometry (B, ..., m).
    def batch_log_terms(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                        scale: np.ndarray, T: float, tree: bool = False) -> FloatOrArray:
        """Log of laws x inequality kernels.

        Parameters
        ----------
        t : (B, ..., 3) array
            Translation of the closing pose (child frame in parent frame).
        R : (B, ..., 3, 3) array or None
            Its rotation, given when ``rotation_features``.
        geom : (B, ..., m) array
            The dimension expressions (:meth:`exprs`) evaluated.
        laws : list of Distribution
            The batch's stacked laws (parameters (B,)), in :meth:`laws` order.
        scale : (B,) array
            Inequality relaxation scales.
        T : float
            Temperature.
        tree : bool
            Inequalities only (a relation inside the spanning tree, its laws sampled).

        Returns
        -------
        (B, ...) array
        """
        raise NotImplementedError

    def batch_log_sum(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                      scale: np.ndarray, T: float, tree: bool = False, kernels: Any = None) -> FloatOrArray:
        """Sum :meth:`batch_log_terms` over the batch axis: (...) array.

        ``kernels``: the :mod:`.kernels` module when compiled kernels are on (passed in: this
        module imports none); a relation may use one that fuses its terms and the sum.
        """
        return np.asarray(self.batch_log_terms(t, R, geom, laws, scale, T, tree=tree)).sum(axis=0)

    def batch_gauss(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                    T: float) -> GaussFeatures:
        """Return the features whose stacked laws inform the proposal.

        Parameters
        ----------
        t, R, geom, laws, T
            As in :meth:`batch_log_terms`.

        Returns
        -------
        features : list of (B, ...) arrays
        laws : list of Distribution
            Their laws (those with a Gaussian approximation at ``T``).
        """
        raise NotImplementedError

    def batch_repair(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray,
                     laws: Sequence[Distribution]) -> RepairTerms:
        """Return the features pulled to their targets by the nominal repair.

        Default: the features whose laws inform the proposal, to the laws' means, in
        units of their standard deviations.

        Parameters
        ----------
        t, R, geom, laws
            As in :meth:`batch_log_terms`.

        Returns
        -------
        features, targets, scales : lists of (B, ...) arrays (targets and scales broadcastable)
        """
        feats, chosen = self.batch_gauss(t, R, geom, laws, 0.0)
        targets: list[np.ndarray] = []
        scales: list[np.ndarray] = []
        for f, law in zip(feats, chosen):
            # the chosen laws are those with a Gaussian approximation (see _gauss_select)
            mean, sd = cast(tuple[FloatOrArray, FloatOrArray], law.gaussian_approx(0.0))
            targets.append(np.asarray(mean, dtype=float))
            scales.append(np.asarray(sd, dtype=float))
        return feats, targets, scales


class PoseLaws(Relation):
    """A plain link used as a closing link: one law per pose parameter."""

    kind = "pose"

    def __init__(self, laws: Mapping[str, Distribution]) -> None:
        missing = [p for p in PARAMS if p not in laws]
        if missing:
            raise ValueError(f"a closing link needs a law on every parameter; missing {missing}")
        self._laws = [laws[p] for p in PARAMS]
        self.rotation_features = any(not _is_free_angle(law) for law in self._laws[3:])

    def laws(self) -> list[Distribution]:
        """Laws for tx, ty, tz, rx, ry, rz."""
        return self._laws

    def signature(self) -> tuple[Any, ...]:
        """Batch by law kinds and by whether rotations are needed."""
        return super().signature() + (self.rotation_features,)

    @staticmethod
    def features(t: np.ndarray, R: Optional[np.ndarray]) -> list[np.ndarray]:
        """Return the six pose parameters (rotations only if R is given).

        Parameters
        ----------
        t : (..., 3) array
        R : (..., 3, 3) array or None

        Returns
        -------
        list of six (or three) (...,) arrays
            ``tx, ty, tz`` and, with ``R``, ``rx, ry, rz``.
        """
        feats = [t[..., 0], t[..., 1], t[..., 2]]
        if R is not None:
            feats.extend(euler_from_matrix(R))
        return feats

    def batch_log_terms(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                        scale: np.ndarray, T: float, tree: bool = False) -> FloatOrArray:
        """Sum of the six parameter laws."""
        if tree:
            return np.zeros(t.shape[:-1])
        feats = self.features(t, R)
        out: FloatOrArray = 0.0
        for i, (f, law) in enumerate(zip(feats, laws)):
            if i >= 3:
                f = _wrap_for(law, f)
            out = out + law.log_kernel(f, T)
        return out

    def batch_gauss(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                    T: float) -> GaussFeatures:
        """Features with Gaussian-like laws and their (mean, std)."""
        feats = self.features(t, R)
        return _gauss_select(feats, laws, T, angular=(False, False, False, True, True, True))


def _is_free_angle(law: Distribution) -> bool:
    return isinstance(law, Uniform) and float(np.min(law.low)) <= -np.pi + 1e-9 and float(np.max(law.high)) >= np.pi - 1e-9


def _wrap_for(law: Distribution, f: np.ndarray) -> np.ndarray:
    center = law.moments()[0] if not isinstance(law, Uniform) else 0.5 * (law.low + law.high)
    center = np.asarray(center, dtype=float)
    c = center.reshape(center.shape + (1,) * (f.ndim - center.ndim)) if center.ndim else center
    return c + wrap_angle(f - c)


def _gauss_select(feats: Sequence[np.ndarray], laws: Sequence[Distribution], T: float,
                  angular: Optional[Sequence[bool]] = None) -> GaussFeatures:
    """Pick the features whose laws inform a Gaussian proposal at temperature T.

    Returns ``(features, laws)``; flat laws and inequalities are left to the weights.
    """
    out: list[np.ndarray] = []
    chosen: list[Distribution] = []
    for i, (f, law) in enumerate(zip(feats, laws)):
        if law.gaussian_approx(T) is None:
            continue
        if angular is not None and angular[i]:
            f = _wrap_for(law, f)
        out.append(f)
        chosen.append(law)
    return out, chosen


class PointOnFace(Relation):
    """A point (child) on a face (parent): ``tz`` follows ``law``, ``(tx, ty)`` in the polygon."""

    kind = "point_on_face"

    def __init__(self, face: Face, law: Distribution) -> None:
        self.face = face
        self.law = law

    def exprs(self) -> list[Expr]:
        """Half sizes of a centred rectangle, else vertex coordinates x0, y0, x1, y1, ..."""
        if self.face.half_sizes is not None:
            return list(self.face.half_sizes)
        return [e for v in self.face.vertices for e in v]

    def signature(self) -> tuple[Any, ...]:
        """Rectangles and general polygons are evaluated in separate batches."""
        return super().signature() + (self.face.half_sizes is not None,)

    def laws(self) -> list[Distribution]:
        """Return the distance law along the normal."""
        return [self.law]

    def inequality_count(self) -> int:
        """One per polygon edge."""
        return len(self.face.vertices)

    def inequality_scale(self) -> float:
        """Return the face size."""
        return self.face.scale()

    def default_params(self) -> Optional[dict[str, Distribution]]:
        """Return the sampling laws when the point-on-face link is not closing (constant faces only)."""
        if self.face.variables():
            return None
        p = np.array([[v[0].const, v[1].const] for v in self.face.vertices])
        free = Uniform(-np.pi, np.pi)
        return {"tx": Uniform(p[:, 0].min(), p[:, 0].max()), "ty": Uniform(p[:, 1].min(), p[:, 1].max()),
                "tz": self.law, "rx": free, "ry": free, "rz": free}

    def batch_log_terms(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                        scale: np.ndarray, T: float, tree: bool = False) -> FloatOrArray:
        """Distance law times relaxed in-polygon kernel."""
        ineq = _in_face_log(self.face, t, geom, scale, T)
        if tree:
            return ineq
        return laws[0].log_kernel(t[..., 2], T) + ineq

    def batch_log_sum(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                      scale: np.ndarray, T: float, tree: bool = False, kernels: Any = None) -> FloatOrArray:
        """Sum the terms over the batch; rectangles with half-Gaussian laws (the paper's contacts) fused with ``kernels``."""
        if kernels is not None and not tree and self.face.half_sizes is not None and isinstance(laws[0], HalfGaussian):
            fast = kernels.rect_half_gauss_sum(t, geom, scale, laws[0], T)
            if fast is not None:
                return fast
        return super().batch_log_sum(t, R, geom, laws, scale, T, tree=tree)

    def batch_gauss(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                    T: float) -> GaussFeatures:
        """Return tz and its law's Gaussian approximation."""
        return _gauss_select([t[..., 2]], laws, T)


class FaceOnFace(Relation):
    """Face B (child) on face A (parent): laws on tz, rx, ry of B's mating frame in A's frame.

    ``tx, ty`` (B's centroid in A's plane) must lie inside A's polygon (one inequality per
    edge of A); ``rz`` is free.
    """

    kind = "face_on_face"
    post = FLIP
    rotation_features = True

    def __init__(self, face_a: Face, face_b: Face, tz_law: Distribution, rx_law: Distribution,
                 ry_law: Distribution) -> None:
        self.face_a = face_a
        self.face_b = face_b
        self._laws = [tz_law, rx_law, ry_law]

    def exprs(self) -> list[Expr]:
        """Half sizes of face A if a centred rectangle, else its vertex coordinates."""
        if self.face_a.half_sizes is not None:
            return list(self.face_a.half_sizes)
        return [e for v in self.face_a.vertices for e in v]

    def signature(self) -> tuple[Any, ...]:
        """Rectangles and general polygons are evaluated in separate batches."""
        return super().signature() + (self.face_a.half_sizes is not None,)

    def laws(self) -> list[Distribution]:
        """Laws on tz, rx, ry."""
        return self._laws

    def inequality_count(self) -> int:
        """One per edge of face A."""
        return len(self.face_a.vertices)

    def inequality_scale(self) -> float:
        """Face A's size."""
        return self.face_a.scale()

    @staticmethod
    def mating(R: np.ndarray) -> np.ndarray:
        """Rotation of B's mating frame (B turned by pi about x) in A's frame.

        Parameters
        ----------
        R : (..., 3, 3) array
            B's rotation in A.

        Returns
        -------
        (..., 3, 3) array
        """
        M = R.copy()
        M[..., :, 1:3] *= -1.0
        return M

    def batch_log_terms(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                        scale: np.ndarray, T: float, tree: bool = False) -> FloatOrArray:
        """Laws on tz, rx, ry and the overlap inequalities."""
        ineq = _in_face_log(self.face_a, t, geom, scale, T)
        if tree:
            return ineq
        rx, ry, _ = euler_from_matrix(self.mating(cast(np.ndarray, R)))      # rotation_features: R is given
        return (laws[0].log_kernel(t[..., 2], T) + laws[1].log_kernel(_wrap_for(laws[1], rx), T)
                + laws[2].log_kernel(_wrap_for(laws[2], ry), T) + ineq)

    def batch_gauss(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                    T: float) -> GaussFeatures:
        """tz, rx, ry."""
        rx, ry, _ = euler_from_matrix(self.mating(cast(np.ndarray, R)))      # rotation_features: R is given
        return _gauss_select([t[..., 2], rx, ry], laws, T, angular=(False, True, True))

    def batch_repair(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray,
                     laws: Sequence[Distribution]) -> RepairTerms:
        """tz, rx, ry to their means, and B's centroid softly towards A's centre (overlap)."""
        feats, targets, scales = super().batch_repair(t, R, geom, laws)
        size = np.max(np.abs(geom), axis=-1) + 1e-12          # (B, ...) half size of face A
        for k in (0, 1):
            feats.append(t[..., k])
            targets.append(np.zeros(t.shape[0]))
            scales.append(np.broadcast_to(size, t[..., k].shape))
        return feats, targets, scales


class PointOnSphere(Relation):
    """A point (child) on a sphere (parent): ``|t| - r`` follows ``law``."""

    kind = "point_on_sphere"

    def __init__(self, sphere: Sphere, law: Distribution) -> None:
        self.sphere = sphere
        self.law = law

    def exprs(self) -> list[Expr]:
        """Return the radius."""
        return [self.sphere.radius]

    def laws(self) -> list[Distribution]:
        """Return the distance law."""
        return [self.law]

    @staticmethod
    def distance(t: np.ndarray, geom: np.ndarray) -> np.ndarray:
        """Signed distance of the point to the sphere surface.

        Parameters
        ----------
        t : (B, ..., 3) array
            The point in the sphere's frame.
        geom : (B, ..., 1) array
            The radius.

        Returns
        -------
        (B, ...) array
        """
        return np.sqrt(np.sum(t * t, axis=-1)) - geom[..., 0]

    def batch_log_terms(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                        scale: np.ndarray, T: float, tree: bool = False) -> FloatOrArray:
        """Law on the distance to the surface."""
        return laws[0].log_kernel(self.distance(t, geom), T)

    def batch_gauss(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                    T: float) -> GaussFeatures:
        """Return the distance feature."""
        return _gauss_select([self.distance(t, geom)], laws, T)


class PointOnCylinder(Relation):
    """A point (child) on a cylinder's side (parent): radial distance follows ``law``, |tz| <= L/2."""

    kind = "point_on_cylinder"

    def __init__(self, cylinder: Cylinder, law: Distribution) -> None:
        self.cylinder = cylinder
        self.law = law

    def exprs(self) -> list[Expr]:
        """Radius and length."""
        return [self.cylinder.radius, self.cylinder.length]

    def laws(self) -> list[Distribution]:
        """Return the radial distance law."""
        return [self.law]

    def inequality_count(self) -> int:
        """Both ends of the cylinder."""
        return 2

    def inequality_scale(self) -> float:
        """Return the length."""
        return max(self.cylinder.length.const, 1e-3) if self.cylinder.length.is_const else 1.0

    @staticmethod
    def distance(t: np.ndarray, geom: np.ndarray) -> np.ndarray:
        """Signed radial distance of the point to the side.

        Parameters
        ----------
        t : (B, ..., 3) array
            The point in the cylinder's frame.
        geom : (B, ..., 2) array
            Radius and length.

        Returns
        -------
        (B, ...) array
        """
        return np.hypot(t[..., 0], t[..., 1]) - geom[..., 0]

    def batch_log_terms(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                        scale: np.ndarray, T: float, tree: bool = False) -> FloatOrArray:
        """Radial law and the two end inequalities."""
        tz = t[..., 2]
        half = 0.5 * geom[..., 1]
        ineq = _ineq_log(np.stack([tz - half, -tz - half], axis=-1), scale[:, None], T)
        return laws[0].log_kernel(self.distance(t, geom), T) + ineq

    def batch_gauss(self, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray, laws: Sequence[Distribution],
                    T: float) -> GaussFeatures:
        """Return the radial distance feature."""
        return _gauss_select([self.distance(t, geom)], laws, T)


def relation_for(parent: Entity, child: Entity, laws: Mapping[str, Distribution]) -> Relation:
    """Return the relation implied by attaching entity ``child`` to entity ``parent``.

    Parameters
    ----------
    parent, child : Entity
    laws : mapping
        Law names to distributions: ``tz`` (point-on-face, face-on-face), ``rx``, ``ry``
        (face-on-face), ``distance`` (point-on-sphere, point-on-cylinder).

    Returns
    -------
    Relation

    Raises
    ------
    ValueError
        A pair of entity kinds without a relation, or a missing law.
    """
    from .geometry import Cylinder, Face, Sphere, Vertex

    def need(*names: str) -> list[Distribution]:
        missing = [n for n in names if n not in laws]
        if missing:
            raise ValueError(f"relation {parent.kind}-{child.kind} needs laws {list(names)}; missing {missing}")
        return [laws[n] for n in names]

    if isinstance(parent, Face) and isinstance(child, Vertex):
        return PointOnFace(parent, *need("tz"))
    if isinstance(parent, Face) and isinstance(child, Face):
        return FaceOnFace(parent, child, *need("tz", "rx", "ry"))
    if isinstance(parent, Sphere) and isinstance(child, Vertex):
        return PointOnSphere(parent, *need("distance"))
    if isinstance(parent, Cylinder) and isinstance(child, Vertex):
        return PointOnCylinder(parent, *need("distance"))
    raise ValueError(f"no relation between a {parent.kind} (parent) and a {child.kind} (child); "
                     "supported: face-vertex, face-face, sphere-vertex, cylinder-vertex")


__all__ = ["Relation", "PoseLaws", "PointOnFace", "FaceOnFace", "PointOnSphere", "PointOnCylinder",
           "relation_for", "polygon_inequalities", "FLIP"]
