"""A compiled kinematic graph: batched evaluation of frames and closing-pose laws.

Every frame's pose in the root frame is a product of link transforms along the spanning
tree.  Frames are grouped by (tree depth, dependency class) and each group is evaluated
in one vectorised step.  The class says what a frame depends on, and fixes its array
shape (B frames of the group first, then population and sample axes):

* ``F`` (fixed)      (B, 1, 1, 4, 4)  computed once at compile time;
* ``X`` (unknowns)   (B, P, 1, 4, 4)  once per individual, not per sample;
* ``L`` (free only)  (B, Pl, N, 4, 4) once per sample set and reused by every
  individual and generation (``Pl = 1``: the paper's partial updates: a contact's arm
  chain does not depend on X);
* ``XL``             (B, P, N, 4, 4).

Cycles are closed on their closing links: ``O = inv(parent2root) @ child2root``; the
relation batches (closing links grouped by relation signature) turn ``O`` into log
kernels.  Arrays passed in: ``X`` of shape (P, dx) and ``L`` of shape (Pl, N, dl).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, Callable, Optional, Sequence, cast

import numpy as np

from .distributions import Inequality
from .expressions import AffineMap
from .poses import invert, mat

if TYPE_CHECKING:
    from .graph import Structure

F_CLS, X_CLS, L_CLS, XL_CLS = 0, 1, 2, 3
ROOT = "root"


def _mat_rz(R_xy: np.ndarray, p: np.ndarray) -> np.ndarray:
    """mat(p) when rx, ry are the constant angles of R_xy (B, 4, 4): R = R_xy Rz(rz)."""
    B = R_xy.shape[0]
    Rb = R_xy.reshape((B,) + (1,) * (p.ndim - 2) + (4, 4))
    c, s = np.cos(p[..., 5]), np.sin(p[..., 5])
    M = np.zeros(p.shape[:-1] + (4, 4))
    a0, a1 = Rb[..., :3, 0], Rb[..., :3, 1]
    M[..., :3, 0] = a0 * c[..., None] + a1 * s[..., None]
    M[..., :3, 1] = a1 * c[..., None] - a0 * s[..., None]
    M[..., :3, 2] = np.broadcast_to(Rb[..., :3, 2], M[..., :3, 2].shape)
    M[..., :3, 3] = p[..., :3]
    M[..., 3, 3] = 1.0
    return M


def _compose_rz(parents: np.ndarray, R_xy: np.ndarray, t: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Return parents @ [R_xy Rz(theta), t] for B frames: parents (B, ..., 4, 4), theta (B, ...)."""
    B = parents.shape[0]
    shape = np.broadcast_shapes(parents.shape[:-2], theta.shape)
    Rp = parents[..., :3, :3]
    lead = Rp.shape[1:-2]
    A = np.matmul(Rp.reshape(B, -1, 3), R_xy).reshape((B,) + lead + (3, 3))          # Rp R_xy
    tt = np.matmul(Rp.reshape(B, -1, 3), t[:, :, None]).reshape((B,) + lead + (3,)) + parents[..., :3, 3]
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    out = np.empty(shape + (4, 4))
    a0, a1 = A[..., :, 0], A[..., :, 1]
    out[..., :3, 0] = a0 * c + a1 * s
    out[..., :3, 1] = a1 * c - a0 * s
    out[..., :3, 2] = A[..., :, 2]
    out[..., :3, 3] = tt
    out[..., 3, :3] = 0.0
    out[..., 3, 3] = 1.0
    return out


def _concat_features(parts: list[np.ndarray]) -> Optional[np.ndarray]:
    """Concatenate (..., F_i) feature blocks over their broadcast leading shape (None when there are none)."""
    if not parts:
        return None
    shape = np.broadcast_shapes(*(o.shape[:-1] for o in parts))
    return np.concatenate([np.broadcast_to(o, shape + o.shape[-1:]) for o in parts], axis=-1)


class _JointPlan:
    """The tree parameters the unknowns enter, for analytic Jacobians of closing poses.

    Joint ``k`` is the link reaching ``frames[k]``; the unknowns move either its ``rz``
    (``rot[k]``: a revolute joint about the frame's own z axis) or one translation
    component ``comp[k]`` (prismatic: along the parent frame's axis), at rate
    ``G[k] @ dX`` (G: (K, dx), from the affine link parameters).
    """

    def __init__(self, frames: list[str], parents: list[str], comp: list[int], G: list[np.ndarray]) -> None:
        self.frames = frames
        self.parents = parents
        self.comp = np.array(comp, dtype=int)
        self.rot = self.comp == 5
        self.cols = np.where(self.rot, 2, self.comp)           # the axis column: own z, or the parent's axis
        self.G = np.array(G, dtype=float).reshape(len(frames), -1)
        self.signs: dict[int, np.ndarray] = {}                  # id(batch) -> (B, K) +1 child side, -1 parent side


@functools.lru_cache(maxsize=8)
def _twist_rotations(eps: float) -> np.ndarray:
    """Rotations by +-eps about x, y, z: (2, 3, 3, 3), [sign, axis]."""
    out = np.empty((2, 3, 3, 3))
    for i, s in enumerate((eps, -eps)):
        for k in range(3):
            out[i, k] = mat(np.r_[0.0, 0.0, 0.0, s * (np.arange(3) == k)])[:3, :3]
    return out


class _Group:
    """Frames of one depth and class, evaluated together."""

    # links: the compiled graph's Links (Any: their parent, child and relation, Optional on a Link, are set)
    def __init__(self, gid: int, cls: int, frames: list[str], links: list[Any], directions: list[int],
                 params: list[list], x_index: dict[str, int], l_index: dict[str, int]) -> None:
        self.gid = gid
        self.cls = cls
        self.frames = frames
        self.amap = AffineMap([e for p in params for e in p], x_index, l_index)
        self.reverse = np.array([d < 0 for d in directions])
        # joints vary only rz (and maybe translations): R = R_xy(const) @ Rz(rz), far cheaper
        # than a general Euler matrix on the (B, P, N) batch
        rows = np.arange(len(frames)) * 6
        varying = np.abs(self.amap.ax).sum(axis=1) + np.abs(self.amap.al).sum(axis=1) > 0
        self.rz_only = not (varying[rows + 3].any() or varying[rows + 4].any())
        self.fixed_t = self.rz_only and not (varying[rows].any() or varying[rows + 1].any() or varying[rows + 2].any())
        if self.fixed_t:
            self.t_const = self.amap.const.reshape(-1, 6)[:, :3].copy()
            # the joint angles alone: the other five parameters are constants here
            self.theta = AffineMap([p[5] for p in params], x_index, l_index)
        if self.rz_only:
            c = self.amap.const.reshape(-1, 6)
            self.R_xy = mat(np.concatenate([np.zeros((len(frames), 3)), c[:, 3:5], np.zeros((len(frames), 1))], axis=1))
        posts = [lk.relation.post if lk.relation is not None else None for lk in links]
        self.post: Optional[np.ndarray] = None
        if any(p is not None and not np.allclose(p, np.eye(4)) for p in posts):
            self.post = np.stack([np.eye(4) if p is None else p for p in posts])
        # list of (src gid, src index array, positions array), set by Model._build_groups right after
        self.parents: Any = None


