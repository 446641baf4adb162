"""Fused kernels (numba) beside their plain-numpy reference versions.

Measured first (cProfile, paper calibration, one BLAS thread): the per-individual
expectation propagation of the objective's proposal is the largest single cost of a solve
(0.45 of 1.2 s: ~40 numpy calls per sweep on (P, F) and (P, d, d) arrays of a few elements
each, plus batched 6 x 6 inverses).  :func:`ep_sweeps` fuses it: one compiled loop per
individual, Cholesky solves in place, the half-Gaussian's tilted moments in closed form.
The reference is :func:`bayes_cad_ros.core.objective.expectation_propagation`;
``test/test_kernels.py`` checks the two agree.

numba is imported on first use only (``bayes-cad check`` never pays its ~0.4 s import), the
kernel is compiled once and cached on disk (``cache=True``); set ``BAYES_CAD_JIT=0`` to use
the numpy path.  Laws other than Gaussian-like (default ``tilted_moments``) and
half-Gaussian ones go the numpy way.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any, Optional

import numpy as np

_STATE: dict = {}

GAUSS, HALF = 0, 1


def build_once(state: dict, key: str, build: Callable[[], Any], enabled: bool) -> bool:
    """Build a compiled kernel into ``state[key]`` on the first call; whether it can be used.

    Shared by this module and :mod:`.chain_kernel`: not ``enabled`` or numba missing
    (ImportError) means the numpy path, decided once per process.
    """
    if "ok" not in state:
        ok = enabled
        if ok:
            try:
                state[key] = build()
            except ImportError:
                ok = False
        state["ok"] = ok
    return bool(state["ok"])


def available() -> bool:
    """Whether the compiled kernels can be used (numba importable, ``BAYES_CAD_JIT`` not 0)."""
    ok = _STATE.get("ok")
    if ok is not None:                 # decided once per process (every kernel call asks: no environment lookup)
        return bool(ok)
    return build_once(_STATE, "ep", _build, os.environ.get("BAYES_CAD_JIT", "1") != "0")


def warm() -> float:
    """Import numba and load (or compile) this module's kernels now; returns the seconds it took.

    Through :func:`.warmup.warm` (with the chain kernels) for long-lived processes (the
    node's worker) and installs (``dev.sh``) so that no solve pays it.
    """
    import time
    t = time.perf_counter()
    if available():
        from .distributions import HalfGaussian
        law = [(0, 1, HalfGaussian.stack([HalfGaussian(1.0)]))]
        ep_sweeps(np.ones((1, 1, 1)), np.zeros((1, 1)), law, 0.0, np.ones((1, 1)), np.zeros((1, 1)),
                  np.ones(1), np.zeros(1), 1)
        none = np.zeros(0, dtype=np.int64)
        poly_closing(np.zeros((1, 1)), none, none, np.zeros((3, 2)), np.zeros(1, dtype=np.int64),
                     np.eye(3)[None, None], np.zeros((1, 1, 3)), (1, 1))
        for writeable in (True, False):        # the frame store hands out read-only parents too
            parents = np.tile(np.eye(4), (1, 1, 1, 1, 1))
            parents.flags.writeable = writeable
            compose_rz(parents, np.eye(3)[None], np.zeros((1, 3)), np.zeros((1, 1, 1)))
    return time.perf_counter() - t


def site_arrays(laws: list, F: int, T: float) -> Optional[tuple]:
    """Per-feature law arrays (kind, a, b) for the kernel, or None if a law is not supported.

    Gaussian-like laws (the default ``tilted_moments``): ``a, b`` = the mean and std of
    ``gaussian_approx(T)``; half-Gaussians: ``a, b`` = lower edge and sigma.

    Parameters
    ----------
    laws : list of (start, stop, law)
        Stacked laws over the feature axis, as :meth:`.model.Model.gauss_features` gives them.
    F : int
        Number of features.
    T : float

    Returns
    -------
    (kind (F,) int64, a (F,), b (F,)) arrays, or None
    """
    from .distributions import Distribution, HalfGaussian
    kind = np.zeros(F, dtype=np.int64)
    a = np.zeros(F)
    b = np.ones(F)
    for lo, hi, law in laws:
        if isinstance(law, HalfGaussian):
            kind[lo:hi] = HALF
            params = law.params()
            a[lo:hi] = np.broadcast_to(np.asarray(params["lower"], dtype=np.float64), (hi - lo,))
            b[lo:hi] = np.broadcast_to(np.asarray(params["sigma"], dtype=np.float64), (hi - lo,))
        elif type(law).tilted_moments is Distribution.tilted_moments:
            approx = law.gaussian_approx(T)
            if approx is None:
                return None
            a[lo:hi] = np.broadcast_to(np.asarray(approx[0], dtype=np.float64), (hi - lo,))
            b[lo:hi] = np.broadcast_to(np.asarray(approx[1], dtype=np.float64), (hi - lo,))
        else:
            return None
    return kind, a, b


def ep_sweeps(J: np.ndarray, r: np.ndarray, laws: list, T: float, tau: np.ndarray, nu: np.ndarray,
              lam0: np.ndarray, m0: np.ndarray, iters: int, damping: float = 0.8,
              with_sigma: bool = False) -> Optional[tuple]:
    """Compiled :func:`~.objective.expectation_propagation`; None when a law is not supported.

    Parameters
    ----------
    J : (P, F, d) array
    r, tau, nu : (P, F) arrays
    laws, T, iters, damping
        As the reference.
    lam0, m0 : (d,) arrays
    with_sigma : bool
        Also return the covariances ``Lam^-1`` (P, d, d), which the sweeps compute anyway
        (from the Cholesky factor; NaN for an individual whose precision is not positive definite).

    Returns
    -------
    (mu (P, d), Lam (P, d, d), tau (P, F), nu (P, F)[, Sigma (P, d, d)]) arrays, or None
    """
    if not available():
        return None
    arrays = site_arrays(laws, J.shape[1], T)
    if arrays is None:
        return None
    kind, a, b = arrays
    J = np.ascontiguousarray(J, dtype=float)
    r = np.ascontiguousarray(r, dtype=float)
    tau = np.array(tau, dtype=float, copy=True, order="C")
    nu = np.array(nu, dtype=float, copy=True, order="C")
    mu = np.empty((J.shape[0], J.shape[2]))
    Lam = np.empty((J.shape[0], J.shape[2], J.shape[2]))
    Sig = np.empty_like(Lam)
    _STATE["ep"](J, r, kind, a, b, float(T), tau, nu, np.asarray(lam0, dtype=float), np.asarray(m0, dtype=float),
                 int(iters), float(damping), mu, Lam, Sig)
    return (mu, Lam, tau, nu, Sig) if with_sigma else (mu, Lam, tau, nu)


def compose_rz(parents: np.ndarray, R_xy: np.ndarray, t: np.ndarray, theta: np.ndarray) -> Optional[np.ndarray]:
    """Compiled :func:`~.model._compose_rz`: ``parents @ [R_xy Rz(theta), t]`` for B revolute frames.

    Parameters
    ----------
    parents : (B, P', N', 4, 4) array
    R_xy : (B, 3, 3) array
    t : (B, 3) array
    theta : (B, P'', N'') array
        Broadcast against the parents' (P', N').

    Returns
    -------
    (B, P, N, 4, 4) array, or None when the kernels are off or the shapes are not 5-D.
    """
    if not available() or parents.ndim != 5 or theta.ndim != 3:
        return None
    shape = np.broadcast_shapes(parents.shape[1:3], theta.shape[1:3])
    out = np.empty((parents.shape[0],) + shape + (4, 4))
    _STATE["rz"](np.ascontiguousarray(parents, dtype=float), np.ascontiguousarray(R_xy, dtype=float),
                 np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(theta, dtype=float), out)
    return out


def _compose_rz_all(parents: np.ndarray, R_xy: np.ndarray, t: np.ndarray, theta: np.ndarray,
                    out: np.ndarray) -> None:
    """Loop of :func:`compose_rz` (size-1 population or sample axes broadcast by index)."""
    B, P, N = out.shape[0], out.shape[1], out.shape[2]
    Pp, Np, Pt, Nt = parents.shape[1], parents.shape[2], theta.shape[1], theta.shape[2]
    A = np.empty((3, 3))
    for b in range(B):
        for p in range(P):
            for n in range(N):
                M = parents[b, p if Pp > 1 else 0, n if Np > 1 else 0]
                th = theta[b, p if Pt > 1 else 0, n if Nt > 1 else 0]
                c, s = math.cos(th), math.sin(th)
                for i in range(3):
                    for j in range(3):
                        A[i, j] = M[i, 0] * R_xy[b, 0, j] + M[i, 1] * R_xy[b, 1, j] + M[i, 2] * R_xy[b, 2, j]
                    o = out[b, p, n]
                    o[i, 0] = A[i, 0] * c + A[i, 1] * s
                    o[i, 1] = A[i, 1] * c - A[i, 0] * s
                    o[i, 2] = A[i, 2]
                    o[i, 3] = M[i, 0] * t[b, 0] + M[i, 1] * t[b, 1] + M[i, 2] * t[b, 2] + M[i, 3]
                o = out[b, p, n]
                o[3, 0] = 0.0
                o[3, 1] = 0.0
                o[3, 2] = 0.0
                o[3, 3] = 1.0


def poly_closing(u: np.ndarray, src: np.ndarray, var: np.ndarray, Wt: np.ndarray, parent_of: np.ndarray,
                 R: np.ndarray, t: np.ndarray, lead: tuple[int, int]) -> Optional[np.ndarray]:
    """Compiled closing translations of modelled children in their parents' frames (arc model, fused).

    The reference is :meth:`.arcs._PolyFrames._grouped`: ``R_k^T (Phi(u) W_b - t_k)`` per child
    ``b`` with parent ``k``.  Here each sample's monomials stay in a small buffer (the
    (M, F) feature matrix and the (3, B, P, N) intermediates are never written), which is
    where the numpy path spends its time (memory traffic, not arithmetic).

    Parameters
    ----------
    u : (Pl * N, d) array
        Standardised free samples.
    src, var : (F - 1 - d,) int64 arrays
        Monomial plan: feature ``1 + d + r`` is feature ``src[r]`` times ``u[var[r]]``.
    Wt : (3 B, F) array
        Translation coefficients, transposed: row ``3 b + i`` is component i of child b (batch order).
    parent_of : (B,) int64 array
        Each child's parent (index into R, t).
    R, t : (K, P', 3, 3), (K, P', 3) arrays
        Parent poses (``P'`` is 1 or P).
    lead : (Pl, N)

    Returns
    -------
    (B, P, N, 3) array (a view of a component-major (3, B, P, N) array), or None when the kernels are off.
    """
    if not available():
        return None
    if Wt.shape[1] != 1 + u.shape[1] + len(src) or Wt.shape[0] != 3 * len(parent_of):
        # the kernel does not check bounds: a plan of another model would write past its arrays
        raise ValueError(f"poly_closing: coefficients {Wt.shape} do not match {u.shape[1]} variables, "
                         f"{len(src)} higher monomials and {len(parent_of)} children")
    Pl, N = lead
    P = max(Pl, R.shape[1])
    out = np.empty((3, len(parent_of), P, N))
    _STATE["poly"](np.ascontiguousarray(u, dtype=float), src, var, np.ascontiguousarray(Wt, dtype=float), parent_of,
                   np.ascontiguousarray(R, dtype=float), np.ascontiguousarray(t, dtype=float), Pl, N, out)
    return np.moveaxis(out, 0, -1)


def _poly_closing_all(u: np.ndarray, src: np.ndarray, var: np.ndarray, Wt: np.ndarray, parent_of: np.ndarray,
                      R: np.ndarray, t: np.ndarray, Pl: int, N: int, out: np.ndarray) -> None:
    """Loop of :func:`poly_closing`: blocks of samples (monomials, one BLAS product, rotations) kept in cache.

    Sample-minor throughout (features (F, BS), translations (3 B, BS)): the monomial
    products and the rotations run along contiguous sample rows, and each child's output
    row ``out[i, b, p]`` is written in sample order (laid out sample-major, as before,
    the rotations were ~60 % of the kernel: 30 scattered stores per sample).
    """
    F, d, M = Wt.shape[1], u.shape[1], u.shape[0]
    B, P = out.shape[1], out.shape[2]
    BS = max(1, min(128, M))                     # samples per block: (F, BS) features stay in L2
    phi = np.zeros((F, BS))                      # zeros: a short last block's spare columns stay finite
    pl_of = np.empty(BS, dtype=np.int64)
    n_of = np.empty(BS, dtype=np.int64)
    shared = R.shape[1] == 1
    for m0 in range(0, M, BS):
        nb = min(BS, M - m0)
        for k in range(nb):
            phi[0, k] = 1.0
            pl_of[k] = (m0 + k) // N
            n_of[k] = m0 + k - pl_of[k] * N
        for j in range(d):
            for k in range(nb):
                phi[1 + j, k] = u[m0 + k, j]
        for r in range(src.shape[0]):
            a, v, row = src[r], 1 + var[r], 1 + d + r
            for k in range(nb):
                phi[row, k] = phi[a, k] * phi[v, k]
        y = np.dot(Wt, phi)                      # (3 B, BS): the same BLAS product as the numpy path
        for b in range(B):
            c = parent_of[b]
            for k in range(nb):
                lo = 0 if Pl == 1 else pl_of[k]  # one sample set shared by every individual, else the sample's own
                for p in range(lo, P if Pl == 1 else lo + 1):
                    q = 0 if shared else p
                    _closing_point(y, b, k, R[c, q], t[c, q], out, p, n_of[k])


def _closing_point(y: np.ndarray, b: int, k: int, R: np.ndarray, t: np.ndarray, out: np.ndarray, p: int,
                   n: int) -> None:
    """Write ``out[:, b, p, n] = R^T (y[3 b: 3 b + 3, k] - t)`` (one child, one sample; compiled, inlined)."""
    d0 = y[3 * b, k] - t[0]
    d1 = y[3 * b + 1, k] - t[1]
    d2 = y[3 * b + 2, k] - t[2]
    for i in range(3):
        out[i, b, p, n] = d0 * R[0, i] + d1 * R[1, i] + d2 * R[2, i]


def rect_half_gauss_sum(t: np.ndarray, half: np.ndarray, scale: np.ndarray, law: Any,
                        T: float) -> Optional[np.ndarray]:
    """Compiled sum over B point-on-rectangle contacts of ``log HalfGaussian(tz) + log in-rectangle(tx, ty)``.

    The reference is :meth:`.relations.PointOnFace.batch_log_terms` (its rectangle path,
    a half-Gaussian law) summed over the batch axis: one pass over the poses instead of
    ~15 full-size numpy passes; the same IEEE operations per element (the normalisers are
    computed by numpy), so equal to the reference bit for bit or to round-off.

    Parameters
    ----------
    t : (B, P', N', 3) array
        Closing translations (any strides).
    half : (B, P'', N'', 2) array
        Half sizes of the rectangles.
    scale : (B,) array
        Inequality length scales.
    law : stacked HalfGaussian
        Per-contact ``sigma`` and ``lower`` (B,) or scalars.
    T : float

    Returns
    -------
    (P, N) array (the broadcast of P', P'' and N', N''), or None when the kernels are off
    or the arrays are not 4-D.
    """
    if not available() or t.ndim != 4 or half.ndim != 4 or t.shape[-1] != 3 or half.shape[-1] != 2:
        return None
    B = t.shape[0]
    if half.shape[0] != B:
        return None
    # the signature takes writeable arrays: read-only ones (cached views) are copied
    arrs = [a if a.flags.writeable else a.copy()
            for a in (np.asarray(t, dtype=np.float64), np.asarray(half, dtype=np.float64))]
    vec = [np.array(np.broadcast_to(np.asarray(v, dtype=np.float64), (B,))) for v in (scale, law.sigma, law.lower)]
    sigma = vec[1]
    s_pos = sigma * (1.0 + T)
    norm = math.log(2.0) - np.log(s_pos) - 0.5 * math.log(2.0 * math.pi)   # as HalfGaussian.log_kernel
    P = max(t.shape[1], half.shape[1])
    N = max(t.shape[2], half.shape[2])
    out = np.empty((P, N))
    _STATE["rect_hg"](arrs[0], arrs[1], vec[0], vec[1], vec[2], s_pos, norm, float(T), out)
    return out


def _rect_hg_sum(t: np.ndarray, half: np.ndarray, scale: np.ndarray, sigma: np.ndarray, lower: np.ndarray,
                 s_pos: np.ndarray, norm: np.ndarray, T: float, out: np.ndarray) -> None:
    """Loop of :func:`rect_half_gauss_sum` (element formulas in the numpy reference's operation order).

    Contacts outermost (``out`` accumulates them in order, as numpy's sum over the batch
    axis), samples innermost: the poses are read along their sample stride.
    """
    B, P, N = t.shape[0], out.shape[0], out.shape[1]
    out[:, :] = 0.0
    for b in range(B):
        w = scale[b] * T
        ww = w * w
        s_neg = sigma[b] * T
        for p in range(P):
            pt = p if t.shape[1] > 1 else 0
            ph = p if half.shape[1] > 1 else 0
            for n in range(N):
                nt = n if t.shape[2] > 1 else 0
                nh = n if half.shape[2] > 1 else 0
                dx = abs(t[b, pt, nt, 0]) - half[b, ph, nh, 0]
                dy = abs(t[b, pt, nt, 1]) - half[b, ph, nh, 1]
                d = t[b, pt, nt, 2] - lower[b]
                if T <= 0.0:
                    z = d / s_pos[b]
                    hg = norm[b] - 0.5 * z * z if d >= 0.0 else -math.inf
                    rect = 0.0 if (dx <= 0.0 and dy <= 0.0) else -math.inf
                else:
                    # np.maximum(x, 0) propagates NaN: so do these
                    dx = dx if (dx > 0.0 or dx != dx) else 0.0
                    dy = dy if (dy > 0.0 or dy != dy) else 0.0
                    rect = -0.5 * (dx * dx + dy * dy) / ww
                    z = d / (s_pos[b] if d >= 0.0 else s_neg)
                    hg = z * z * -0.5 + norm[b]
                out[p, n] += hg + rect


# ---------------------------------------------------------------------- scalar math (plain Python)
def erfcx(x: float) -> float:
    """Scaled complementary error function ``exp(x^2) erfc(x)`` (asymptotic series for x > 25)."""
    if x < 25.0:
        return math.exp(x * x) * math.erfc(x) if x > -26.0 else math.inf
    x2 = 1.0 / (x * x)
    return (1.0 - 0.5 * x2 + 0.75 * x2 * x2 - 1.875 * x2 * x2 * x2) / (x * math.sqrt(math.pi))


def log_ndtr(z: float) -> float:
    """``log Phi(z)``, stable in the lower tail (through erfcx)."""
    if z > -1.0:
        return math.log(0.5 * math.erfc(-z / math.sqrt(2.0)))
    return math.log(0.5 * erfcx(-z / math.sqrt(2.0))) - 0.5 * z * z


def _piece(z: float, v: float, width: float, side: float) -> tuple:
    """One side of the two-piece kernel: (log mass, mean, variance) of ``N(x; z, v) N(x; 0, width)`` on that side."""
    vp = 1.0 / (1.0 / v + 1.0 / (width * width))
    mp = vp * z / v
    sp = math.sqrt(vp)
    logC = 0.5 * math.log(vp / v) + 0.5 * (mp * mp / vp - z * z / v)
    beta = side * mp / sp
    lam = math.sqrt(2.0 / math.pi) / erfcx(-beta / math.sqrt(2.0))
    vf = 1.0 - beta * lam - lam * lam
    if beta < -4.0:
        vf = max(vf, 0.5 / max(beta * beta, 16.0))
    return logC + log_ndtr(beta), mp + side * sp * lam, vp * max(vf, 1e-12)


def half_gauss_tilted(m: float, v: float, lower: float, sigma: float, T: float) -> tuple:
    """Moments of ``N(x; m, v)`` times the relaxed half-Gaussian kernel (as ``HalfGaussian.tilted_moments``).

    Returns
    -------
    mean, variance : float
    """
    z = m - lower
    l0, e0, v0 = _piece(z, v, sigma * (1.0 + T), 1.0)
    if T <= 0.0:
        return lower + e0, v0
    l1, e1, v1 = _piece(z, v, sigma * T, -1.0)
    top = max(l0, l1)
    w0, w1 = math.exp(l0 - top), math.exp(l1 - top)
    mean = (w0 * e0 + w1 * e1) / (w0 + w1)
    m2 = (w0 * (v0 + e0 * e0) + w1 * (v1 + e1 * e1)) / (w0 + w1)
    return lower + mean, max(m2 - mean * mean, 1e-300)


def _site_precision(Jp: np.ndarray, rp: np.ndarray, taup: np.ndarray, nup: np.ndarray, lam0: np.ndarray,
                    m0: np.ndarray, Lam: np.ndarray, eta: np.ndarray) -> None:
    """Natural parameters of one individual's site posterior: precision Lam, shift eta (in place)."""
    F, d = Jp.shape
    for i in range(d):
        eta[i] = lam0[i] * m0[i]
        for j in range(d):
            Lam[i, j] = lam0[i] if i == j else 0.0
    for f in range(F):
        w = nup[f] - taup[f] * rp[f]
        for i in range(d):
            ti = taup[f] * Jp[f, i]
            eta[i] += Jp[f, i] * w
            for j in range(d):
                Lam[i, j] += ti * Jp[f, j]


def _cholesky(A: np.ndarray, Lc: np.ndarray) -> bool:
    """Lower Cholesky factor of A into Lc (in place); False if A is not positive definite."""
    d = A.shape[0]
    for i in range(d):
        for j in range(i + 1):
            acc = A[i, j]
            for k in range(j):
                acc -= Lc[i, k] * Lc[j, k]
            if i == j:
                if not acc > 0.0:
                    return False
                Lc[i, i] = math.sqrt(acc)
            else:
                Lc[i, j] = acc / Lc[j, j]
    return True


def _cholesky_inverse(Lc: np.ndarray, out: np.ndarray) -> None:
    """(Lc Lc^T)^-1 into out, column by column (forward then backward substitution)."""
    d = Lc.shape[0]
    col = np.zeros(d)
    for c in range(d):
        for i in range(d):                       # forward: Lc y = e_c
            acc = 1.0 if i == c else 0.0
            for k in range(i):
                acc -= Lc[i, k] * col[k]
            col[i] = acc / Lc[i, i]
        for i in range(d - 1, -1, -1):           # backward: Lc^T x = y
            acc = col[i]
            for k in range(i + 1, d):
                acc -= Lc[k, i] * col[k]
            col[i] = acc / Lc[i, i]
        for i in range(d):
            out[i, c] = col[i]


def _posterior(Jp: np.ndarray, rp: np.ndarray, taup: np.ndarray, nup: np.ndarray, lam0: np.ndarray, m0: np.ndarray,
               mu: np.ndarray, Lam: np.ndarray, Sig: np.ndarray, eta: np.ndarray, Lc: np.ndarray) -> bool:
    """Site posterior of one individual: precision Lam, covariance Sig, mean mu; False if not positive definite."""
    d = Jp.shape[1]
    _site_precision(Jp, rp, taup, nup, lam0, m0, Lam, eta)
    if not _cholesky(Lam, Lc):
        return False
    _cholesky_inverse(Lc, Sig)
    for i in range(d):
        acc = 0.0
        for j in range(d):
            acc += Sig[i, j] * eta[j]
        mu[i] = acc
    return True


def _site_update(Jp: np.ndarray, rp: np.ndarray, f: int, kind: np.ndarray, a: np.ndarray, b: np.ndarray, T: float,
                 taup: np.ndarray, nup: np.ndarray, mu: np.ndarray, Sig: np.ndarray, ok: bool,
                 cap: float) -> tuple[float, float]:
    """Return site f's new (tau, nu) from its cavity and tilted moments (the old ones if the update is not valid)."""
    d = Jp.shape[1]
    s = 0.0
    mk = rp[f]
    for i in range(d):
        mk += Jp[f, i] * mu[i]
        acc = 0.0
        for j in range(d):
            acc += Sig[i, j] * Jp[f, j]
        s += Jp[f, i] * acc
    vc = 1.0 / (1.0 / s - taup[f]) if ok and s > 0.0 else math.nan
    if not (vc > 0.0 and math.isfinite(vc)):
        return taup[f], nup[f]
    mc = vc * (mk / s - nup[f])
    if kind[f] == 1:
        mt, vt = half_gauss_tilted(mc, vc, a[f], b[f], T)
    else:
        prec = 1.0 / vc + 1.0 / (b[f] * b[f])
        mt, vt = (mc / vc + a[f] / (b[f] * b[f])) / prec, 1.0 / prec
    t_new = 1.0 / vt - 1.0 / vc
    n_new = mt / vt - mc / vc
    if math.isfinite(t_new) and math.isfinite(n_new) and 0.0 < t_new < cap:
        return t_new, n_new
    return taup[f], nup[f]


def _moved_little(mu: np.ndarray, mu_old: np.ndarray, Sig: np.ndarray) -> bool:
    """Tell whether every component of the mean moved by less than a tenth of its posterior std."""
    for i in range(mu.shape[0]):
        if not abs(mu[i] - mu_old[i]) < 0.1 * math.sqrt(max(Sig[i, i], 1e-300)):
            return False
    return True


def _ep_individual(Jp: np.ndarray, rp: np.ndarray, kind: np.ndarray, a: np.ndarray, b: np.ndarray, T: float,
                   taup: np.ndarray, nup: np.ndarray, lam0: np.ndarray, m0: np.ndarray, iters: int, damping: float,
                   mu: np.ndarray, Lam: np.ndarray, Sig: np.ndarray) -> None:
    """EP sweeps of one individual, in place (the reference's per-individual semantics); Sig: Lam's inverse."""
    F, d = Jp.shape
    eta = np.empty(d)
    Lc = np.zeros((d, d))
    mu_old = np.empty(d)
    tau0 = taup.copy()
    nu0 = nup.copy()
    cap = 1e4 * np.max(taup) + 1e-300 if F > 0 else 1e-300
    ok = _posterior(Jp, rp, taup, nup, lam0, m0, mu, Lam, Sig, eta, Lc)
    tn = np.empty(F)
    nn = np.empty(F)
    for _ in range(iters):
        for f in range(F):
            tn[f], nn[f] = _site_update(Jp, rp, f, kind, a, b, T, taup, nup, mu, Sig, ok, cap)
        for f in range(F):
            taup[f] = (1.0 - damping) * taup[f] + damping * tn[f]
            nup[f] = (1.0 - damping) * nup[f] + damping * nn[f]
        mu_old[:] = mu
        ok = _posterior(Jp, rp, taup, nup, lam0, m0, mu, Lam, Sig, eta, Lc)
        if ok and _moved_little(mu, mu_old, Sig):
            break
        if not ok:                                  # restart from the initial sites
            taup[:] = tau0
            nup[:] = nu0
            ok = _posterior(Jp, rp, taup, nup, lam0, m0, mu, Lam, Sig, eta, Lc)
    if not ok:
        mu[:] = math.nan
        Sig[:, :] = math.nan


def _ep_all(J: np.ndarray, r: np.ndarray, kind: np.ndarray, a: np.ndarray, b: np.ndarray, T: float, tau: np.ndarray,
            nu: np.ndarray, lam0: np.ndarray, m0: np.ndarray, iters: int, damping: float, mu: np.ndarray,
            Lam: np.ndarray, Sig: np.ndarray) -> None:
    """EP of every individual (the compiled entry point).

    Free variables no feature reads (a column of J zero for every individual: the paper's
    joint-6 zero moves no probe tip) decouple exactly, so the sweeps run on the others
    (~12 % of the EP time there) and theirs are filled in as the full sweeps compute them:
    the same result bit for bit (the full sweeps' terms in those columns are exact zeros).
    """
    P, F, d = J.shape
    act = _read_columns(J, lam0)
    k = act.shape[0]
    if k == d or k == 0:
        for p in range(P):
            _ep_individual(J[p], r[p], kind, a, b, T, tau[p], nu[p], lam0, m0, iters, damping, mu[p], Lam[p], Sig[p])
        return
    Ja, mua, Lama, Siga = np.empty((F, k)), np.empty(k), np.empty((k, k)), np.empty((k, k))
    lam0a, m0a = lam0[act], m0[act]
    for p in range(P):
        for f in range(F):
            for i in range(k):
                Ja[f, i] = J[p, f, act[i]]
        _ep_individual(Ja, r[p], kind, a, b, T, tau[p], nu[p], lam0a, m0a, iters, damping, mua, Lama, Siga)
        _embed_prior(act, lam0, m0, mua, Lama, Siga, mu[p], Lam[p], Sig[p])


def _read_columns(J: np.ndarray, lam0: np.ndarray) -> np.ndarray:
    """Return the columns (variables) of J (P, F, d) that are not zero for every individual (NaN counts as read).

    A variable whose prior precision is not positive counts as read: the full sweeps fail on it
    (no Cholesky factor) as they always did, where filling in its prior factor would divide by zero.
    """
    read = np.zeros(J.shape[2], dtype=np.bool_)
    for i in range(J.shape[2]):
        read[i] = not lam0[i] > 0.0
    for p in range(J.shape[0]):
        for f in range(J.shape[1]):
            for i in range(J.shape[2]):
                if J[p, f, i] != 0.0:
                    read[i] = True
    return np.flatnonzero(read)


def _embed_prior(act: np.ndarray, lam0: np.ndarray, m0: np.ndarray, mua: np.ndarray, Lama: np.ndarray,
                 Siga: np.ndarray, mu: np.ndarray, Lam: np.ndarray, Sig: np.ndarray) -> None:
    """One individual's posterior (mu, Lam, Sig) from the active variables' and the prior factor of the others.

    The others' entries as :func:`_posterior` computes them on a zero column: ``Sig_ii =
    (1 / sqrt(lam0_i)) / sqrt(lam0_i)`` (Cholesky inverse), ``mu_i = Sig_ii lam0_i m0_i``, no
    correlation.  As the full sweeps leave them: a NaN in the active mean (a NaN residual)
    makes the whole mean NaN (their zero columns times a NaN site are NaN); failed sub-sweeps
    (a NaN covariance) make the covariance NaN too.
    """
    d = mu.shape[0]
    for i in range(d):
        s = math.sqrt(lam0[i])
        v = 1.0 / s / s
        mu[i] = v * (lam0[i] * m0[i])
        for j in range(d):
            Lam[i, j] = lam0[i] if i == j else 0.0
            Sig[i, j] = v if i == j else 0.0
    nan_mean = False
    for i in range(act.shape[0]):
        nan_mean = nan_mean or math.isnan(mua[i])
        mu[act[i]] = mua[i]
        for j in range(act.shape[0]):
            Lam[act[i], act[j]] = Lama[i, j]
            Sig[act[i], act[j]] = Siga[i, j]
    if nan_mean:
        mu[:] = math.nan
    if math.isnan(Siga[0, 0]):
        Sig[:, :] = math.nan


def _build() -> Any:
    """Compile (or load from numba's on-disk cache) the EP kernel; returns its entry point.

    The scalar helpers are replaced in this module by their compiled versions, callees
    first, because numba resolves the globals a compiled function calls when it compiles.
    """
    import numba
    glb = globals()
    for name in ("erfcx", "log_ndtr", "_piece", "half_gauss_tilted", "_site_precision", "_cholesky",
                 "_cholesky_inverse", "_posterior", "_site_update", "_moved_little", "_ep_individual", "_read_columns",
                 "_embed_prior", "_ep_all",
                 "_compose_rz_all", "_closing_point", "_poly_closing_all"):
        glb[name] = numba.njit(cache=True, nogil=True)(glb[name])
    _STATE["rz"] = glb["_compose_rz_all"]
    _STATE["poly"] = glb["_poly_closing_all"]
    # one eager signature for any strides (the poses come as views of several layouts),
    # compiled (or loaded) here, so no solve ever compiles it
    sig = "void(f8[:, :, :, :], f8[:, :, :, :], f8[:], f8[:], f8[:], f8[:], f8[:], f8, f8[:, :])"
    # numpy's error model: a zero face scale at T > 0 gives -inf or NaN as the numpy path does, not ZeroDivisionError
    glb["_rect_hg_sum"] = numba.njit(sig, cache=True, nogil=True, error_model="numpy")(glb["_rect_hg_sum"])
    _STATE["rect_hg"] = glb["_rect_hg_sum"]
    return glb["_ep_all"]
