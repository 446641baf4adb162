"""Candidate probe touches from a built graph: points, approach directions, nominal IK.

A candidate is one touch an operator (or a program) could make: a point on a touchable
artefact (a face inside its margins, a sphere, a cylinder's side), an approach direction
(the tool axis, tilted up to ``max_tilt`` from the inward normal), and the arm's nominal
joint configurations at the *stand-off* pose (``stand_off`` metres back along the tool
axis) and at the contact pose.  The configurations come from a batched damped
least-squares IK on the nominal arm (joint zeros at their prior means); candidates whose
IK does not converge, leaves the joint limits, jumps branch between stand-off and contact
or brings the arm into an artefact or below the table are dropped.

Arrays: ``C`` candidates, ``n`` moving joints; points and axes in the graph's root frame
(REP 103, metres).
"""

import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..core.graph import KinematicGraph
from ..core.model import Model
from ..core.robots import FIXED, REVOLUTE, SerialChain
from ..core.poses import mat

KINDS = ("face", "sphere", "cylinder")


@dataclass
class CandidateOptions:
    """How candidates are laid out (metres, radians)."""

    spacing: float = 0.06            # grid step of points on faces and cylinders; sphere point spacing
    margin: float = 0.03             # keep points this far inside a face's edges / a cylinder's ends
    max_tilt: float = math.radians(45.0)
    n_tilt: int = 2                  # tilt levels above 0 (0 < t <= max_tilt)
    n_azimuth: int = 8               # azimuths per tilt level
    stand_off: float = 0.02          # stand-off distance before contact along the tool axis
    clearance: float = 0.005         # arm and probe must keep this far from every artefact
    floor_z: Optional[float] = None            # root-frame z of a table the arm must stay above (None: no table)
    max_branch_jump: float = 0.5     # rad: stand-off and contact configurations on one IK branch
    max_stand_off: float = 0.10      # the stand-off moves back (up to this) where the artefact may be closer

    def validate(self) -> "CandidateOptions":
        """Raise ValueError naming the first bad option."""
        for name in ("spacing", "stand_off"):
            if not getattr(self, name) > 0:
                raise ValueError(f"candidates.{name}: expected > 0, got {getattr(self, name)!r}")
        if not 0 <= self.max_tilt < math.pi / 2:
            raise ValueError(f"candidates.max_tilt: expected 0 <= tilt < pi/2, got {self.max_tilt!r}")
        for name in ("n_tilt", "n_azimuth"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise ValueError(f"candidates.{name}: expected an integer >= 0, got {getattr(self, name)!r}")
        if self.margin < 0 or self.clearance < 0:
            raise ValueError("candidates.margin and candidates.clearance must be >= 0")
        return self


@dataclass
class Artefact:
    """A touchable entity of the graph."""

    name: str
    kind: str
    entity: Any                      # Face, Sphere or Cylinder (core.geometry)
    part: str                        # the frame the entity hangs from (faces of one part form a solid)


@dataclass
class Candidates:
    """Candidate touches, one row each (struct of arrays)."""

    artefacts: list                  # Artefact list; ``artefact`` indexes it
    artefact: np.ndarray             # (C,) int
    point: np.ndarray                # (C, 3) contact point on the artefact (root frame)
    normal: np.ndarray               # (C, 3) outward normal there
    axis: np.ndarray                 # (C, 3) tool axis (approach direction, unit)
    tilt: np.ndarray                 # (C,) angle between the axis and the inward normal
    local: np.ndarray                # (C, 3) contact point in the artefact frame
    q_contact: Any = None     # (C, n) nominal joint configuration at contact
    q_standoff: Any = None    # (C, n) ... at the stand-off pose
    T_contact: Any = None     # (C, 4, 4) nominal tool pose at contact (root frame)
    T_standoff: Any = None    # (C, 4, 4)
    stand_off: Any = None     # (C,) distance of the stand-off from the contact along the axis
    max_travel: Any = None    # (C,) travel from the stand-off that reaches the artefact (posterior draws)
    joint_names: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.artefact)

    def subset(self, keep: np.ndarray) -> "Candidates":
        """Return the candidates where ``keep`` (bool mask or indices) holds."""
        out = {}
        for k, v in self.__dict__.items():
            out[k] = v[keep] if isinstance(v, np.ndarray) else v
        return Candidates(**out)

    def names(self) -> list[str]:
        """Artefact name of each candidate."""
        return [self.artefacts[i].name for i in self.artefact]