class _Batch:
    """Relation links of one signature (closing links, or relation links in the tree)."""

    def __init__(self, links: list[Any], tree: bool, x_index: dict[str, int]) -> None:
        self.links = links
        self.rep = links[0].relation
        self.tree = tree
        exprs = [e for lk in links for e in lk.relation.exprs()]
        self.m = len(links[0].relation.exprs())
        self.geom = AffineMap(exprs, x_index, {}) if exprs else None
        n_laws = len(self.rep.laws())
        self.laws = [type(links[0].relation.laws()[i]).stack([lk.relation.laws()[i] for lk in links])
                     for i in range(n_laws)]
        self.scale = np.array([lk.relation.inequality_scale() for lk in links], dtype=float)
        self.need_R = bool(self.rep.rotation_features)
        self.parents = [lk.parent for lk in links]
        self.children = [lk.child for lk in links]

    def geometry(self, X: np.ndarray) -> np.ndarray:
        """Dimension values (B, P or 1, 1, m)."""
        B = len(self.links)
        if self.geom is None:
            return np.zeros((B, 1, 1, 0))
        if self.geom.uses_x:
            g = self.geom(X[:, None, :], None)               # (P, 1, B*m)
        else:
            g = self.geom()[None, None, :]
        g = g.reshape(g.shape[:-1] + (B, self.m))
        return np.moveaxis(g, -2, 0)


class ChainTable:
    """A model's frame tree at fixed free values, flattened for :mod:`.chain_kernel`.

    Frames in evaluation order (parents first): constant ones (not depending on the
    unknowns) as their root poses ``Tc``; the others as ``T[par] @ mat(c6 + A6 @ x) @ post``
    (inverted for reverse links).  Joints and relation links as in :class:`_JointPlan`,
    by frame index: ``lu, lv`` the parent and child frames of each closing relation link
    (batch by batch), ``S`` (NR, K) which side of it each joint moves.
    """

    def __init__(self, model: Model, plan: _JointPlan, batches: list[_Batch], L: np.ndarray) -> None:
        from .chain_kernel import CONST
        store = model.eval_free_frames(L)
        names = [model.graph.root] + [f for g in model.groups for f in g.frames]
        index = {f: i for i, f in enumerate(names)}
        n, dx = len(names), model.dx
        self.par = np.zeros(n, dtype=np.int64)
        self.kind = np.full(n, CONST, dtype=np.int64)
        self.Tc = np.tile(np.eye(4), (n, 1, 1))
        self.c6, self.A6 = np.zeros((n, 6)), np.zeros((n, 6, dx))
        self.rev = np.zeros(n, dtype=np.bool_)
        self.post = np.tile(np.eye(4), (n, 1, 1))
        for g in model.groups:
            if g.cls not in (X_CLS, XL_CLS):
                for i, f in enumerate(g.frames):
                    self.Tc[index[f]] = store[g.gid][i].reshape(-1, 4, 4)[0]
                continue
            c6 = g.amap(np.zeros(dx), L[0, 0]).reshape(-1, 6)
            ax = g.amap.ax.reshape(-1, 6, dx)
            for i, f in enumerate(g.frames):
                k = index[f]
                self.par[k] = index[model.structure.tree_parent[f]]
                self.c6[k], self.A6[k] = c6[i], ax[i]
                self.rev[k] = g.reverse[i]
                if g.post is not None:
                    self.post[k] = g.post[i]
                self._classify(k)
        self.jf = np.array([index[f] for f in plan.frames], dtype=np.int64)
        self.jp = np.array([index[f] for f in plan.parents], dtype=np.int64)
        self.jrot, self.jcol, self.G = plan.rot.astype(np.bool_), plan.cols.astype(np.int64), plan.G
        self.lu = np.array([index[f] for b in batches for f in b.parents], dtype=np.int64)
        self.lv = np.array([index[f] for b in batches for f in b.children], dtype=np.int64)
        self.S = np.concatenate([model._batch_signs(b, plan) for b in batches]) if batches else np.zeros((0, 0))

    def _classify(self, k: int) -> None:
        """Set the kind of frame k from its link: constant, revolute about its own z, or general."""
        from .chain_kernel import FIXED_LINK, GENERAL, REVOLUTE
        ax = self.A6[k]
        if not ax.any():                                   # the link itself is constant here
            M = mat(self.c6[k]) @ self.post[k]
            self.kind[k], self.Tc[k] = FIXED_LINK, invert(M) if self.rev[k] else M
        elif not self.rev[k] and np.allclose(self.post[k], np.eye(4)) and not ax[:5].any():
            self.kind[k], self.Tc[k] = REVOLUTE, mat(np.r_[self.c6[k, :5], 0.0])
        else:
            self.kind[k] = GENERAL


