"""Cached X-free arcs as polynomials in the free variables.

With the prior as sampler, the frames that depend on free variables only (class L, e.g.
a contact's arm chain) are computed once per sample set and reused by every individual.
An importance proposal adapted to each individual draws different free values per
individual, which would force a full chain evaluation per (individual, sample).  To
keep the partial update, the class-L frames that X-dependent parts read are fitted once
by a least-squares polynomial in the standardised free variables ``u = (L - m) / s``
over a region wider than the prior (``u ~ N(0, spread^2)``).  Evaluating it is one
matrix product for the whole population.  The fit error on fresh points is measured and
reported; when it exceeds the tolerance at the highest degree tried, the model is not
used and the objective evaluates chains exactly.  Free variables that no modelled entry
depends on (measured at fit time) are left out of the polynomial.
"""

import functools
import itertools
from dataclasses import dataclass
from math import comb
from typing import Any, Callable, Optional, Sequence

import numpy as np

from .model import L_CLS, Model, _Batch


@functools.lru_cache(maxsize=64)
def _monomial_index(d: int, degree: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """For each degree k >= 2: (index into the degree k-1 block, variable index).

    Cached (a solve asks for the same few plans hundreds of times; building one was ~5 %
    of a 10-contact evaluation); the arrays are read only.
    """
    blocks: list[list[tuple[int, ...]]] = [[(i,) for i in range(d)]]
    plans = []
    for _ in range(2, degree + 1):
        prev = blocks[-1]
        pos = {m: i for i, m in enumerate(prev)}
        nxt = list(itertools.combinations_with_replacement(range(d), len(prev[0]) + 1))
        a, b = np.array([pos[m[:-1]] for m in nxt]), np.array([m[-1] for m in nxt])
        a.flags.writeable = b.flags.writeable = False
        plans.append((a, b))
        blocks.append(nxt)
    return tuple(plans)


def flat_plan(d: int, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the monomial plan of the compiled kernel: feature ``1 + d + r`` = ``src[r]`` x ``u[var[r]]``.

    Feature indices as :func:`monomials` orders its columns (0: the constant, 1..d: u).

    Returns
    -------
    src, var : (C(d + degree, degree) - 1 - d,) int64 arrays
    """
    src, var = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    start, size = 1, d                            # the previous block (first: the degree-1 columns)
    for prev_idx, var_idx in _monomial_index(d, degree):
        src.append(start + prev_idx)
        var.append(var_idx)
        start, size = start + size, len(prev_idx)
    return np.concatenate(src).astype(np.int64), np.concatenate(var).astype(np.int64)


def monomials(u: np.ndarray, degree: int) -> np.ndarray:
    """Monomial features of u up to ``degree``.

    Column order: 1, then degree 1, 2, ... blocks, each in combinations-with-replacement
    order; each block is one vectorised product of the previous block and u.  Computed
    feature-major (rows are features) so that the gathers are contiguous; the result is
    returned as a transposed view, which BLAS reads without a copy.

    Parameters
    ----------
    u : (M, d) array
    degree : int

    Returns
    -------
    (M, C(d + degree, degree)) array
    """
    M, d = u.shape
    out = np.empty((comb(d + degree, degree), M))
    out[0] = 1.0
    if degree == 0:
        return out.T
    out[1:1 + d] = u.T
    ut = out[1:1 + d]
    a, b = 1, 1 + d                      # rows of the previous block; written in place, no concatenation
    for prev_idx, var_idx in _monomial_index(d, degree):
        n = len(prev_idx)
        np.multiply(out[a:b][prev_idx], ut[var_idx], out=out[b:b + n])
        a, b = b, b + n
    return out.T


class ArcModel:
    """Polynomial model of the class-L frames read by X-dependent computations.

    Parameters
    ----------
    model : Model
    rng : numpy.random.Generator
        Draws the fit and validation samples.
    degrees : sequence of int
        Degrees tried in order; the first whose fit error on fresh points is within
        ``tol`` (metres, and rotation-matrix entries) is kept (``ok``), else none is.
    spread : float
        Fit region: ``u ~ N(0, spread^2)`` in prior standard deviations.
    max_features : int
        Degrees with more monomials than this are not tried.
    chunk_elements : int
        Bounds the frame arrays of one exact evaluation of the fit samples.
    reduce : bool
        Fit in the free variables the modelled entries depend on only (``active``, found
        by :meth:`_active_variables`); False: in all of them.
    """

    #: a free variable is left out of the polynomial when changing it over the fit region moves
    #: no modelled entry by more than this share of ``tol`` (2e-12 m at the default: round-off of
    #: metre-scale chains is ~1e-15, any physical dependence far above; e.g. the paper's probe tip
    #: on joint 6's axis, whose zero no modelled translation reads: 56 monomials, not 84)
    INACTIVE_SHARE = 1e-6
    #: fit samples re-evaluated per variable by that dependence test
    DEPENDENCE_SAMPLES = 64

    def __init__(self, model: Model, rng: np.random.Generator, degrees: Sequence[int] = (2, 3), tol: float = 2e-6,
                 spread: float = 1.5, max_features: int = 400, chunk_elements: int = 2_000_000,
                 reduce: bool = True) -> None:
        self.model = model
        m0, var0 = model.l_moments()
        self.center = m0
        self.scale = np.sqrt(np.where(var0 > 0, var0, 1.0))
        self.spread = spread
        self.frames, self.full = self._needed(model)
        self.index = {f: i for i, f in enumerate(self.frames)}
        self._columns: dict[Any, tuple[_Batch, Any]] = {}
        self._plan: Optional[tuple[np.ndarray, np.ndarray]] = None
        self.degree: Optional[int] = None
        self.errors: dict[int, dict[str, float]] = {}
        self.W: Optional[np.ndarray] = None
        self.active = np.arange(model.dl)
        if not self.frames or model.dl == 0:
            self.ok = True
            self.degree = 0
            return
        self.chunk_elements = chunk_elements
        Lfit, Yfit = self._exact_samples(rng, 1200)
        Lval, Yval = self._exact_samples(rng, 400)
        if reduce:
            self.active = self._active_variables(Lfit, Yfit, self.INACTIVE_SHARE * tol)
        self._fit(Lfit, Yfit, Lval, Yval, degrees, tol, max_features)
        self.ok = self.W is not None

    @property
    def d(self) -> int:
        """Number of free variables the polynomial reads (``active``)."""
        return len(self.active)

    def standardised(self, L: np.ndarray) -> np.ndarray:
        """Return the polynomial's variables ``u`` (..., d) of free samples L (..., dl): the active ones, standardised."""
        if self.d == self.model.dl:
            return (L - self.center) / self.scale
        a = self.active
        return (L[..., a] - self.center[a]) / self.scale[a]

    def _fit(self, Lfit: np.ndarray, Yfit: np.ndarray, Lval: np.ndarray, Yval: np.ndarray, degrees: Sequence[int],
             tol: float, max_features: int) -> None:
        """Keep the first degree whose error on the validation samples (every variable varying) is within tol."""
        for deg in degrees:
            if comb(self.d + deg, deg) > max_features:
                break
            Phi = monomials(self.standardised(Lfit), deg)
            W, *_ = np.linalg.lstsq(Phi, Yfit, rcond=None)
            pred = monomials(self.standardised(Lval), deg) @ W
            err = np.abs(pred - Yval)
            nt = 3 * len(self.frames)
            self.errors[deg] = {"translation_m": float(err[:, :nt].max()),
                                "rotation": float(err[:, nt:].max()) if err.shape[1] > nt else 0.0}
            if self.errors[deg]["translation_m"] <= tol and self.errors[deg]["rotation"] <= tol:
                self.W, self.degree = W, deg
                break

    def _active_variables(self, L: np.ndarray, Y: np.ndarray, threshold: float) -> np.ndarray:
        """Return the free variables (indices) some modelled entry depends on.

        Each variable in turn takes other fit samples' values (the first
        ``DEPENDENCE_SAMPLES`` samples, its column rolled by one: the same region), the
        others unchanged; it is kept when any modelled entry (translations, and the
        rotations of frames flagged ``full``) moves by more than ``threshold``.  Draws no
        random numbers.  A variable left out wrongly would show in the validation error
        (every variable varies there), which decides whether the model is used.
        """
        n = min(self.DEPENDENCE_SAMPLES, len(L))
        dl = self.model.dl
        moved = np.empty(dl)
        per = max(1, len(L) // n)             # variables per exact evaluation: no more rows than the fit's own
        for j0 in range(0, dl, per):
            js = range(j0, min(dl, j0 + per))
            Lp = np.repeat(L[None, :n], len(js), axis=0)            # (len(js), n, dl)
            for k, j in enumerate(js):
                Lp[k, :, j] = np.roll(L[:n, j], 1)
            Yp = self._exact(Lp.reshape(-1, dl)).reshape(len(js), n, -1)
            moved[j0:j0 + len(js)] = np.abs(Yp - Y[None, :n]).max(axis=(1, 2))
        active = np.flatnonzero(~(moved <= threshold))              # a NaN move counts as a dependence
        # frames that read no free variable at all are not class L: keep the plain model then
        return active if active.size else np.arange(dl)

    @staticmethod
    def _needed(model: Model) -> tuple[list[str], list[str]]:
        """Class-L frames read by relations or by X/XL groups, and which need rotations."""
        s = model.structure
        need: dict[str, bool] = {}
        for b in model.batches:
            for f in b.parents:
                if model.frame_class[f] == L_CLS:
                    need[f] = True
            for f in b.children:
                if model.frame_class[f] == L_CLS:
                    need[f] = need.get(f, False) or b.need_R
        for g in model.groups:
            if g.cls != L_CLS:
                for f in g.frames:
                    p = s.tree_parent[f]
                    if model.frame_class.get(p) == L_CLS:
                        need[p] = True
        frames = sorted(need, key=lambda f: model.loc[f])
        return frames, [f for f in frames if need[f]]

    def _flatten(self, T: np.ndarray) -> np.ndarray:
        """(Bn, 1, M, 4, 4) -> (M, 3 Bn + 9 Bfull) columns: translations then rotations."""
        t = T[:, 0, :, :3, 3]                                  # (Bn, M, 3)
        cols = [np.moveaxis(t, 0, 1).reshape(t.shape[1], -1)]
        if self.full:
            idx = [self.index[f] for f in self.full]
            R = T[idx, 0, :, :3, :3]                           # (Bf, M, 3, 3)
            cols.append(np.moveaxis(R, 0, 1).reshape(R.shape[1], -1))
        return np.concatenate(cols, axis=1)

    def _exact_samples(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        u = self.spread * rng.standard_normal((n, self.model.dl))
        L = self.center + self.scale * u
        for j, v in enumerate(self.model.l_vars):
            lo, hi = v.prior.support()
            L[:, j] = np.clip(L[:, j], lo, hi)
        return L, self._exact(L)

    def _exact(self, L: np.ndarray) -> np.ndarray:
        """Exact modelled entries (n, 3 Bn + 9 Bfull) of free samples L (n, dl), in chunks."""
        step = max(1, self.chunk_elements // (16 * len(self.frames)))
        out = []
        plan = self.model._gather_plan(self.frames, self.model.loc)
        for i in range(0, len(L), step):
            store = self.model.eval_free_frames(L[None, i:i + step])
            out.append(self._flatten(self.model._gather(plan, store, len(self.frames))))
        return np.concatenate(out, axis=0)

    def fusable(self, batch: _Batch) -> bool:
        """Whether a batch's closing poses can be fused: modelled children, X-dependent parents (cached)."""
        key = ("fusable", id(batch))
        if key not in self._columns:
            ok = (not batch.need_R and all(f in self.index for f in batch.children)
                  and not any(f in self.index for f in batch.parents))
            self._columns[key] = (batch, ok)
        return self._columns[key][1]

    def columns(self, batch: _Batch) -> np.ndarray:
        """Coefficients of the translations of a batch's children (cached per batch).

        Returns
        -------
        (F, B, 3) array
            F monomials, B children.
        """
        key = id(batch)
        if key not in self._columns:
            cols = np.array([[3 * self.index[f] + i for i in range(3)] for f in batch.children])
            assert self.W is not None, "columns of a fitted model only"
            self._columns[key] = (batch, np.ascontiguousarray(self.W[:, cols]))
        return self._columns[key][1]

    def grouping(self, batch: _Batch) -> "_Grouping":
        """Group the batch's children by parent, with their coefficients component-major (cached per batch)."""
        key = ("grouping", id(batch))
        if key not in self._columns:
            parents = list(dict.fromkeys(batch.parents))
            which = np.array([parents.index(p) for p in batch.parents])
            order = np.argsort(which, kind="stable")
            counts = np.bincount(which, minlength=len(parents))
            ends = np.cumsum(counts)
            Wv = self.columns(batch)[:, order]                                       # (F, B, 3)
            Wt = np.ascontiguousarray(np.transpose(Wv, (2, 1, 0)).reshape(-1, Wv.shape[0]))   # (3B, F)
            inverse = np.argsort(order, kind="stable")
            self._columns[key] = (batch, _Grouping(parents, list(zip(ends - counts, ends)), order, Wt,
                                                   np.repeat(np.arange(len(parents)), counts), inverse,
                                                   bool(np.array_equal(order, np.arange(len(order))))))
        return self._columns[key][1]

    def evaluate(self, L: np.ndarray) -> "_PolyFrames":
        """Modelled frames for free samples, evaluated lazily (see _PolyFrames).

        Parameters
        ----------
        L : (Pl, N, dl) array

        Returns
        -------
        _PolyFrames
            Looked up like exact frames: translations (B, Pl, N, 3), rotations (B, Pl, N, 3, 3).
        """
        assert self.degree is not None, "evaluate a fitted model only"
        u = self.standardised(L).reshape(-1, self.d)
        return _PolyFrames(self, u, L.shape[:-1])

    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the flat monomial plan of the compiled kernel (:func:`flat_plan` of the fitted degree, cached)."""
        if self._plan is None:
            assert self.degree is not None, "the plan of a fitted model only"
            self._plan = flat_plan(self.d, self.degree)
        return self._plan

    def report(self) -> dict:
        """Report what was fitted and how well (for the result's diagnostics).

        ``variables`` counts the free variables the polynomial reads: 0 when there is none
        (no modelled frame, or no degree fitted within the tolerance).
        """
        return {"frames": len(self.frames), "degree": self.degree, "used": bool(self.ok),
                "variables": int(self.d) if self.W is not None else 0, "fit_errors": self.errors}


@dataclass
class _Grouping:
    """A relation batch's children grouped by parent (see :meth:`ArcModel.grouping`).

    ``parents`` the K distinct parents; ``segments`` [(start, stop)] of each one's children
    in ``order`` (indices into the batch); ``Wt`` (3 B, F) the children's translation
    coefficients, component-major, in that order; ``parent_of`` (B,) each grouped child's
    parent (index into ``parents``); ``inverse`` the permutation back to the batch order
    (``identity`` when ``order`` is already that order).
    """

    parents: list[str]
    segments: list[tuple[int, int]]
    order: np.ndarray
    Wt: np.ndarray
    parent_of: np.ndarray
    inverse: np.ndarray
    identity: bool


class _PolyFrames:
    """Modelled class-L frames for one sample array, looked up like exact frames.

    ``relative`` fuses the closing-pose computation of point relations whose parents are
    X-dependent frames (a face) and whose children are modelled (a probe tip): since
    ``t_tip = Phi W``, the pose of the tip in the face frame is
    ``R_face^T (Phi W - t_face) = Phi W'`` with the rotation and offset folded into
    per-individual coefficients ``W'``: one batched matrix product, no per-sample
    transform.  With few samples per individual, building ``W'`` costs more than the
    per-sample rotation it saves, so the plain product is used instead.
    """

    # the rotation is folded into per-individual coefficients only with many samples per
    # individual and few individuals (the final estimate: 1 x 1024); else it is applied
    # per parent after the product (measured at 1000 contacts, degree 3: 100 x 16 samples
    # 144 vs 281 ms, 100 x 64: 538 vs 2031 ms folded)
    FOLD_MIN_SAMPLES = 48
    FOLD_MAX_INDIVIDUALS_SHARE = 8

    def __init__(self, arc: ArcModel, u: np.ndarray, lead: tuple[int, ...]) -> None:
        self.arc = arc
        self.u = u
        self._Phi: Optional[np.ndarray] = None
        self.lead = lead
        self.full_index = {f: i for i, f in enumerate(arc.full)}
        self._t: Optional[np.ndarray] = None
        self._R: Optional[np.ndarray] = None

    @property
    def Phi(self) -> np.ndarray:
        """Monomial features (M, F) of the standardised samples ``u`` (M, d), computed on first use.

        The compiled closing-pose kernel reads ``u`` itself, so a GA evaluation never builds them.
        """
        if self._Phi is None:
            assert self.arc.degree is not None, "evaluate a fitted model only"
            self._Phi = monomials(self.u, self.arc.degree)
        return self._Phi

    def _all(self) -> tuple[np.ndarray, Optional[np.ndarray]]:
        if self._t is None:
            arc = self.arc
            Y = self.Phi @ arc.W
            nb = len(arc.frames)
            self._t = np.moveaxis(Y[:, :3 * nb].reshape(self.lead + (nb, 3)), -2, 0)     # (Bn, Pl, N, 3)
            if arc.full:
                self._R = np.moveaxis(Y[:, 3 * nb:].reshape(self.lead + (len(arc.full), 3, 3)), -3, 0)
        return self._t, self._R

    def get(self, names: Sequence[str], need_R: bool) -> tuple[Optional[np.ndarray], np.ndarray]:
        """(R or None, t) for frames ``names``, stacked on a leading axis."""
        t_all, R_all = self._all()
        idx = [self.arc.index[f] for f in names]
        t = t_all if idx == list(range(len(self.arc.frames))) else t_all[idx]
        R = None
        if need_R:
            assert R_all is not None, "rotations of frames flagged as needing them only"
            R = R_all[[self.full_index[f] for f in names]]
        return R, t

    def matrices(self, names: Sequence[str]) -> np.ndarray:
        """Full 4x4 poses of modelled frames (those flagged as needing rotations)."""
        R, t = self.get(names, True)
        T = np.zeros(t.shape[:-1] + (4, 4))
        T[..., :3, :3] = R
        T[..., :3, 3] = t
        T[..., 3, 3] = 1.0
        return T

    def relative(self, model: Model, batch: _Batch, store: dict, lookup: Optional[Callable]) -> tuple[np.ndarray, Any]:
        """Compute the closing pose (t, R) of a relation batch; fused when the batch allows it."""
        if not self.arc.fusable(batch):
            return model._relative(batch, store, lookup)
        Pl, N = self.lead if len(self.lead) == 2 else (1,) + tuple(self.lead)
        if getattr(model, "jit", False) and self._Phi is None:
            fast = self._compiled(model, batch, store, Pl, N)
            if fast is not None:
                return fast, None
        if N >= self.FOLD_MIN_SAMPLES and Pl * self.FOLD_MAX_INDIVIDUALS_SHARE <= N:
            return self._folded(model, batch, store, Pl, N), None
        return self._grouped(model, batch, store, Pl, N), None

    def _compiled(self, model: Model, batch: _Batch, store: dict, Pl: int, N: int) -> Optional[np.ndarray]:
        """Compute the closing translations (B, Pl, N, 3) with the fused compiled kernel (None when it is off).

        Agrees with :meth:`_grouped` to round-off (the products are summed in another order).
        """
        from .kernels import poly_closing
        g = self.arc.grouping(batch)
        key = ("compiled", id(batch))
        if key not in self.arc._columns:
            Wv = self.arc.columns(batch)                                  # (F, B, 3), batch order
            parent_of = np.empty(len(batch.children), dtype=np.int64)
            parent_of[g.order] = g.parent_of
            self.arc._columns[key] = (batch, (np.ascontiguousarray(Wv.reshape(Wv.shape[0], -1).T), parent_of))
        Wt, parent_of = self.arc._columns[key][1]                        # (3 B, F), (B,)
        Ru, tu = model._lookup_exact(store)(g.parents, True)            # (K, P', 1, 3, 3), (K, P', 1, 3)
        src, var = self.arc.plan()
        return poly_closing(self.u, src, var, Wt, parent_of, Ru[:, :, 0], tu[:, :, 0], (Pl, N))

    def _grouped(self, model: Model, batch: _Batch, store: dict, Pl: int, N: int) -> np.ndarray:
        """Compute the closing translations (B, Pl, N, 3): one product for every sample, then each child's parent rotation.

        The tips' translations come out of one product ``W^T Phi^T`` laid out
        component-major (3, B, Pl, N), with the children grouped by parent; each child's
        parent pose is gathered along the batch axis, so the rotation into the parent frame
        is nine whole-batch multiply-adds (not nine per parent: the arrays are small in the
        GA, where the per-call cost dominated); the result is returned as a (B, Pl, N, 3)
        view of that layout, whose components (what the laws read) are contiguous.
        """
        g = self.arc.grouping(batch)
        Ru, tu = model._lookup_exact(store)(g.parents, True)            # (K, P', 1, 3, 3), (K, P', 1, 3)
        Rb, tb = Ru[g.parent_of, :, 0], tu[g.parent_of, :, 0]           # (B, P', 3, 3), (B, P', 3) grouped order
        B = len(batch.children)
        Y = (g.Wt @ self.Phi.T).reshape(3, B, Pl, N)                      # rows in grouped order
        d = Y - np.moveaxis(tb, -1, 0)[..., None]                        # (3, B, P, N)
        R = np.moveaxis(Rb, (2, 3), (0, 1))[..., None]                   # (3, 3, B, P', 1): R[j, i]
        out = np.empty((3,) + d.shape[1:])
        for i in range(3):
            o = out[i]
            np.multiply(d[0], R[0, i], out=o)
            o += d[1] * R[1, i]
            o += d[2] * R[2, i]
        if not g.identity:
            out = out[:, g.inverse]                                      # back to the batch's child order
        return np.moveaxis(out, 0, -1)

    def _folded(self, model: Model, batch: _Batch, store: dict, Pl: int, N: int) -> np.ndarray:
        """Compute the closing translations (B, Pl, N, 3), each individual's rotation folded into its coefficients."""
        Ru, tu = model._lookup_exact(store)(batch.parents, True)        # (B, P', 1, 3, 3), (B, P', 1, 3)
        B = len(batch.children)
        Ru, tu = Ru[:, :, 0], tu[:, :, 0]                                # (B, P', 3, 3), (B, P', 3)
        Wv = self.arc.columns(batch)                                     # (F, B, 3)
        Pw = Ru.shape[1]
        F = self.Phi.shape[1]
        # W'[p, f, b, i] = sum_j Wv[f, b, j] Ru[b, p, j, i]; offset folded into the constant feature
        Wp = np.matmul(np.swapaxes(Wv, 0, 1)[:, None], Ru)                # (B, P', F, 3)
        off = (tu[..., None, :] @ Ru)[..., 0, :]                         # (B, P', 3): Ru^T tu
        Wp[:, :, 0] -= off
        Wp = np.ascontiguousarray(np.transpose(Wp, (1, 2, 0, 3)))         # (P', F, B, 3)
        Phi = self.Phi.reshape(Pl, N, F)
        out = np.matmul(Phi, Wp.reshape(Pw, F, B * 3))                   # (P, N, 3B)
        return np.moveaxis(out.reshape(out.shape[:2] + (B, 3)), 2, 0)    # (B, P, N, 3)