# ---------------------------------------------------------------------- graph access
def touchable_artefacts(graph: KinematicGraph, names: Optional[Sequence[str]] = None) -> list[Artefact]:
    """Faces, spheres and cylinders of the graph (or those named), with their parent frames."""
    s = graph.compile()
    found = {f: e for f, e in graph.frames.items() if e is not None and getattr(e, "kind", None) in KINDS}
    if names is not None:
        missing = [n for n in names if n not in found]
        if missing:
            raise KeyError(f"touchable artefacts {missing} are not faces, spheres or cylinders of the graph; "
                           f"expected some of {sorted(found)}")
        found = {n: found[n] for n in names}
    return [Artefact(n, e.kind, e, s.tree_parent.get(n, graph.root)) for n, e in found.items()]


def eval_expr(expr: Any, X: np.ndarray, x_index: Mapping[str, int]) -> np.ndarray:
    """Value of an affine expression at unknowns ``X`` (P, dx) -> (P,)."""
    out = np.full(X.shape[0], expr.const)
    for v, c in expr.coefs.items():
        if v not in x_index:
            raise KeyError(f"dimension depends on {v!r}, which is not an unknown")
        out = out + c * X[:, x_index[v]]
    return out


def artefact_geometry(art: Artefact, X: np.ndarray, x_index: Mapping[str, int]) -> np.ndarray:
    """Dimensions at X (P, dx): face vertices (P, V, 2); sphere (P, 1) radius; cylinder (P, 2) radius, length."""
    e = art.entity
    if art.kind == "face":
        return np.stack([np.stack([eval_expr(a, X, x_index), eval_expr(b, X, x_index)], axis=-1)
                         for a, b in e.vertices], axis=1)
    if art.kind == "sphere":
        return eval_expr(e.radius, X, x_index)[:, None]
    return np.stack([eval_expr(e.radius, X, x_index), eval_expr(e.length, X, x_index)], axis=-1)


def frame_model(graph: KinematicGraph, frames: Sequence[str]) -> Model:
    """Return a :class:`Model` that can evaluate the poses of ``frames``."""
    return Model(graph, extra_frames=list(frames))


def frame_poses(model: Model, names: Sequence[str], X: np.ndarray, L: Optional[np.ndarray] = None) -> np.ndarray:
    """Root-frame poses of named frames: X (P, dx), L (N, dl) -> (len(names), P, N, 4, 4)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if L is None:
        L = model.l_moments()[0][None] if model.dl else np.zeros((1, 0))
    L = np.atleast_2d(L)
    T = model.frame_poses(list(names), X, L[None])
    return np.broadcast_to(T, (len(names), X.shape[0], L.shape[0], 4, 4))


# ---------------------------------------------------------------------- surface points
def polygon_inward_distance(pts: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Distance of 2-D points inside convex CCW polygons to the nearest edge (< 0 outside).

    ``pts`` (..., 2) and ``verts`` (V, 2) or (..., V, 2), broadcast: returns (...).
    """
    e = np.roll(verts, -1, axis=-2) - verts
    length = np.maximum(np.linalg.norm(e, axis=-1), 1e-12)
    nx, ny = e[..., 1] / length, -e[..., 0] / length      # outward edge normals (..., V)
    off = nx * verts[..., 0] + ny * verts[..., 1]
    return np.min(off - (pts[..., 0, None] * nx + pts[..., 1, None] * ny), axis=-1)


def face_points(verts: np.ndarray, spacing: float, margin: float) -> np.ndarray:
    """Grid points (k, 2) on a convex polygon, at least ``margin`` inside its edges."""
    lo, hi = verts.min(axis=0) + margin, verts.max(axis=0) - margin
    if np.any(hi < lo):
        return np.zeros((0, 2))
    axes = []
    for a, b in zip(lo, hi):
        k = int(math.floor((b - a) / spacing + 1e-9)) + 1
        c = 0.5 * (a + b)
        axes.append(c + spacing * (np.arange(k) - 0.5 * (k - 1)))
    P = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    return P[polygon_inward_distance(P, verts) >= margin - 1e-12]