class FrameTable:
    """The frames of classes X and XL (those depending on the unknowns) flattened for :mod:`.chain_kernel`.

    Frames of class X first, then XL, each parents first; frame ``f`` is
    ``parent @ link`` with the link ``mat(c6 + ax @ x + al @ l) @ post`` (inverted for a
    reverse link), a revolute ``[R_xy Rz(theta), t]`` (``Tc``) or a constant matrix
    (``Tc``).  ``par[f] < 0`` names an external parent (a fixed or free-only frame) by
    ``ext[-1 - par[f]] = (group id, index)``.  Output slots: ``out_x`` / ``out_l`` list
    the frames of the groups kept after an evaluation (:meth:`Model._kept_arrays`),
    ``groups`` their ``(gid, class, first slot)``.  ``todo``: the frames computed (runs of
    constant links folded, see :meth:`_collapse_fixed`), the first ``nx`` of class X.
    """

    def __init__(self, model: Model) -> None:
        from .chain_kernel import GENERAL
        groups = [g for g in model.groups if g.cls in (X_CLS, XL_CLS)]
        items = [(g, i) for cls in (X_CLS, XL_CLS) for g in groups if g.cls == cls for i in range(len(g.frames))]
        index = {g.frames[i]: k for k, (g, i) in enumerate(items)}
        n, dx, dl = len(items), model.dx, model.dl
        self.nx = sum(1 for g, _ in items if g.cls == X_CLS)
        self.par = np.zeros(n, dtype=np.int64)
        self.kind = np.full(n, GENERAL, dtype=np.int64)
        self.Tc = np.tile(np.eye(4), (n, 1, 1))
        self.c6, self.ax, self.al = np.zeros((n, 6)), np.zeros((n, 6, dx)), np.zeros((n, 6, dl))
        self.post = np.tile(np.eye(4), (n, 1, 1))
        self.rev = np.zeros(n, dtype=np.bool_)
        self.ext: list[tuple[Any, int]] = []
        for k, (g, i) in enumerate(items):
            parent = model.structure.tree_parent[g.frames[i]]
            if parent in index:
                self.par[k] = index[parent]
            else:
                if model.loc[parent] not in self.ext:
                    self.ext.append(model.loc[parent])
                self.par[k] = -1 - self.ext.index(model.loc[parent])
            self._link(k, g, i)
        self._sparse_angles()
        self._outputs(model, groups, index)
        self._collapse_fixed()

    def _link(self, k: int, g: _Group, i: int) -> None:
        """Set frame k's link from frame i of group g: its affine pose, post-transform and kind."""
        from .chain_kernel import FIXED_LINK, REVOLUTE
        B, dx, dl = len(g.frames), self.ax.shape[2], self.al.shape[2]
        self.c6[k] = g.amap.const.reshape(B, 6)[i]
        self.ax[k] = g.amap.ax.reshape(B, 6, dx)[i]
        self.al[k] = g.amap.al.reshape(B, 6, dl)[i]
        self.rev[k] = g.reverse[i]
        if g.post is not None:
            self.post[k] = g.post[i]
        plain = not self.rev[k] and np.allclose(self.post[k], np.eye(4))
        if not self.ax[k].any() and not self.al[k].any():
            M = mat(self.c6[k]) @ self.post[k]
            self.kind[k], self.Tc[k] = FIXED_LINK, invert(M) if self.rev[k] else M
        elif plain and not self.ax[k, :5].any() and not self.al[k, :5].any():
            self.kind[k], self.Tc[k] = REVOLUTE, mat(np.r_[self.c6[k, :5], 0.0])

    def _sparse_angles(self) -> None:
        """Store the free part of each revolute angle sparse (CSR over frames): one joint zero per joint."""
        from .chain_kernel import REVOLUTE
        nz = [np.flatnonzero(self.al[k, 5]) if self.kind[k] == REVOLUTE else np.zeros(0, dtype=int)
              for k in range(len(self.par))]
        self.lptr = np.concatenate([[0], np.cumsum([len(z) for z in nz])]).astype(np.int64)
        self.lidx = np.concatenate([np.zeros(0, dtype=int)] + nz).astype(np.int64)
        self.lval = np.concatenate([np.zeros(0)] + [self.al[k, 5, z] for k, z in enumerate(nz)])

    def _collapse_fixed(self) -> None:
        """Fold runs of constant links into one (flange -> cube -> face: one product instead of three).

        A constant link below another constant link takes the product of both and the
        grandparent; frames then read by no output or other frame are left out of ``todo``.
        """
        from .chain_kernel import FIXED_LINK
        for k in range(len(self.par)):
            q = self.par[k]
            if self.kind[k] == FIXED_LINK and q >= 0 and self.kind[q] == FIXED_LINK:
                self.Tc[k] = self.Tc[q] @ self.Tc[k]
                self.par[k] = self.par[q]
        used = np.zeros(len(self.par), dtype=np.bool_)
        used[self.out_x] = True
        used[self.out_l] = True
        for k in range(len(self.par) - 1, -1, -1):          # children after parents: one backward pass
            if used[k] and self.par[k] >= 0:
                used[self.par[k]] = True
        # the frames to compute, in order (class X first): nx counts those of class X among them
        self.todo = np.flatnonzero(used).astype(np.int64)
        self.nx = int(np.sum(self.todo < self.nx))

    def _outputs(self, model: Model, groups: list[_Group], index: dict[str, int]) -> None:
        """Assign the output slots: the frames of the kept groups, group by group, per class."""
        kept = [g for cls in (X_CLS, XL_CLS) for g in groups if g.cls == cls and g.gid in model.keep]
        self.groups: list[tuple[int, int, int]] = []
        slots: dict[int, list[int]] = {X_CLS: [], XL_CLS: []}
        for g in kept:
            self.groups.append((g.gid, g.cls, len(slots[g.cls])))
            slots[g.cls].extend(index[f] for f in g.frames)
        self.out_x = np.array(slots[X_CLS], dtype=np.int64)
        self.out_l = np.array(slots[XL_CLS], dtype=np.int64)


#: samples per parent frame from which :func:`_rotate_back` uses one matrix product per parent
ROTATE_MATMUL_MIN = 4


def _rotate_back(d: np.ndarray, Ru: np.ndarray) -> np.ndarray:
    """``Ru^T d`` per pose: (..., 3) displacements ``d`` into their parents' frames ``Ru`` (..., 3, 3).

    When one parent frame serves many samples (``Ru`` (..., 1, 3, 3), ``d`` (..., N, 3): the
    GA's individuals x free samples) it is ``d @ Ru`` with the N samples as the rows of one
    product per parent (measured: 6x faster at N = 16, 1.5x at 7, slower at 1; equal to round-off).
    Otherwise written out: einsum and broadcast matmul are several times slower.
    """
    if Ru.ndim == d.ndim + 1 and d.ndim >= 2 and Ru.shape[-3] == 1 and d.shape[-2] >= ROTATE_MATMUL_MIN:
        return np.matmul(d, Ru[..., 0, :, :])
    return _rotate_back_plain(d, Ru)


def _rotate_back_plain(d: np.ndarray, Ru: np.ndarray) -> np.ndarray:
    """:func:`_rotate_back` written out per component (its reference)."""
    return d[..., 0, None] * Ru[..., 0, :] + d[..., 1, None] * Ru[..., 1, :] + d[..., 2, None] * Ru[..., 2, :]


