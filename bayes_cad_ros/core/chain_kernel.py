"""Compiled frame trees: the objective's frames, and closing poses with their twist Jacobians for the repair (numba).

Measured first (cProfile, two-arm IK): the nominal repair (:mod:`.repair`) is half of a
solve; each Levenberg-Marquardt iteration evaluates the frame tree at the nominal free
values and the chains' Jacobians for a whole population (P ~ 100), and the numpy path
(:meth:`.model.Model.repair_jacobian`) pays ~20 small array operations per tree depth
for it.  :func:`closing_twists` does one compiled loop per individual instead: the
frames of the tree, the closing pose ``O = inv(T_u) T_v`` of every relation link and the
body twist of ``O`` per unit of each unknown.  The relation's own part (residuals as a
function of the closing pose) stays in numpy.  Reference: ``Model.repair_jacobian`` with
``jit`` off; ``test/test_repair.py`` checks the two agree.

:func:`tree_frames` evaluates the frames that depend on the unknowns for a whole population
and its free samples (the objective's (B, P, N, 4, 4) frames, :meth:`.model.Model.frames`):
two-arm IK, measured on one solve's calls, 3x faster than the group-by-group numpy path.

Gated like :mod:`.kernels` (numba imported on first use, ``BAYES_CAD_JIT=0`` turns it
off, compiled once and cached on disk).
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

_STATE: dict = {}

# frame kinds of the table: a constant root pose (Tc), a constant link (Tc the link matrix),
# a revolute link ``[R_xy Rz(theta), t]`` (Tc holds R_xy and t), a general affine pose
CONST, FIXED_LINK, REVOLUTE, GENERAL = 0, 1, 2, 3


def available() -> bool:
    """Whether the compiled kernel can be used (as :func:`.kernels.available`)."""
    from . import kernels
    return kernels.build_once(_STATE, "fn", _build, kernels.available())


def closing_twists(tab: Any, X: np.ndarray) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """Compute the closing poses of the relation links and their body-twist Jacobians, per individual.

    Parameters
    ----------
    tab : ChainTable
        The model's frame table (:meth:`.model.Model.chain_table`).
    X : (P, dx) array
        Unknowns.

    Returns
    -------
    O : (NR, P, 4, 4) array
        ``inv(T_parent) @ T_child`` of the NR relation links.
    Xi : (NR, P, 6, dx) array
        ``O^-1 dO / dX_j`` as twists (translation, rotation) in the child's frame.
        None when the kernel is off.
    """
    if not available():
        return None
    X = np.ascontiguousarray(X, dtype=float)
    P, dx = X.shape
    NR = len(tab.lu)
    O = np.empty((NR, P, 4, 4))
    Xi = np.empty((NR, P, 6, dx))
    _STATE["fn"][0](X, tab.par, tab.kind, tab.Tc, tab.c6, tab.A6, tab.rev, tab.post, tab.jf, tab.jp, tab.jrot,
                    tab.jcol, tab.G, tab.lu, tab.lv, tab.S, O, Xi)
    return O, Xi


def tree_frames(tab: Any, X: np.ndarray, L: np.ndarray, E: np.ndarray) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """Compute the frames that depend on the unknowns for a population and its free samples.

    The objective's frame tree (:meth:`.model.Model.frames`) in one compiled loop per
    individual and sample instead of ~10 numpy calls per tree depth on (B, P, N, 4, 4)
    arrays.  Frames of class X (the unknowns only) are computed once per individual.

    Parameters
    ----------
    tab : FrameTable
        :meth:`.model.Model.frame_table`.
    X : (P, dx) array
    L : (Pl, N, dl) array
        ``Pl`` is 1 or P.
    E : (ne, Pe, Ne, 4, 4) array
        Poses of the parents outside the table (fixed or free-only frames); ``Pe`` is 1 or
        ``Pl``, ``Ne`` is 1 or N.

    Returns
    -------
    OX : (KX, P, 4, 4) array
        The table's output frames of class X.
    OL : (KL, P, N, 4, 4) array
        Its output frames of class XL.  None when the kernel is off.
    """
    if not available():
        return None
    X = np.ascontiguousarray(X, dtype=float)
    L = np.ascontiguousarray(L, dtype=float)
    E = np.ascontiguousarray(E, dtype=float)
    P, N = X.shape[0], L.shape[1]
    OX = np.empty((len(tab.out_x), P, 4, 4))
    OL = np.empty((len(tab.out_l), P, N, 4, 4))
    _STATE["fn"][1](X, L, E, tab.par, tab.kind, tab.Tc, tab.c6, tab.ax, tab.al, tab.post, tab.rev, tab.nx,
                    tab.lptr, tab.lidx, tab.lval, tab.todo, tab.out_x, tab.out_l, OX, OL)
    return OX, OL


# ---------------------------------------------------------------------- per-item helpers (plain Python)
def _mul4(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """Rigid-transform product ``A @ B`` into C (4, 4) (written out: BLAS calls cost more at this size)."""
    for i in range(3):
        for j in range(4):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
        C[i, 3] += A[i, 3]
    C[3, 0], C[3, 1], C[3, 2], C[3, 3] = 0.0, 0.0, 0.0, 1.0


def _link_matrix(p: np.ndarray, post: np.ndarray, rev: bool, M: np.ndarray, A: np.ndarray, B: np.ndarray) -> None:
    """``mat(p) @ post``, inverted when ``rev`` (the link read backwards), into M (4, 4); A, B scratch (4, 4)."""
    ca, sa = math.cos(p[3]), math.sin(p[3])
    cb, sb = math.cos(p[4]), math.sin(p[4])
    cc, sc = math.cos(p[5]), math.sin(p[5])
    A[0, 0], A[0, 1], A[0, 2] = cb * cc, -cb * sc, sb
    A[1, 0], A[1, 1], A[1, 2] = ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb
    A[2, 0], A[2, 1], A[2, 2] = sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb
    for i in range(3):
        A[i, 3] = p[i]
        A[3, i] = 0.0
    A[3, 3] = 1.0
    _mul4(A, post, B)
    if rev:
        for i in range(3):
            for j in range(3):
                M[i, j] = B[j, i]
            M[i, 3] = -(B[0, i] * B[0, 3] + B[1, i] * B[1, 3] + B[2, i] * B[2, 3])
            M[3, i] = 0.0
        M[3, 3] = 1.0
    else:
        M[:, :] = B


def _tree(x: np.ndarray, par: np.ndarray, kind: np.ndarray, Tc: np.ndarray, c6: np.ndarray, A6: np.ndarray,
          rev: np.ndarray, post: np.ndarray, T: np.ndarray, p: np.ndarray, M: np.ndarray) -> None:
    """All frames of the table for one individual (parents before children), into T (NF, 4, 4).

    p (6,) and M (3, 4, 4) are scratch.
    """
    for f in range(T.shape[0]):
        k = kind[f]
        if k == CONST:
            T[f] = Tc[f]
            continue
        if k == FIXED_LINK:
            _mul4(T[par[f]], Tc[f], T[f])
            continue
        if k == REVOLUTE:
            th = c6[f, 5]
            for j in range(x.shape[0]):
                th += A6[f, 5, j] * x[j]
            c, s = math.cos(th), math.sin(th)
            A = M[0]
            for i in range(3):
                A[i, 0] = Tc[f, i, 0] * c + Tc[f, i, 1] * s
                A[i, 1] = Tc[f, i, 1] * c - Tc[f, i, 0] * s
                A[i, 2] = Tc[f, i, 2]
                A[i, 3] = Tc[f, i, 3]
            _mul4(T[par[f]], A, T[f])
            continue
        for i in range(6):
            acc = c6[f, i]
            for j in range(x.shape[0]):
                acc += A6[f, i, j] * x[j]
            p[i] = acc
        _link_matrix(p, post[f], rev[f], M[0], M[1], M[2])
        _mul4(T[par[f]], M[0], T[f])


def _closing(T: np.ndarray, u: int, v: int, O: np.ndarray) -> None:
    """``inv(T[u]) @ T[v]`` into O (4, 4)."""
    for i in range(3):
        for j in range(3):
            O[i, j] = T[u, 0, i] * T[v, 0, j] + T[u, 1, i] * T[v, 1, j] + T[u, 2, i] * T[v, 2, j]
        O[i, 3] = (T[u, 0, i] * (T[v, 0, 3] - T[u, 0, 3]) + T[u, 1, i] * (T[v, 1, 3] - T[u, 1, 3])
                   + T[u, 2, i] * (T[v, 2, 3] - T[u, 2, 3]))
        O[3, i] = 0.0
    O[3, 3] = 1.0


def _twists(T: np.ndarray, v: int, jf: np.ndarray, jp: np.ndarray, jrot: np.ndarray, jcol: np.ndarray,
            G: np.ndarray, S: np.ndarray, Xi: np.ndarray, lin: np.ndarray, ang: np.ndarray) -> None:
    """Body twists of one closing pose per unit of each unknown, into Xi (6, dx).

    A revolute joint k moves the child frame by the world twist ``(z_k x (p_v - p_k), z_k)``,
    a prismatic one by ``(a_k, 0)``; signed by the side of the link it moves, rotated
    into the child frame, weighted by the joint's rate in the unknowns (G); lin, ang (3,) scratch.
    """
    Xi[:, :] = 0.0
    for k in range(jf.shape[0]):
        s = S[k]
        if s == 0.0:
            continue
        if jrot[k]:
            f = jf[k]
            for i in range(3):
                ang[i] = T[f, i, 2]
            dx, dy, dz = T[v, 0, 3] - T[f, 0, 3], T[v, 1, 3] - T[f, 1, 3], T[v, 2, 3] - T[f, 2, 3]
            lin[0] = ang[1] * dz - ang[2] * dy
            lin[1] = ang[2] * dx - ang[0] * dz
            lin[2] = ang[0] * dy - ang[1] * dx
        else:
            for i in range(3):
                lin[i] = T[jp[k], i, jcol[k]]
                ang[i] = 0.0
        for i in range(3):
            bl = s * (T[v, 0, i] * lin[0] + T[v, 1, i] * lin[1] + T[v, 2, i] * lin[2])
            ba = s * (T[v, 0, i] * ang[0] + T[v, 1, i] * ang[1] + T[v, 2, i] * ang[2])
            for j in range(G.shape[1]):
                Xi[i, j] += bl * G[k, j]
                Xi[3 + i, j] += ba * G[k, j]


def _closing_all(X: np.ndarray, par: np.ndarray, kind: np.ndarray, Tc: np.ndarray, c6: np.ndarray,
                 A6: np.ndarray, rev: np.ndarray, post: np.ndarray, jf: np.ndarray, jp: np.ndarray,
                 jrot: np.ndarray, jcol: np.ndarray, G: np.ndarray, lu: np.ndarray, lv: np.ndarray, S: np.ndarray,
                 O: np.ndarray, Xi: np.ndarray) -> None:
    """Loop of :func:`closing_twists` over individuals."""
    T = np.empty((Tc.shape[0], 4, 4))
    pose, M, lin, ang = np.empty(6), np.empty((3, 4, 4)), np.empty(3), np.empty(3)
    for p in range(X.shape[0]):
        _tree(X[p], par, kind, Tc, c6, A6, rev, post, T, pose, M)
        for ell in range(lu.shape[0]):
            _closing(T, lu[ell], lv[ell], O[ell, p])
            _twists(T, lv[ell], jf, jp, jrot, jcol, G, S[ell], Xi[ell, p], lin, ang)


def _general(f: int, x: np.ndarray, lv: np.ndarray, pr: np.ndarray, c6: np.ndarray, ax: np.ndarray,
             al: np.ndarray, post: np.ndarray, rev: np.ndarray, out: np.ndarray, p: np.ndarray, M: np.ndarray) -> None:
    """Compose a general link: ``pr @ mat(c6 + ax x + al l) @ post`` (inverted link when rev) into out (4, 4)."""
    for i in range(6):
        acc = c6[f, i]
        for j in range(x.shape[0]):
            acc += ax[f, i, j] * x[j]
        for j in range(lv.shape[0]):
            acc += al[f, i, j] * lv[j]
        p[i] = acc
    _link_matrix(p, post[f], rev[f], M[0], M[1], M[2])
    _mul4(pr, M[0], out)


def _rigid(f: int, pr: np.ndarray, Tc: np.ndarray, c: float, s: float, out: np.ndarray) -> None:
    """``pr @ [A Rz, t]`` into out (4, 4), A and t from Tc[f], ``Rz`` of (cos, sin) = (c, s) (c = 1, s = 0: Tc[f])."""
    for i in range(3):
        p0, p1, p2 = pr[i, 0], pr[i, 1], pr[i, 2]
        a0 = p0 * Tc[f, 0, 0] + p1 * Tc[f, 1, 0] + p2 * Tc[f, 2, 0]
        a1 = p0 * Tc[f, 0, 1] + p1 * Tc[f, 1, 1] + p2 * Tc[f, 2, 1]
        out[i, 0] = a0 * c + a1 * s
        out[i, 1] = a1 * c - a0 * s
        out[i, 2] = p0 * Tc[f, 0, 2] + p1 * Tc[f, 1, 2] + p2 * Tc[f, 2, 2]
        out[i, 3] = p0 * Tc[f, 0, 3] + p1 * Tc[f, 1, 3] + p2 * Tc[f, 2, 3] + pr[i, 3]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


def _frames_all(X: np.ndarray, L: np.ndarray, E: np.ndarray, par: np.ndarray, kind: np.ndarray, Tc: np.ndarray,
                c6: np.ndarray, ax: np.ndarray, al: np.ndarray, post: np.ndarray, rev: np.ndarray, nx: int,
                lptr: np.ndarray, lidx: np.ndarray, lval: np.ndarray, todo: np.ndarray, out_x: np.ndarray,
                out_l: np.ndarray,
                OX: np.ndarray, OL: np.ndarray) -> None:
    """Loop of :func:`tree_frames`: ``todo[:nx]`` once per individual, the others per sample.

    ``par[f] >= 0``: a table frame (computed before f); ``par[f] < 0``: external parent
    ``-1 - par[f]`` of E.  A revolute angle is ``th_x + sum lval[k] l[lidx[k]]`` over
    ``k in [lptr[f], lptr[f + 1])`` (its X part once per individual; the free part sparse:
    one joint zero per joint).  Only the frames ``todo`` are computed (the first ``nx`` of them of class X).
    """
    P, N, nf = X.shape[0], L.shape[1], par.shape[0]
    Pl, Pe, Ne = L.shape[0], E.shape[1], E.shape[2]
    T = np.empty((nf, 4, 4))
    thx = np.empty(nf)
    p6, M = np.empty(6), np.empty((3, 4, 4))
    l0 = np.zeros(0)                 # class-X frames read no free variable: their general links skip that sum
    NS = N * min(1, todo.shape[0] - nx + out_l.shape[0])    # no loop over samples when nothing is per sample
    for p in range(P):
        x = X[p]
        lp = p if Pl > 1 else 0
        pe = lp if Pe > 1 else 0
        for f in range(nf):
            th = c6[f, 5]
            for j in range(x.shape[0]):
                th += ax[f, 5, j] * x[j]
            thx[f] = th
        for t in range(nx):
            f = todo[t]
            q = par[f]
            pr = T[q] if q >= 0 else E[-1 - q, pe, 0]
            k = kind[f]
            if k == REVOLUTE:
                _rigid(f, pr, Tc, math.cos(thx[f]), math.sin(thx[f]), T[f])
            elif k == FIXED_LINK:
                _rigid(f, pr, Tc, 1.0, 0.0, T[f])
            else:
                _general(f, x, l0, pr, c6, ax, al, post, rev, T[f], p6, M)
        for k in range(out_x.shape[0]):
            OX[k, p] = T[out_x[k]]
        for n in range(NS):
            lv = L[lp, n]
            ne = n if Ne > 1 else 0
            for t in range(nx, todo.shape[0]):
                f = todo[t]
                q = par[f]
                pr = T[q] if q >= 0 else E[-1 - q, pe, ne]
                k = kind[f]
                if k == REVOLUTE:
                    th = thx[f]
                    for m in range(lptr[f], lptr[f + 1]):
                        th += lval[m] * lv[lidx[m]]
                    _rigid(f, pr, Tc, math.cos(th), math.sin(th), T[f])
                elif k == FIXED_LINK:
                    _rigid(f, pr, Tc, 1.0, 0.0, T[f])
                else:
                    _general(f, x, lv, pr, c6, ax, al, post, rev, T[f], p6, M)
            for k in range(out_l.shape[0]):
                OL[k, p, n] = T[out_l[k]]


def _build() -> Any:
    """Compile (or load from numba's on-disk cache) the kernels, callees first; returns their entry points."""
    import numba
    glb = globals()
    for name in ("_mul4", "_link_matrix", "_tree", "_closing", "_twists", "_closing_all", "_general", "_rigid",
                 "_frames_all"):
        glb[name] = numba.njit(cache=True, nogil=True)(glb[name])
    return glb["_closing_all"], glb["_frames_all"]