def _sphere_points(r: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Fibonacci points on a sphere: local points (k, 3) and normals (k, 3)."""
    k = max(8, int(round(4 * math.pi * r * r / (spacing * spacing))))
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    phi = math.pi * (1 + 5 ** 0.5) * i
    u = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=-1)
    return r * u, u


def _cylinder_points(r: float, length: float, spacing: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on a cylinder's side, ``margin`` from its ends: local points and normals."""
    n_around = max(6, int(round(2 * math.pi * r / spacing)))
    half = 0.5 * length - margin
    if half < 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    k = int(math.floor(2 * half / spacing + 1e-9)) + 1
    z = spacing * (np.arange(k) - 0.5 * (k - 1))
    phi = 2 * math.pi * np.arange(n_around) / n_around
    Z, PHI = np.meshgrid(z, phi, indexing="ij")
    u = np.stack([np.cos(PHI), np.sin(PHI), np.zeros_like(PHI)], axis=-1).reshape(-1, 3)
    return np.concatenate([r * u[:, :2], Z.reshape(-1, 1)], axis=1), u


def surface_points(art: Artefact, T: np.ndarray, dims: np.ndarray, opt: CandidateOptions
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Local points (k, 3), local outward normals (k, 3) on one artefact; T (4, 4), dims at the estimate."""
    if art.kind == "face":
        p2 = face_points(dims, opt.spacing, opt.margin)
        local = np.concatenate([p2, np.zeros((len(p2), 1))], axis=1)
        return local, np.tile([0.0, 0.0, 1.0], (len(p2), 1))
    if art.kind == "sphere":
        return _sphere_points(float(dims[0]), opt.spacing)
    return _cylinder_points(float(dims[0]), float(dims[1]), opt.spacing, opt.margin)


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (k, 3) each, orthogonal to unit normals n (k, 3)."""
    ref = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(ref, n)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


def approach_axes(normal: np.ndarray, t1: np.ndarray, t2: np.ndarray, opt: CandidateOptions
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Tool axes (k, D, 3) tilted from the inward normal, and their tilts (D,)."""
    tilt_list, azim_list = [0.0], [0.0]
    for i in range(1, opt.n_tilt + 1):
        for j in range(opt.n_azimuth):
            tilt_list.append(opt.max_tilt * i / opt.n_tilt)
            azim_list.append(2 * math.pi * j / max(opt.n_azimuth, 1))
    tilts, azim = np.array(tilt_list), np.array(azim_list)
    if opt.max_tilt == 0 or opt.n_azimuth == 0:
        tilts, azim = tilts[:1], azim[:1]
    side = np.cos(azim)[None, :, None] * t1[:, None] + np.sin(azim)[None, :, None] * t2[:, None]
    ax = -np.cos(tilts)[None, :, None] * normal[:, None] + np.sin(tilts)[None, :, None] * side
    return ax, tilts


def layout(graph: KinematicGraph, artefacts: Sequence[Artefact], x: np.ndarray, opt: CandidateOptions,
           model: Optional[Model] = None) -> "Candidates":
    """Candidate points and approach axes on every artefact at the estimate ``x`` (no IK yet)."""
    model = model or frame_model(graph, [a.name for a in artefacts])
    x = np.asarray(x, dtype=float)[None]
    poses = frame_poses(model, [a.name for a in artefacts], x)[:, 0, 0]
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("artefact", "point", "normal", "axis", "tilt", "local")}
    for i, (art, T) in enumerate(zip(artefacts, poses)):
        local, n_local = surface_points(art, T, artefact_geometry(art, x, model.x_index)[0], opt)
        if not len(local):
            continue
        p = local @ T[:3, :3].T + T[:3, 3]
        n = n_local @ T[:3, :3].T
        t1, t2 = _tangents(n)
        if art.kind == "face":              # the face's own axes: azimuth 0 along its x
            t1, t2 = np.tile(T[:3, 0], (len(p), 1)), np.tile(T[:3, 1], (len(p), 1))
        ax, tilts = approach_axes(n, t1, t2, opt)
        D = len(tilts)
        rows["artefact"].append(np.full(len(p) * D, i))
        for key, v in (("point", p), ("normal", n), ("local", local)):
            rows[key].append(np.repeat(v, D, axis=0))
        rows["axis"].append(ax.reshape(-1, 3))
        rows["tilt"].append(np.tile(tilts, len(p)))
    if not rows["artefact"]:
        raise ValueError("no candidate points: every artefact is smaller than twice the margin")
    cat: dict[str, Any] = {k: np.concatenate(v) for k, v in rows.items()}
    return Candidates(artefacts=list(artefacts), **cat)


# ---------------------------------------------------------------------- arm kinematics
def chain_frames(arm: SerialChain, q: np.ndarray, delta: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames after each moving joint (..., n, 4, 4) and the tool pose (..., 4, 4); batched FK.

    The same product as :meth:`SerialChain.fk` (a revolute joint is its origin pose then
    ``Rz(theta)``, a prismatic one its origin then ``Tz(theta)``), keeping the joint
    frames for the Jacobian: a joint turns about, or slides along, the z axis of the frame
    after it.  The origin matrices are built once; the joint motion is written out.
    """
    q = np.asarray(q, dtype=float)
    offsets, base, origins, tool = _chain_constants(arm)
    theta = q + offsets
    if delta is not None:
        theta = theta + delta
    T = np.broadcast_to(base, q.shape[:-1] + (4, 4))
    frames, k = [], 0
    for j, O in zip(arm.all_joints, origins):
        if j.kind == FIXED:
            T = T @ O
            continue
        A = np.matmul(T, O)
        M = np.array(A)
        if j.kind == REVOLUTE:
            c, s = np.cos(theta[..., k])[..., None], np.sin(theta[..., k])[..., None]
            M[..., :, 0] = A[..., :, 0] * c + A[..., :, 1] * s
            M[..., :, 1] = A[..., :, 1] * c - A[..., :, 0] * s
        else:
            M[..., :, 3] = A[..., :, 3] + A[..., :, 2] * theta[..., k, None]
        T = M
        frames.append(T)
        k += 1
    return np.stack(frames, axis=-3), T @ tool


_CONSTANTS: "weakref.WeakKeyDictionary[SerialChain, tuple]" = weakref.WeakKeyDictionary()


def _chain_constants(arm: SerialChain) -> tuple:
    """Joint offsets, base, origin and tool matrices of a numeric chain (built once per chain: IK calls FK often)."""
    out = _CONSTANTS.get(arm)
    if out is None:
        out = (np.array([j.offset for j in arm.joints]), mat(arm.base), [mat(j.origin) for j in arm.all_joints],
               mat(arm.tool))
        _CONSTANTS[arm] = out
    return out


def tip_jacobian(arm: SerialChain, q: np.ndarray, delta: Optional[np.ndarray] = None) -> tuple[np.ndarray, ...]:
    """Tool tip, tool z axis and their Jacobians in the joint values.

    Returns ``p`` (..., 3), ``a`` (..., 3), ``Jp`` (..., 3, n), ``Ja`` (..., 3, n); the
    Jacobian in the joint zeros is the same (they add to the joint values).
    """
    F, T = chain_frames(arm, q, delta)
    p, a = T[..., :3, 3], T[..., :3, 2]
    z, o = F[..., :3, 2], F[..., :3, 3]                       # (..., n, 3)
    rev = np.array([j.kind == REVOLUTE for j in arm.joints])
    Jp = np.where(rev[:, None], np.cross(z, p[..., None, :] - o), z)
    Ja = np.where(rev[:, None], np.cross(z, np.broadcast_to(a[..., None, :], z.shape)), 0.0)
    return p, a, np.swapaxes(Jp, -1, -2), np.swapaxes(Ja, -1, -2), F, T


def wrap_joints(arm: SerialChain, q: np.ndarray) -> np.ndarray:
    """Revolute joint values wrapped to (-pi, pi]."""
    rev = np.array([j.kind == REVOLUTE for j in arm.joints])
    w = np.where(rev, np.mod(q + np.pi, 2 * np.pi) - np.pi, q)
    return np.where(rev & (w == -np.pi), np.pi, w)


def within_limits(arm: SerialChain, q: np.ndarray) -> np.ndarray:
    """Tell which rows of q (C, n) are within every joint's limits: (C,) bool."""
    lo = np.array([j.limits[0] for j in arm.joints])
    hi = np.array([j.limits[1] for j in arm.joints])
    return np.all((q >= lo) & (q <= hi), axis=-1)


def probe_ik(arm: SerialChain, targets: np.ndarray, axes: np.ndarray, q0: np.ndarray, iterations: int = 60,
             tol: float = 1e-9, axis_weight: float = 0.1, reg: float = 1e-6, x_axes: Optional[np.ndarray] = None,
             max_step: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Batched damped least squares: tip at ``targets`` (C, 3), tool z along ``axes`` (C, 3).

    The roll about the tool axis is left free (the damping keeps each step short, so it
    stays near ``q0``), unless ``x_axes`` (C, 3) fixes the tool x axis too.  Returns
    ``(q (C, n), converged (C,) bool)``: tip error < ``tol`` m
    and axis error < 1e-7.
    """
    q = np.array(q0, dtype=float)
    lam = np.full(len(q), 1e-2)
    n = arm.n

    goal = np.concatenate([targets, axes] + ([] if x_axes is None else [x_axes]), axis=-1)

    def cost(qq: np.ndarray, gl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, a, Jp, Ja, F, T = tip_jacobian(arm, qq)
        parts, jac = [p, axis_weight * a], [Jp, axis_weight * Ja]
        if x_axes is not None:               # the x axis turns like the z axis: z_i x x
            xa = T[..., :3, 0]
            rev = np.array([j.kind == REVOLUTE for j in arm.joints])
            Jx = np.where(rev[:, None], np.cross(F[..., :3, 2], np.broadcast_to(xa[..., None, :], F[..., :3, 2].shape)), 0)
            parts.append(axis_weight * xa)
            jac.append(axis_weight * np.swapaxes(Jx, -1, -2))
        w = np.concatenate([np.ones(3), np.full(len(parts) * 3 - 3, axis_weight)])
        r = np.concatenate(parts, axis=-1) - w * gl
        return r, np.concatenate(jac, axis=-2), np.sum(r * r, axis=-1)

    r, J, c = cost(q, goal)
    act = np.flatnonzero(c >= tol * tol)                      # rows still iterating
    for _ in range(iterations):
        if not len(act):
            break
        JT = np.swapaxes(J[act], -1, -2)
        A = JT @ J[act]
        A = A + (lam[act, None, None] * np.eye(n)) * (np.trace(A, axis1=1, axis2=2)[:, None, None] / n + 1e-6)
        dq = np.linalg.solve(A + reg * np.eye(n), (JT @ r[act, :, None]))[..., 0]
        # short steps: the solution stays on the start's branch (elbow, wrist, shoulder)
        dq = dq * np.minimum(1.0, max_step / np.maximum(np.max(np.abs(dq), axis=1), 1e-300))[:, None]
        r2, J2, c2 = cost(q[act] - dq, goal[act])
        better = c2 < c[act]
        b = act[better]
        q[b], r[b], J[b], c[b] = q[b] - dq[better], r2[better], J2[better], c2[better]
        lam[act] = np.where(better, lam[act] * 0.3, lam[act] * 5.0)
        act = act[(c[act] >= tol * tol) & (lam[act] < 1e8)]
    p_err = np.linalg.norm(r[:, :3], axis=-1)
    a_err = np.max(np.abs(r[:, 3:]), axis=-1) / axis_weight
    return q, (p_err < tol) & (a_err < 1e-7)


def ik_starts(arm: SerialChain, targets: np.ndarray, starts: Any = None) -> np.ndarray:
    """Start configurations (S, C, n): given joint vectors, joint 1 turned towards each target."""
    if starts is None:
        starts = [np.zeros(arm.n)]
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    base = mat(arm.base)
    rel = (targets - base[:3, 3]) @ base[:3, :3]
    yaw = np.arctan2(rel[:, 1], rel[:, 0])
    out = np.repeat(starts[:, None, :], len(targets), axis=1).copy()
    if arm.joints and arm.joints[0].kind == REVOLUTE:
        out[:, :, 0] += yaw[None]
    return out


def solve_candidates(arm: SerialChain, cand: "Candidates", opt: CandidateOptions,
                     starts: Optional[Sequence[Sequence[float]]] = None) -> "Candidates":
    """Nominal IK for the contact and stand-off poses of every candidate; returns the reachable ones."""
    S = ik_starts(arm, cand.point, starts)
    C = len(cand)
    q_c = np.zeros((C, arm.n))
    ok = np.zeros(C, dtype=bool)
    # the first start for every candidate, then the other starts together for the failures
    # (one batched call each: the per-iteration overhead dominates small batches)
    for group in (S[:1], S[1:]):
        todo = np.flatnonzero(~ok)
        if not len(todo) or not len(group):
            continue
        k = len(group)
        q, conv = probe_ik(arm, np.tile(cand.point[todo], (k, 1)), np.tile(cand.axis[todo], (k, 1)),
                           group[:, todo].reshape(-1, arm.n))
        q = wrap_joints(arm, q)
        good = (conv & within_limits(arm, q)).reshape(k, len(todo))
        q = q.reshape(k, len(todo), arm.n)
        first = np.argmax(good, axis=0)                 # the earliest start that worked
        hit = good.any(axis=0)
        q_c[todo[hit]] = q[first[hit], np.flatnonzero(hit)]
        ok[todo[hit]] = True
    counts = {"generated": C, "ik_contact": int(ok.sum())}
    cand = cand.subset(ok)
    cand.q_contact = q_c[ok]
    cand.T_contact = chain_frames(arm, cand.q_contact)[1]
    cand.joint_names = list(arm.joint_names)
    q_s, good = standoff_ik(arm, cand, np.full(len(cand), opt.stand_off), opt)
    counts["ik_standoff"] = int(good.sum())
    cand.q_standoff, cand.stand_off = q_s, np.full(len(cand), opt.stand_off)
    cand = cand.subset(good)
    cand.T_standoff = chain_frames(arm, cand.q_standoff)[1]
    cand.counts = counts
    return cand


def standoff_ik(arm: SerialChain, cand: "Candidates", dist: np.ndarray, opt: CandidateOptions
                ) -> tuple[np.ndarray, np.ndarray]:
    """Stand-off configurations ``dist`` (C,) back along the tool axis from each contact: (q (C, n), ok (C,)).

    The stand-off keeps the contact's full orientation (the approach is a straight
    line) and must lie on the contact's IK branch, within the joint limits.
    """
    stand = cand.point - dist[:, None] * cand.axis
    q_s, conv = probe_ik(arm, stand, cand.axis, cand.q_contact, x_axes=cand.T_contact[:, :3, 0])
    q_s = cand.q_contact + wrap_joints(arm, q_s - cand.q_contact)     # nearest equivalent angles
    jump = np.max(np.abs(q_s - cand.q_contact), axis=1)
    return q_s, conv & within_limits(arm, q_s) & (jump <= opt.max_branch_jump)


def extend_standoff(arm: SerialChain, cand: "Candidates", dist: np.ndarray, opt: CandidateOptions, poses: np.ndarray,
                    dims: Sequence[np.ndarray]) -> tuple["Candidates", np.ndarray]:
    """Move stand-offs back to ``dist`` (C,) where that is farther; returns (updated copy, still valid (C,))."""
    cand = cand.subset(np.arange(len(cand)))
    rows = np.flatnonzero(dist > cand.stand_off + 1e-12)
    ok = np.ones(len(cand), dtype=bool)
    if len(rows):
        sub = cand.subset(rows)
        q_s, good = standoff_ik(arm, sub, dist[rows], opt)
        sub.q_standoff, sub.stand_off = q_s, dist[rows]
        good &= clear_of_obstacles(arm, sub, poses, dims, opt)
        cand.q_standoff[rows], cand.stand_off[rows] = q_s, dist[rows]
        cand.T_standoff[rows] = chain_frames(arm, q_s)[1]
        ok[rows] = good
    return cand, ok


# ---------------------------------------------------------------------- clearance
def _check_points(arm: SerialChain, q: np.ndarray, probe_back: np.ndarray) -> np.ndarray:
    """Points on the arm (link segments and the probe) to keep clear of the artefacts: (C, k, 3)."""
    F, T = chain_frames(arm, q)
    origins = F[..., :3, 3]                                   # (C, n, 3)
    pts = [origins[:, 1:]]
    for f in (0.25, 0.5, 0.75):                               # along the links between joint frames
        pts.append(origins[:, 1:-1] + f * (origins[:, 2:] - origins[:, 1:-1]))
    tip, flange = T[..., :3, 3], origins[:, -1]
    for f in np.linspace(0.0, 1.0, 5):                        # along the probe, from the flange down
        pts.append((flange + f * (tip - probe_back * T[..., :3, 2] - flange))[:, None])
    return np.concatenate(pts, axis=1)


def inside_artefacts(points: np.ndarray, artefacts: Sequence[Artefact], poses: np.ndarray, dims: Sequence[np.ndarray],
                     clearance: float) -> np.ndarray:
    """Tell which points (C, k, 3) come within ``clearance`` of an artefact's solid: (C, k) bool.

    Faces of one part with at least four faces bound a convex solid (inside: behind every
    face plane); other faces are thin plates; spheres and cylinders are solid.
    """
    hit = np.zeros(points.shape[:-1], dtype=bool)
    parts: dict[str, list[int]] = {}
    for i, a in enumerate(artefacts):
        if a.kind == "face":
            parts.setdefault(a.part, []).append(i)
    solid = {p for p, idx in parts.items() if len(idx) >= 4}
    for p in solid:
        d = np.stack([(points - poses[i][:3, 3]) @ poses[i][:3, 2] for i in parts[p]], axis=-1)
        hit |= np.all(d < clearance, axis=-1)
    for i, a in enumerate(artefacts):
        T = poses[i]
        loc = (points - T[:3, 3]) @ T[:3, :3]
        if a.kind == "face" and a.part not in solid:
            inside = polygon_inward_distance(loc.reshape(-1, 3)[:, :2], dims[i]).reshape(loc.shape[:-1]) > -clearance
            hit |= inside & (np.abs(loc[..., 2]) < clearance)
        elif a.kind == "sphere":
            hit |= np.linalg.norm(loc, axis=-1) < dims[i][0] + clearance
        elif a.kind == "cylinder":
            hit |= (np.hypot(loc[..., 0], loc[..., 1]) < dims[i][0] + clearance) & \
                   (np.abs(loc[..., 2]) < 0.5 * dims[i][1] + clearance)
    return hit


def clear_of_obstacles(arm: SerialChain, cand: "Candidates", poses: np.ndarray, dims: Sequence[np.ndarray],
                       opt: CandidateOptions) -> np.ndarray:
    """Tell which candidates keep the arm clear of every artefact (and above the table) at both poses."""
    ok = np.ones(len(cand), dtype=bool)
    for q in (cand.q_contact, cand.q_standoff):
        pts = _check_points(arm, q, probe_back=np.asarray(cand.stand_off)[:, None])
        ok &= ~np.any(inside_artefacts(pts, cand.artefacts, poses, dims, opt.clearance), axis=1)
        if opt.floor_z is not None:
            ok &= np.all(pts[..., 2] > opt.floor_z + opt.clearance, axis=1)
    return ok


def generate(graph: KinematicGraph, arm: SerialChain, x: np.ndarray, options: Optional[CandidateOptions] = None,
             artefacts: Optional[Sequence[str]] = None, starts: Optional[Sequence[Sequence[float]]] = None,
             model: Optional[Model] = None) -> "Candidates":
    """Reachable, collision-free candidate touches at the estimate ``x`` of the unknowns.

    ``artefacts``: names of the touchable entities (default: every face, sphere and
    cylinder of the graph).  ``starts``: IK start configurations (joint 1 is turned
    towards each target).  Returns :class:`Candidates` with ``counts`` of each stage.
    """
    opt = (options or CandidateOptions()).validate()
    arts = touchable_artefacts(graph, artefacts)
    model = model or frame_model(graph, [a.name for a in arts])
    cand = layout(graph, arts, x, opt, model)
    cand = solve_candidates(arm, cand, opt, starts)
    xx = np.asarray(x, dtype=float)[None]
    poses = frame_poses(model, [a.name for a in arts], xx)[:, 0, 0]
    dims = [artefact_geometry(a, xx, model.x_index)[0] for a in arts]
    counts = cand.counts
    cand = cand.subset(clear_of_obstacles(arm, cand, poses, dims, opt))
    cand.counts = dict(counts, clear=len(cand))
    return cand


__all__ = ["CandidateOptions", "Candidates", "Artefact", "generate", "touchable_artefacts", "probe_ik",
           "tip_jacobian", "chain_frames", "frame_poses", "frame_model", "artefact_geometry", "within_limits",
           "wrap_joints", "layout", "solve_candidates", "standoff_ik", "extend_standoff", "face_points",
           "polygon_inward_distance"]