class Model:
    """Batched evaluator of one compiled :class:`KinematicGraph`."""

    def __init__(self, graph: Any, extra_frames: Sequence[str] = ()) -> None:
        s = graph.compile()
        self.extra_frames = [f for f in extra_frames if f != graph.root]
        for f in self.extra_frames:
            if f not in s.depth:
                raise KeyError(f"frame {f!r} is not in the graph")
        self.graph = graph
        self.structure = s
        self.x_vars = list(s.x_vars)
        self.l_vars = list(s.l_vars)
        self.x_names = [v.name for v in self.x_vars]
        self.l_names = [v.name for v in self.l_vars]
        self.x_index = {n: i for i, n in enumerate(self.x_names)}
        self.l_index = {n: i for i, n in enumerate(self.l_names)}
        self.dx, self.dl = len(self.x_names), len(self.l_names)
        self._plans: dict = {}
        self._joints: Any = False   # the analytic-Jacobian plan: False until built, None when unsupported
        self.jit = False           # compiled chain kernel (set by the Solver, see kernels.compose_rz)
        self._build_groups(s)
        self.batches = self._build_batches(s)
        self.constraints = [(name, AffineMap([e], self.x_index, {}), lo, hi)
                            for name, e, lo, hi in graph.constraints]
        self._fixed_store = self._eval_groups([g for g in self.groups if g.cls == F_CLS],
                                              {ROOT: np.eye(4)[None, None, None]}, None, None)

    # ------------------------------------------------------------------ compile
    def _build_groups(self, s: Structure) -> None:
        info = self._frame_info(s, self._needed_frames(s))
        keys = sorted({(dep, c) for dep, c, *_ in info.values()})
        self.groups: list[_Group] = []
        self.loc: dict[Any, tuple[Any, int]] = {self.graph.root: (ROOT, 0)}
        for gid, (dep, c) in enumerate(keys):
            frames = [f for f in s.order if f in info and info[f][:2] == (dep, c)]
            g = _Group(gid, c, frames, [info[f][2] for f in frames], [info[f][3] for f in frames],
                       [info[f][4] for f in frames], self.x_index, self.l_index)
            for i, f in enumerate(frames):
                self.loc[f] = (gid, i)
            self.groups.append(g)
        for g in self.groups:
            g.parents = self._gather_plan([s.tree_parent[f] for f in g.frames], self.loc)
        self.keep = self._kept_arrays(s)

    def _needed_frames(self, s: Structure) -> set[str]:
        """Frames some relation, estimate or descendant needs, with their tree ancestors."""
        needed: set[Any] = set(self.extra_frames)
        for lk in list(s.closing) + list(s.tree_relations):
            needed.update((lk.parent, lk.child))
        closure = set()
        for f in needed:
            while f not in closure and f != self.graph.root:
                closure.add(f)
                f = s.tree_parent[f]
        return closure

    def _frame_info(self, s: Structure, closure: set[str]) -> dict[str, tuple]:
        """Dependency class of each needed frame and what its group needs: {frame: (depth, class, link, dir, params)}."""
        cls = {self.graph.root: F_CLS}
        info = {}
        for f in s.order[1:]:
            if f not in closure:
                continue
            lk, d = s.tree_link[f]
            params = s.params[lk.name]
            uses_x = any(v in self.x_index for e in params for v in e.coefs)
            uses_l = any(v in self.l_index for e in params for v in e.coefs)
            cls[f] = cls[s.tree_parent[f]] | (X_CLS if uses_x else 0) | (L_CLS if uses_l else 0)
            info[f] = (s.depth[f], cls[f], lk, d, params)
        self.frame_class = cls
        return info

    def _kept_arrays(self, s: Structure) -> set:
        """Group arrays that must survive an evaluation.

        Those read by a group of another class (evaluated in another pass), by relation
        batches, or as estimated frames.
        """
        keep = {ROOT}
        cls_of = {g.gid: g.cls for g in self.groups}
        for g in self.groups:
            keep.update(gid for gid, _, _ in g.parents if gid == ROOT or cls_of[gid] != g.cls)
        for lk in list(s.closing) + list(s.tree_relations):
            keep.update((self.loc[lk.parent][0], self.loc[lk.child][0]))
        keep.update(self.loc[f][0] for f in self.extra_frames)
        return keep

    @staticmethod
    def _gather_plan(frames: Sequence[str], loc: dict[str, tuple[Any, int]]) -> list[tuple[Any, Any, np.ndarray]]:
        """Group a list of frame locations by source group: [(gid, src idx, positions)]."""
        plan: dict[Any, tuple[list[int], list[int]]] = {}
        for pos, f in enumerate(frames):
            gid, idx = loc[f]
            plan.setdefault(gid, ([], []))
            plan[gid][0].append(idx)
            plan[gid][1].append(pos)
        return [(gid, Model._as_slice(np.array(ix)), np.array(ps)) for gid, (ix, ps) in plan.items()]

    @staticmethod
    def _as_slice(ix: np.ndarray) -> Any:
        """Return a run of consecutive indices as a slice (its gather is a view, not a copy)."""
        if len(ix) and np.all(np.diff(ix) == 1):
            return slice(int(ix[0]), int(ix[-1]) + 1)
        return ix

    def _build_batches(self, s: Structure) -> list[_Batch]:
        batches: list[_Batch] = []
        for tree, links in ((False, s.closing), (True, s.tree_relations)):
            by_sig: dict[Any, list[Any]] = {}
            lk: Any                     # a relation link: its relation is set
            for lk in links:
                by_sig.setdefault(lk.relation.signature(), []).append(lk)
            batches.extend(_Batch(lks, tree, self.x_index) for lks in by_sig.values())
        return batches

    # ------------------------------------------------------------------ frames
    @staticmethod
    def _gather(plan: list[tuple[Any, Any, np.ndarray]], store: dict, B: int) -> np.ndarray:
        """Assemble (B, ...) arrays of parent frames from their groups' arrays."""
        parts = [(store[gid][idx], pos) for gid, idx, pos in plan]
        if len(parts) == 1 and np.array_equal(parts[0][1], np.arange(B)):
            out = parts[0][0]
            if out.base is not None:          # a view into a (maybe cached) group array: never written through
                out = out.view()
                out.flags.writeable = False
            return out
        shape = np.broadcast_shapes(*(p.shape[1:] for p, _ in parts))
        out = np.empty((B,) + shape)
        for arr, pos in parts:
            out[pos] = arr
        return out

    def _eval_groups(self, groups: list[_Group], store: dict, X: Optional[np.ndarray], L: Optional[np.ndarray],
                     keep_all: bool = False) -> dict:
        store = dict(store)
        Xb = X[:, None, :] if X is not None else None
        last_use: dict[Any, int] = {}
        for i, g in enumerate(groups):
            for gid, _, _ in g.parents:
                last_use[gid] = i
        for i, g in enumerate(groups):
            B = len(g.frames)
            if g.fixed_t and g.post is None and not g.reverse.any():
                th = g.theta(Xb, L)
                th = np.moveaxis(th[None, None, :] if th.ndim == 1 else th, -1, 0)          # (B, P', N')
                if th.shape[1:3] != (1, 1):
                    # revolute joint with a fixed origin: compose rotations and translations
                    # directly (two GEMMs and a column mix) instead of 4x4 products
                    store[g.gid] = self._revolute(g, self._gather(g.parents, store, B), th)
                    if not keep_all:
                        self._drop(g, i, last_use, store)
                    continue
            p = g.amap(Xb, L)
            if p.ndim == 1:
                p = p[None, None, :]
            p = np.moveaxis(p.reshape(p.shape[:-1] + (B, 6)), -2, 0)
            M = _mat_rz(g.R_xy, p) if g.rz_only and p.shape[1:3] != (1, 1) else mat(p)
            if g.post is not None:
                M = M @ g.post.reshape((B, 1, 1, 4, 4))
            if g.reverse.any():
                M[g.reverse] = invert(M[g.reverse])
            parents = self._gather(g.parents, store, B)
            store[g.gid] = np.matmul(parents, M)
            if not keep_all:
                self._drop(g, i, last_use, store)
        return store

    def _revolute(self, g: _Group, parents: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Frames of a fixed-origin revolute group: parents (B, ..., 4, 4), theta (B, P', N')."""
        if self.jit:
            from .kernels import compose_rz
            fast = compose_rz(parents, g.R_xy[:, :3, :3], g.t_const, theta)
            if fast is not None:
                return fast
        return _compose_rz(parents, g.R_xy[:, :3, :3], g.t_const, theta)

    def _drop(self, g: _Group, i: int, last_use: dict[Any, int], store: dict) -> None:
        """Drop intermediate arrays nobody reads any more."""
        for gid, _, _ in g.parents:
            if last_use.get(gid) == i and gid not in self.keep and gid in store:
                del store[gid]

    def eval_free_frames(self, L: np.ndarray) -> dict:
        """Frames of class L for free samples: the cache reused across X.

        Parameters
        ----------
        L : (Pl, N, dl) array

        Returns
        -------
        dict
            Group id -> (B, Pl, N, 4, 4) poses in the root frame (size-1 axes for fixed frames).
        """
        groups = [g for g in self.groups if g.cls == L_CLS]
        return self._eval_groups(groups, self._fixed_store, None, L)

    def frames(self, X: Optional[np.ndarray], L: np.ndarray, free_store: Optional[dict] = None) -> dict:
        """All needed frames, by group.

        Parameters
        ----------
        X : (P, dx) array or None
            None when no frame depends on the unknowns.
        L : (Pl, N, dl) array
        free_store : dict, optional
            From :meth:`eval_free_frames` on the same L (reused across X).

        Returns
        -------
        dict
            Group id -> (B, P or Pl or 1, N or 1, 4, 4) poses in the root frame (``Pl`` is 1 or P).
        """
        store = free_store if free_store is not None else self.eval_free_frames(L)
        return self._eval_x_frames(store, X, L)

    def _eval_x_frames(self, store: dict, X: Optional[np.ndarray], L: np.ndarray) -> dict:
        """Add the frames of classes X and XL to ``store`` (compiled with ``jit``, else group by group)."""
        if self.jit and X is not None:
            fast = self._frames_jit(store, X, L)
            if fast is not None:
                return fast
        groups = [g for g in self.groups if g.cls in (X_CLS, XL_CLS)]
        return self._eval_groups(groups, store, X, L)

    def frame_table(self) -> FrameTable:
        """Return (built once) the table of :func:`.chain_kernel.tree_frames`."""
        tab = self._plans.get("frame_table")
        if tab is None:
            tab = self._plans["frame_table"] = FrameTable(self)
        return cast(FrameTable, tab)

    def _frames_jit(self, store: dict, X: np.ndarray, L: np.ndarray) -> Optional[dict]:
        """:meth:`_eval_x_frames` by the compiled kernel: the same kept arrays, to round-off; None when it is off."""
        from . import chain_kernel
        tab = self.frame_table()
        if X.ndim != 2 or L.ndim != 3 or L.shape[0] not in (1, X.shape[0]):
            return None
        if tab.ext:
            parts = [store[gid][i] for gid, i in tab.ext]                        # (Pe, Ne, 4, 4) each
            shape = np.broadcast_shapes(*(q.shape for q in parts))
            E = np.stack([np.broadcast_to(q, shape) for q in parts])
            if E.shape[1] not in (1, L.shape[0]) or E.shape[2] not in (1, L.shape[1]):
                return None
        else:
            E = np.zeros((0, 1, 1, 4, 4))
        got = chain_kernel.tree_frames(tab, X, L, E)
        if got is None:
            return None
        OX, OL = got
        out = dict(store)
        for gid, cls, start in tab.groups:
            B = len(self.groups[gid].frames)
            out[gid] = OX[start:start + B, :, None] if cls == X_CLS else OL[start:start + B]
        return out

    def frames_modelled(self, X: np.ndarray, L: np.ndarray, poly: Any) -> dict:
        """Like :meth:`frames`, with class-L frames taken from an arc model (``poly``)."""
        store = dict(self._fixed_store)
        for g in self.groups:
            if g.cls not in (X_CLS, XL_CLS):
                continue
            for gid, idx, _ in g.parents:
                if gid == ROOT or self.groups[gid].cls != L_CLS or gid in store:
                    continue
                src = self.groups[gid]
                full = poly.matrices([src.frames[i] for i in range(len(src.frames))
                                      if src.frames[i] in poly.full_index])
                arr = np.full((len(src.frames),) + full.shape[1:], np.nan)
                for k, f in enumerate(f for f in src.frames if f in poly.full_index):
                    arr[src.frames.index(f)] = full[k]
                store[gid] = arr
        return self._eval_x_frames(store, X, L)

    def lookup_modelled(self, store: dict, poly: Any) -> Callable:
        """Relation-endpoint lookup that reads class-L frames from ``poly``."""
        exact = self._lookup_exact(store)

        def lookup(names: Sequence[str], need_R: bool) -> tuple[Optional[np.ndarray], np.ndarray]:
            is_l = [self.frame_class[f] == L_CLS for f in names]
            if all(is_l):
                return poly.get(names, need_R)
            if not any(is_l):
                return exact(names, need_R)
            parts = []
            for flag, fn in ((True, poly.get), (False, exact)):
                pos = np.array([i for i, x in enumerate(is_l) if x == flag])
                parts.append((fn([names[i] for i in pos], need_R), pos))
            t_shape = np.broadcast_shapes(*(p[0][1].shape[1:] for p in parts))
            t = np.empty((len(names),) + t_shape)
            R = np.empty((len(names),) + t_shape[:-1] + (3, 3)) if need_R else None
            for (Rp, tp), pos in parts:
                t[pos] = tp
                if need_R:
                    assert R is not None, "allocated when need_R"
                    R[pos] = Rp
            return R, t
        return lookup

    def frame_poses(self, names: Sequence[str], X: np.ndarray, L: np.ndarray,
                    free_store: Optional[dict] = None) -> np.ndarray:
        """Poses in the root frame of named frames.

        Parameters
        ----------
        names : sequence of str
        X : (P, dx) array
        L : (Pl, N, dl) array
        free_store : dict, optional

        Returns
        -------
        (len(names), P or Pl or 1, N or 1, 4, 4) array
        """
        store = self.frames(X, L, free_store)
        plan = self._gather_plan(names, self.loc)
        return np.array(self._gather(plan, store, len(names)))

    # ------------------------------------------------------------------ relations
    def _relative(self, batch: _Batch, store: dict,
                  lookup: Optional[Callable] = None) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """Compute the closing poses of a batch: translation (B, ..., 3) and rotation or None."""
        lookup = lookup or self._lookup_exact(store)
        Ru, tu = lookup(batch.parents, True)
        Rv, tv = lookup(batch.children, batch.need_R)
        d = tv - tu
        t = _rotate_back(d, Ru)
        R = np.matmul(np.swapaxes(Ru, -1, -2), Rv) if batch.need_R else None
        return t, R

    def _plan_for(self, names: Sequence[str]) -> list[tuple[Any, Any, np.ndarray]]:
        """Return the cached gather plan of a frame list (relation batches ask for the same lists every call)."""
        key = tuple(names)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._gather_plan(names, self.loc)
        return plan

    def _lookup_exact(self, store: dict) -> Callable:
        def lookup(names: Sequence[str], need_R: bool) -> tuple[Optional[np.ndarray], np.ndarray]:
            plan = self._plan_for(names)
            T = self._gather(plan, store, len(names))
            return (T[..., :3, :3] if need_R else None), T[..., :3, 3]
        return lookup

    def log_integrand(self, X: np.ndarray, L: np.ndarray, T: float, free_store: Optional[dict] = None,
                      lookup: Optional[Callable] = None, store: Optional[dict] = None, poly: Any = None) -> Any:
        """Sum over all relation links of log laws x inequality kernels.

        Parameters
        ----------
        X : (P, dx) array
        L : (Pl, N, dl) array
            Free-variable samples, shared (``Pl = 1``) or per individual (``Pl = P``).
        T : float

        Returns
        -------
        (P or 1, N) array
        """
        if store is None:
            store = self.frames(X, L, free_store)
        if poly is not None:
            poses = [poly.relative(self, b, store, lookup) for b in self.batches]
        else:
            poses = self.closing_poses(store, lookup)
        return self.log_terms(X, poses, T)

    def closing_poses(self, store: dict, lookup: Any = None) -> list:
        """Relative poses of every relation batch: [(t (B, ..., 3), R (B, ..., 3, 3) or None)]."""
        return [self._relative(b, store, lookup) for b in self.batches]

    def log_terms(self, X: Optional[np.ndarray], poses: list, T: float) -> Any:
        """Sum over the relation batches of log laws x inequality kernels at given closing poses.

        ``poses`` from :meth:`closing_poses`; the objective re-weights cached poses at a
        new temperature this way without recomputing any frame.

        Parameters
        ----------
        X : (P, dx) array or None
        poses : list of (t (B, ..., 3), R (B, ..., 3, 3) or None)
        T : float

        Returns
        -------
        (P or 1, N) array
        """
        total: Any = 0.0
        fused: Any = None
        if self.jit:
            from . import kernels as fused            # handed to the relations (which import no kernel module)
        for b, (t, R) in zip(self.batches, poses):
            geom = b.geometry(X) if X is not None else b.geometry(np.zeros((1, self.dx)))
            total = total + b.rep.batch_log_sum(t, R, geom, b.laws, b.scale, T, tree=b.tree, kernels=fused)
        return total

    def gauss_features(self, X: np.ndarray, L: np.ndarray, T: float, free_store: Optional[dict] = None,
                       lookup: Optional[Callable] = None, store: Optional[dict] = None) -> tuple[Any, Any]:
        """Compute the closing features that inform the proposal, and their laws.

        Parameters
        ----------
        X : (P, dx) array
        L : (Pl, N, dl) array
        T : float
        free_store, lookup, store
            As :meth:`log_integrand`.

        Returns
        -------
        feats : (P', N', F) array or None
            None when no closing relation has features.
        laws : list of (start, stop, stacked law) or None
            Over the feature axis.
        """
        if store is None:
            store = self.frames(X, L, free_store)
        feats: list[np.ndarray] = []
        laws: list[tuple[int, int, Any]] = []
        start = 0
        for b in self.batches:
            if b.tree:
                continue
            t, R = self._relative(b, store, lookup)
            f, chosen = b.rep.batch_gauss(t, R, b.geometry(X), b.laws, T)
            for fi, law in zip(f, chosen):
                feats.append(np.moveaxis(fi, 0, -1))
                laws.append((start, start + fi.shape[0], law))
                start += fi.shape[0]
        if not feats:
            return None, None
        shape = np.broadcast_shapes(*(f.shape[:-1] for f in feats))
        stacked = np.concatenate([np.broadcast_to(f, shape + f.shape[-1:]) for f in feats], axis=-1)
        return stacked, laws

    def repair_residuals(self, X: np.ndarray, L: np.ndarray) -> Any:
        """Standardised nominal residuals of the closing relations.

        Parameters
        ----------
        X : (P, dx) array
        L : (Pl, N, dl) array

        Returns
        -------
        (P', N', F) array or None
            None when no closing relation has residuals.
        """
        store = self.frames(X, L)
        out = [self._repair_block(b, *self._relative(b, store), b.geometry(X)) for b in self.batches if not b.tree]
        return _concat_features([o for o in out if o is not None])

    @staticmethod
    def _repair_block(b: _Batch, t: np.ndarray, R: Optional[np.ndarray], geom: np.ndarray) -> Optional[np.ndarray]:
        """Standardised repair residuals of one batch at its closing poses: (P', N', F_b), type-major over B links."""
        feats, targets, scales = b.rep.batch_repair(t, R, geom, b.laws)
        if not feats:
            return None
        parts = []
        for f, tg, sc in zip(feats, targets, scales):
            tg = np.asarray(tg, dtype=float)
            sc = np.asarray(sc, dtype=float)
            tg = tg.reshape(tg.shape + (1,) * (f.ndim - tg.ndim))
            sc = sc.reshape(sc.shape + (1,) * (f.ndim - sc.ndim)) if sc.ndim < f.ndim else sc
            parts.append((f - tg) / sc)
        # (B, ...) blocks to (..., B), stacked along the last axis (a transpose: moveaxis costs more here)
        shape = np.broadcast_shapes(*(q.shape for q in parts))
        B = shape[0]
        out = np.empty(shape[1:] + (len(parts) * B,))
        for i, q in enumerate(parts):
            out[..., i * B:(i + 1) * B] = q.transpose(tuple(range(1, q.ndim)) + (0,))
        return out

    def n_repair_features(self) -> int:
        """How many standardised residuals the nominal repair would pull to zero."""
        r = self.repair_residuals(np.array([[0.5 * (v.bounds[0] + v.bounds[1]) for v in self.x_vars]]),
                                  self.l_moments()[0][None, None, :] if self.dl else np.zeros((1, 1, 0)))
        return 0 if r is None else r.shape[-1]

    # ------------------------------------------------------------------ Jacobians
    def _joint_plan(self) -> Optional[_JointPlan]:
        """Build (once) the plan of :meth:`repair_jacobian`; None when an unknown enters otherwise.

        Supported: unknowns in the ``rz`` or the translation of forward tree links without
        a post-transform, and no unknown in a closing relation's dimensions.
        """
        if self._joints is not False:
            return cast(Optional[_JointPlan], self._joints)
        self._joints = None
        frames, parents, comp, G = [], [], [], []
        for g in self.groups:
            if g.cls not in (X_CLS, XL_CLS) or not g.amap.uses_x:
                continue
            ax = g.amap.ax.reshape(len(g.frames), 6, self.dx)
            for i, f in enumerate(g.frames):
                if not ax[i].any():
                    continue
                if ax[i, 3:5].any() or g.reverse[i] or (g.post is not None and not np.allclose(g.post[i], np.eye(4))):
                    return None
                for c in np.flatnonzero(np.abs(ax[i]).sum(axis=1)):
                    frames.append(f)
                    parents.append(self.structure.tree_parent[f])
                    comp.append(int(c))
                    G.append(ax[i, c])
        if any(b.geom is not None and b.geom.uses_x for b in self.batches if not b.tree):
            return None
        self._joints = _JointPlan(frames, parents, comp, G)
        return self._joints

    def has_repair_jacobian(self) -> bool:
        """Whether :meth:`repair_jacobian` is analytic here (the unknowns enter through joints only)."""
        return self._joint_plan() is not None

    def _ancestry(self, frame: str) -> set[str]:
        """Return the frame and its tree ancestors."""
        out = {frame}
        while frame != self.graph.root:
            frame = self.structure.tree_parent[frame]
            out.add(frame)
        return out

    def _batch_signs(self, b: _Batch, plan: _JointPlan) -> np.ndarray:
        """(B, K): +1 when joint k moves only the child of link b, -1 only its parent, 0 both or neither."""
        key = id(b)
        if key not in plan.signs:
            S = np.zeros((len(b.links), len(plan.frames)))
            for i, (u, v) in enumerate(zip(b.parents, b.children)):
                au, av = self._ancestry(u), self._ancestry(v)
                S[i] = [float(f in av) - float(f in au) for f in plan.frames]
            plan.signs[key] = S
        return plan.signs[key]

    def repair_jacobian(self, X: np.ndarray, L: np.ndarray,
                        eps: float = 1e-6) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """Nominal repair residuals and their Jacobian with respect to the unknowns.

        The chain part is analytic (a revolute joint moves a frame by the twist
        ``(z_k x (p - p_k), z_k)``, a prismatic one by ``(a_k, 0)``; compiled with
        ``jit``, see :mod:`.chain_kernel`); the relation part (residuals as a function of
        the closing pose) takes forward differences along the six body-twist directions
        of the closing pose, all in one batched call.

        Parameters
        ----------
        X : (P, dx) array
        L : (Pl, N, dl) array
        eps : float
            Step of the twist differences (m, rad).

        Returns
        -------
        (r, J) or None
            r (P', N', F) as :meth:`repair_residuals`, J (P', N', F, dx); None when the
            unknowns enter otherwise than through joints (then use finite differences)
            or no closing relation has residuals.
        """
        plan = self._joint_plan()
        if plan is None:
            return None
        batches = [b for b in self.batches if not b.tree]
        poses = self._closing_twists_jit(X, L, batches) if self.jit else None
        if poses is None:
            poses = self._closing_twists(X, L, batches, plan)
        rs, Js = [], []
        for bt, (t, R, xi) in zip(batches, poses):
            out = self._relation_jacobian(bt, t, R, xi, bt.geometry(X), eps)
            if out is not None:
                rs.append(out[0])
                Js.append(out[1])
        if not rs:
            return None
        shape = np.broadcast_shapes(*(r.shape[:-1] for r in rs))
        r = np.concatenate([np.broadcast_to(x, shape + x.shape[-1:]) for x in rs], axis=-1)
        J = np.concatenate([np.broadcast_to(x, shape + x.shape[-2:]) for x in Js], axis=-2)
        return r, J

    def _closing_twists(self, X: np.ndarray, L: np.ndarray, batches: list[_Batch],
                        plan: _JointPlan) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Compute the closing poses and their body twists per unknown, batch by batch (the numpy reference).

        Returns [(t (B, P', N', 3), R (B, P', N', 3, 3), xi (B, P', N', 6, dx))].
        """
        groups = [g for g in self.groups if g.cls in (X_CLS, XL_CLS)]
        store = self._eval_groups(groups, self.eval_free_frames(L), X, L, keep_all=True)
        K = len(plan.frames)
        Tj = self._gather(self._plan_for(plan.frames), store, K) if K else np.zeros((0, 1, 1, 4, 4))
        Tp = self._gather(self._plan_for(plan.parents), store, K) if K else np.zeros((0, 1, 1, 4, 4))
        src = np.where(plan.rot.reshape((K,) + (1,) * (Tj.ndim - 1)), Tj, Tp)
        axis = np.moveaxis(src[..., :3, :3], -1, 1)[np.arange(K), plan.cols]          # (K, ..., 3)
        lookup = self._lookup_exact(store)
        out = []
        for b in batches:
            Ru, tu = lookup(b.parents, True)
            Rv, tv = lookup(b.children, True)
            t = np.einsum("...ji,...j->...i", Ru, tv - tu)
            R = np.matmul(np.swapaxes(Ru, -1, -2), Rv)
            coef = self._batch_signs(b, plan)[:, :, None] * plan.G[None]           # (B, K, dx)
            rot = plan.rot.reshape((1, -1) + (1,) * (tv.ndim - 1))
            lever = np.cross(axis[None], tv[:, None] - Tj[None, ..., :3, 3])        # (B, K, ..., 3)
            Wv = np.einsum("bkj,bk...x->b...xj", coef, np.where(rot, lever, axis[None]))
            Ww = np.einsum("bkj,k...x->b...xj", coef, np.where(rot[0], axis, 0.0))
            xi = np.concatenate([np.einsum("b...yx,b...yj->b...xj", Rv, W) for W in (Wv, Ww)], axis=-2)
            out.append((np.broadcast_to(t, R.shape[:-1]), R, xi))
        return out

    def _closing_twists_jit(self, X: np.ndarray, L: np.ndarray,
                            batches: list[_Batch]) -> Optional[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """:meth:`_closing_twists` by the compiled kernel; None when it is off or L has several samples."""
        from . import chain_kernel
        if L.shape[:2] != (1, 1) or not chain_kernel.available():
            return None
        tab = self.chain_table(L)
        got = chain_kernel.closing_twists(tab, X)
        if got is None:
            return None
        O, Xi = got
        out, start = [], 0
        for b in batches:
            sl = slice(start, start + len(b.links))
            start = sl.stop
            out.append((O[sl, :, None, :3, 3], O[sl, :, None, :3, :3], Xi[sl, :, None]))
        return out

    def chain_table(self, L: np.ndarray) -> ChainTable:
        """Return the frame table of :mod:`.chain_kernel` at one free-value set L (1, 1, dl) (cached per L)."""
        key = np.asarray(L, dtype=float).tobytes()
        cache = self._plans.setdefault("chain_tables", {})
        if key not in cache:
            plan = self._joint_plan()
            assert plan is not None, "only for models with an analytic repair Jacobian"
            cache[key] = ChainTable(self, plan, [b for b in self.batches if not b.tree], L)
        return cast(ChainTable, cache[key])

    def _relation_jacobian(self, b: _Batch, t: np.ndarray, R: np.ndarray, xi: np.ndarray, geom: np.ndarray,
                           eps: float) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """Residuals (P', N', F_b) and Jacobian (P', N', F_b, dx) of one batch from its closing twists."""
        diff = self._twist_differences(b, t, R, geom, eps)
        if diff is None:
            return None
        r, D = diff                                                       # (P', N', F_b), (6, P', N', F_b)
        link = np.arange(r.shape[-1]) % len(b.links)                      # features are type-major over links
        n = D.ndim
        Dm = D.transpose(tuple(range(1, n)) + (0,))[..., None, :]           # (P', N', F_b, 1, 6)
        Xm = xi[link].transpose(tuple(range(1, n - 1)) + (0, n - 1, n))     # (P', N', F_b, 6, dx)
        return r, (Dm @ Xm)[..., 0, :]

    def _twist_differences(self, b: _Batch, t: np.ndarray, R: np.ndarray, geom: np.ndarray,
                           eps: float) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """Residuals at the closing poses and their forward differences along the body twists.

        One batched call: the pose itself, then ``O exp(eps e_k)`` for the six unit twists
        (translations along O's own axes, rotations about them), on a new axis after B.
        Forward differences suffice: the residuals are linear in translations and smooth in
        rotations (relative error ~eps), and they halve the rows of central ones.
        """
        B, lead = t.shape[0], t.shape[1:-1]
        tt = np.empty((B, 7) + lead + (3,))
        RR = np.empty((B, 7) + lead + (3, 3))
        tt[:, 0] = tt[:, 4:] = t[:, None]
        tt[:, 1:4] = t[:, None] + eps * np.moveaxis(R, -1, 1)                # + eps * (column k of R)
        RR[:, :4] = R[:, None]
        RR[:, 4:] = np.matmul(R[:, None], _twist_rotations(eps)[0].reshape((1, 3) + (1,) * len(lead) + (3, 3)))
        r = self._repair_block(b, tt.reshape((B, 7 * lead[0]) + lead[1:] + (3,)),
                               RR.reshape((B, 7 * lead[0]) + lead[1:] + (3, 3)), geom)
        if r is None:
            return None
        r = r.reshape((7,) + lead + r.shape[-1:])
        return r[0], (r[1:] - r[:1]) / eps

    # ------------------------------------------------------------------ priors
    def log_prior_x(self, X: np.ndarray, T: float = 0.0) -> np.ndarray:
        """Relaxed log prior of unknowns plus their inequality constraints.

        Parameters
        ----------
        X : (P, dx) array
        T : float

        Returns
        -------
        (P,) array
        """
        out = np.zeros(X.shape[0])
        for j, v in enumerate(self.x_vars):
            out = out + v.prior.log_kernel(X[:, j], T)
        for _, amap, lo, hi in self.constraints:
            e = amap(X)[:, 0]
            out = out + Inequality(hi - lo).log_kernel(np.maximum(lo - e, e - hi), T)
        return out

    def log_prior_l(self, L: np.ndarray) -> np.ndarray:
        """Normalised log prior density of free samples.

        Parameters
        ----------
        L : (..., dl) array

        Returns
        -------
        (...) array
        """
        out = 0.0
        for j, v in enumerate(self.l_vars):
            out = out + v.prior.log_pdf(L[..., j])
        return np.asarray(out) + np.zeros(L.shape[:-1])

    def sample_l(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Return n samples from the free variables' priors.

        Parameters
        ----------
        rng : numpy.random.Generator
        n : int

        Returns
        -------
        (n, dl) array
        """
        if self.dl == 0:
            return np.zeros((n, 0))
        return np.stack([v.prior.sample(rng, n) for v in self.l_vars], axis=-1)

    def l_moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Prior means and variances of the free variables.

        Returns
        -------
        mean, var : (dl,) arrays
        """
        m = np.array([float(v.prior.moments()[0]) for v in self.l_vars])
        var = np.array([float(v.prior.moments()[1]) for v in self.l_vars])
        return m, var

    def x_revolute_frames(self) -> int:
        """Return the number of revolute-joint frames that depend on the unknowns (IK arms)."""
        return sum(len(g.frames) for g in self.groups if g.cls in (X_CLS, XL_CLS) and g.fixed_t)

    def n_cycles(self) -> int:
        """Return the number of relation links evaluated per sample (closing and tree)."""
        return sum(len(b.links) for b in self.batches)
