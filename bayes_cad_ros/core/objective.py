"""Monte Carlo estimate of the paper's objective ``G_N^T(X) = p(X) I(X)`` (eq. 2).

``I(X) = E_{L ~ p(L)}[ prod_i p_Oi(F_i(X, L)) p(H_i | F_i(X, L)) ]`` is estimated for a
whole population at once (P individuals x N samples), in the log domain, with its
standard error and effective sample size (ESS).  Two samplers:

* ``prior``: the paper's estimator.  L is drawn from its prior, one common sample set for
  every individual (common random numbers), so the class-L frames (a contact's arm chain)
  are computed once per sample set and reused by every individual and generation.
* ``laplace``: importance sampling.  When many contacts make the integrand narrow, prior
  samples almost never land where it lives and the ESS collapses.  For each individual
  the proposal is a Gaussian around the conditional mode of L (Gauss-Newton on the
  linearised closing laws, moment-matched to Gaussians), inflated, mixed with a small
  share of prior draws (a defensive mixture, so the weights stay bounded).  With weak
  data the mode is the prior mean and the covariance the prior's, so the estimator
  reduces to the paper's.  Class-L frames then come from the cached polynomial arc model.
* ``auto``: ``prior`` until the prior's ESS at the reference individual falls below a
  fraction of N, then ``laplace`` (see :meth:`Objective.adapt`).

All randomness comes from the ``rng`` given at construction; a sample set is drawn by
:meth:`resample` and kept until the next call, so that the GA compares individuals on the
same samples.
"""

from __future__ import annotations

import math

from typing import Any, Optional, Sequence

import numpy as np

from .arcs import ArcModel
from .model import Model

from .genetic import LOG_ZERO  # noqa: F401  (re-exported: below this a value is 0.0 in double)

__all__ = ["LOG_ZERO", "LogEstimate", "Objective", "expectation_propagation", "log_mean_exp"]


def _safe_inv(A: np.ndarray) -> np.ndarray:
    """Batched inverse; singular or non-finite items become NaN instead of raising."""
    ok = np.all(np.isfinite(A), axis=(-2, -1))
    out = np.full_like(A, np.nan)
    if np.all(ok):
        try:
            return np.linalg.inv(A)
        except np.linalg.LinAlgError:
            pass
    for i in np.flatnonzero(ok):
        try:
            out[i] = np.linalg.inv(A[i])
        except np.linalg.LinAlgError:
            pass
    return out


class LogEstimate:
    """Per-individual log estimates with their standard errors and ESS.

    Parameters
    ----------
    log_value, log_se, ess : (P,) arrays
    n : int
        Draws per individual.
    mode : str
        The sampler: ``prior``, ``laplace`` or ``none`` (no free variables).
    """

    __slots__ = ("log_value", "log_se", "ess", "n", "mode")

    def __init__(self, log_value: np.ndarray, log_se: np.ndarray, ess: np.ndarray, n: int, mode: str) -> None:
        self.log_value = log_value
        self.log_se = log_se
        self.ess = ess
        self.n = n
        self.mode = mode

    def __repr__(self) -> str:
        return f"LogEstimate(n={self.n}, mode={self.mode}, log_value={self.log_value!r})"


def log_mean_exp(lw: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """log(mean(exp(lw))) with its log standard error and the ESS, along ``axis``.

    Parameters
    ----------
    lw : (..., N, ...) array
        Log weights; N along ``axis``.
    axis : int

    Returns
    -------
    log_value, log_se, ess : (...) arrays
        The other axes; ``-inf``, ``inf`` and 0 where every weight is zero.
    """
    lw = np.moveaxis(np.asarray(lw, dtype=float), axis, -1)
    n = lw.shape[-1]
    m = np.max(lw, axis=-1)
    finite = np.isfinite(m)
    ms = np.where(finite, m, 0.0)
    w = np.exp(lw - ms[..., None])
    s1 = w.sum(axis=-1)
    s2 = (w * w).sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_value = np.where(finite, ms + np.log(s1 / n), -np.inf)
        rel_var = np.maximum(n * s2 / (s1 * s1) - 1.0, 0.0) / max(n - 1, 1)
        log_se = np.where(finite, np.sqrt(rel_var), np.inf)
        ess = np.where(finite, s1 * s1 / s2, 0.0)
    return log_value, log_se, ess


def _ep_posterior(J: np.ndarray, r: np.ndarray, tau: np.ndarray, nu: np.ndarray, lam0: np.ndarray,
                  m0: np.ndarray, Sigma: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaussian posterior of the sites: (mean (P, d), precision (P, d, d), covariance (P, d, d)).

    ``Sigma``: the inverse of this precision when already known (it depends on J and tau only).
    """
    Jt = np.swapaxes(J, 1, 2)
    Lam = np.diag(lam0) + (Jt * tau[:, None, :]) @ J
    eta = lam0 * m0 + (Jt @ (nu - tau * r)[..., None])[..., 0]
    if Sigma is None:
        Sigma = _safe_inv(Lam)
    return (Sigma @ eta[..., None])[..., 0], Lam, Sigma


def _ep_site_update(laws: Sequence[tuple[int, int, Any]], T: float, vc: np.ndarray, mc: np.ndarray, tau: np.ndarray,
                    nu: np.ndarray, tau_cap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return new site parameters from the laws' tilted moments at the cavities (vc, mc) (P, F)."""
    tau_new, nu_new = tau.copy(), nu.copy()
    for a, b, law in laws:
        v_ok = np.isfinite(vc[:, a:b]) & (vc[:, a:b] > 0)
        vcs = np.where(v_ok, vc[:, a:b], 1.0)
        mcs = np.where(v_ok, mc[:, a:b], 0.0)
        mt, vt = law.tilted_moments(mcs.T, vcs.T, T)                       # laws batch on axis 0
        mt, vt = mt.T, vt.T
        t_new = 1.0 / vt - 1.0 / vcs
        n_new = mt / vt - mcs / vcs
        good = v_ok & np.isfinite(t_new) & np.isfinite(n_new) & (t_new > 0) & (t_new < tau_cap)
        tau_new[:, a:b] = np.where(good, t_new, tau[:, a:b])
        nu_new[:, a:b] = np.where(good, n_new, nu[:, a:b])
    return tau_new, nu_new


def expectation_propagation(J: np.ndarray, r: np.ndarray, laws: Sequence[tuple[int, int, Any]], T: float,
                            tau: np.ndarray, nu: np.ndarray, lam0: np.ndarray, m0: np.ndarray, iters: int,
                            damping: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parallel, damped EP for P Gaussian-prior models with sites on linear projections.

    Parameters
    ----------
    J : (P, F, d) array
        Feature Jacobians: the features are ``z = r + J theta``.
    r : (P, F) array
        Feature offsets.
    laws : list of (start, stop, law)
        Stacked laws of the features ``start:stop`` (their ``tilted_moments`` are used).
    T : float
        Temperature of the laws' kernels.
    tau, nu : (P, F) arrays
        Initial site precisions and precision-weighted means.
    lam0, m0 : (d,) arrays
        Diagonal prior precision and prior mean.
    iters : int
        Maximum parallel sweeps; an individual stops once its mean moves by < 0.1 std.
    damping : float
        Share of the new site parameters taken at each sweep.

    Returns
    -------
    mu : (P, d) array
    Lam : (P, d, d) array
        Posterior precision.
    tau, nu : (P, F) arrays
        Final sites.
    """
    mu, Lam, _, tau, nu = _ep_sweeps(J, r, laws, T, tau, nu, lam0, m0, iters, damping)
    return mu, Lam, tau, nu


def _ep_sweeps(J: np.ndarray, r: np.ndarray, laws: Sequence[tuple[int, int, Any]], T: float, tau: np.ndarray,
               nu: np.ndarray, lam0: np.ndarray, m0: np.ndarray, iters: int, damping: float,
               Sigma0: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`expectation_propagation`, also returning the posterior covariances (mu, Lam, Sigma, tau, nu).

    ``Sigma0``: the inverse of the initial sites' precision when the caller has it.
    """
    tau_cap = 1e4 * np.max(tau, axis=1, keepdims=True) + 1e-300
    tau0, nu0 = tau.copy(), nu.copy()
    tau, nu = tau.copy(), nu.copy()
    mu, Lam, Sigma = _ep_posterior(J, r, tau, nu, lam0, m0, Sigma0)
    # each sweep updates the individuals still moving only (converged ones keep their sites,
    # so their posteriors would come out unchanged: the same result as sweeping them all)
    idx = np.arange(len(mu))
    for _ in range(iters):
        Ji, Si, mu_old = J[idx], Sigma[idx], mu[idx]
        s = np.sum((Ji @ Si) * Ji, axis=-1)                                     # marginal variances
        mk = r[idx] + (Ji @ mu_old[..., None])[..., 0]
        ti, ni = tau[idx], nu[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            vc = 1.0 / (1.0 / s - ti)
            mc = vc * (mk / s - ni)
        tau_new, nu_new = _ep_site_update(laws, T, vc, mc, ti, ni, tau_cap[idx])
        tau[idx] = (1 - damping) * ti + damping * tau_new
        nu[idx] = (1 - damping) * ni + damping * nu_new
        mu[idx], Lam[idx], Sigma[idx] = _ep_posterior(Ji, r[idx], tau[idx], nu[idx], lam0, m0)
        # an individual has converged when its centre moved by < 0.1 posterior std
        sd = np.sqrt(np.maximum(np.diagonal(Sigma[idx], axis1=1, axis2=2), 1e-300))
        moving = ~np.all(np.abs(mu[idx] - mu_old) < 0.1 * sd, axis=1)
        if not np.any(moving):
            break
        bad = idx[~(np.all(np.isfinite(Sigma[idx]), axis=(1, 2)) & np.all(np.isfinite(mu[idx]), axis=1))]
        if bad.size:                         # restart those individuals from their initial sites
            tau[bad], nu[bad] = tau0[bad], nu0[bad]
            mu[bad], Lam[bad], Sigma[bad] = _ep_posterior(J[bad], r[bad], tau[bad], nu[bad], lam0, m0)
        idx = idx[moving]
    return mu, Lam, Sigma, tau, nu


class _PoseCache:
    """Closing poses (per relation batch) of recently evaluated individuals on one sample set.

    At most ``budget // per_row`` individuals (``per_row``: relation links x samples, the
    poses of one individual) and :attr:`MAX_ROWS`; the oldest are overwritten first.
    """

    MAX_ROWS = 1024

    def __init__(self, budget: int, per_row: int) -> None:
        self.cap = max(0, min(self.MAX_ROWS, int(budget // max(1, per_row))))
        self.keys: dict = {}
        self.owner: list = [None] * self.cap
        self.t: Optional[list] = None
        self.R: Optional[list] = None
        self.next = 0

    def find(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cache slots of the rows of X (-1: not cached) and the indices of the missing rows."""
        slots = np.array([self.keys.get(x.tobytes(), -1) for x in X], dtype=np.int64)
        return slots, np.flatnonzero(slots < 0)

    def gather(self, slots: np.ndarray, miss: np.ndarray, fresh: Optional[list], P: int) -> list:
        """Poses (B, P, N, ...) of all rows: cached ones from their slots, missing ones from ``fresh``."""
        if fresh is not None and miss.size == P:
            return fresh
        hit = np.flatnonzero(slots >= 0)
        assert self.t is not None and self.R is not None, "some rows are cached, so put() has stored poses"
        out = []
        for b in range(len(self.t)):
            parts: list[Optional[np.ndarray]] = []
            for arrs in (self.t, self.R):
                if arrs[b] is None:
                    parts.append(None)
                    continue
                a = np.empty(arrs[b].shape[:1] + (P,) + arrs[b].shape[2:])
                a[:, hit] = arrs[b][:, slots[hit]]
                if miss.size:
                    assert fresh is not None, "the caller computes the missing rows' poses"
                    src = fresh[b][0] if arrs is self.t else fresh[b][1]
                    a[:, miss] = np.broadcast_to(src, a[:, miss].shape)
                parts.append(a)
            out.append(tuple(parts))
        return out

    def _release(self, k: int) -> None:
        """Free slot k; its key goes only if it still points here (a duplicate row may own a newer slot)."""
        key = self.owner[k]
        if key is not None and self.keys.get(key) == k:
            del self.keys[key]
        self.owner[k] = None

    def forget(self, slots: np.ndarray) -> None:
        """Drop the rows held in ``slots`` (their slots are reused later)."""
        for k in slots:
            self._release(int(k))

    def put(self, X: np.ndarray, poses: list) -> None:
        """Store the poses of the rows of X (their population axis is 1)."""
        n = min(len(X), self.cap)
        if n == 0:
            return
        if self.t is None:
            self.t = [np.empty(t.shape[:1] + (self.cap,) + t.shape[2:]) for t, _ in poses]
            self.R = [None if R is None else np.empty(R.shape[:1] + (self.cap,) + R.shape[2:]) for _, R in poses]
        assert self.R is not None, "stored together with self.t"
        rows = np.arange(len(X) - n, len(X))
        slots = (self.next + np.arange(n)) % self.cap
        self.next = int((self.next + n) % self.cap)
        for i, k in zip(rows, slots):
            self._release(int(k))
            self.owner[k] = X[i].tobytes()
            self.keys[self.owner[k]] = int(k)
        for b, (t, R) in enumerate(poses):
            self.t[b][:, slots] = t[:, rows] if t.shape[1] > 1 else t[:, :1]
            if R is not None:
                self.R[b][:, slots] = R[:, rows] if R.shape[1] > 1 else R[:, :1]


class Objective:
    """Batched estimator of ``log G_N^T(X)`` for a compiled :class:`~.model.Model`."""

    def __init__(self, model: Model, rng: np.random.Generator, n_samples: int = 64, sampler: str = "auto",
                 defensive: float = 0.1, inflate: float = 1.2, gn_iters: int = 3, ep_iters: int = 20,
                 ep_damping: float = 0.8, fd_step: float = 0.1, ess_switch: float = 0.25,
                 budget: int = 500_000, arc_model: bool = True, jit: bool = False) -> None:
        if sampler not in ("auto", "prior", "laplace"):
            raise ValueError(f"sampler must be 'auto', 'prior' or 'laplace', got {sampler!r}")
        self.model = model
        self.rng = rng
        self.sampler = sampler
        self.mode = "laplace" if sampler == "laplace" else "prior"
        self.defensive = float(defensive)
        self.inflate = float(inflate)
        self.gn_iters = int(gn_iters)
        self.ep_iters = int(ep_iters)
        self.ep_damping = float(ep_damping)
        self.fd_step = float(fd_step)
        self.ess_switch = float(ess_switch)
        self.budget = int(budget)
        self.use_arc_model = arc_model
        self.jit = bool(jit)
        self.arc: Optional[ArcModel] = None
        self._stencil_store: Optional[dict] = None
        self._stencil_rows: dict = {}
        self.evaluations = 0
        self.draws = 0
        self.m0: np.ndarray
        self.m0, var0 = model.l_moments() if model.dl else (np.zeros(0), np.zeros(0))
        self.var0 = np.where(var0 > 0, var0, 1e-12)
        self.resample(n_samples)

    # ------------------------------------------------------------------ sample sets
    @property
    def n(self) -> int:
        """Samples per individual of the current sample set."""
        return self.N

    def resample(self, n_samples: Optional[int] = None) -> "Objective":
        """Draw a new common sample set of ``n_samples`` (default: the current N)."""
        self.N: int = int(n_samples or self.N)
        if self.N < 1:
            raise ValueError("n_samples must be >= 1")
        dl = self.model.dl
        if dl == 0:
            self.N = 1
        self.L_prior = self.model.sample_l(self.rng, self.N)[None]          # (1, N, dl)
        self._free_store: Optional[dict] = None
        self._pose_cache: Optional[_PoseCache] = None
        self._lap_cache: Optional[_PoseCache] = None
        self.n_def = int(round(self.defensive * self.N)) if self.defensive > 0 and self.N > 1 else 0
        self.n_lap = self.N - self.n_def
        self.Z = self.rng.standard_normal((self.n_lap, dl))
        self._z_log_kernel = -0.5 * np.sum(self.Z * self.Z, axis=-1)[None, :]     # (1, n_lap): the proposal's, per call
        self.L_def = self.L_prior[:, :self.n_def]
        return self

    def _prior_store(self) -> dict:
        if self._free_store is None:
            self._free_store = self.model.eval_free_frames(self.L_prior)
        return self._free_store

    def _prior_poses(self, X: np.ndarray) -> list:
        """Return the closing poses of the prior sample set at X: cached per individual, computed for new ones only.

        The GA re-evaluates every individual whenever T changes (each annealing generation,
        each initialisation round); on the common prior sample set the closing poses do not
        depend on T, so only their log kernels are recomputed (measured at 1000 contacts:
        the poses are ~90 % of a prior-mode evaluation).
        """
        m = self.model
        if self._pose_cache is None:
            self._pose_cache = _PoseCache(self.budget * 8, self.N * max(1, m.n_cycles()))
        cache = self._pose_cache
        slots, miss = cache.find(X)
        fresh = None
        if miss.size:
            fresh = m.closing_poses(m.frames(X[miss], self.L_prior, self._prior_store()))
        poses = cache.gather(slots, miss, fresh, len(X))
        if miss.size:
            assert fresh is not None, "computed above for the missing rows"
            cache.put(X[miss], fresh)
        return poses

    def _arc(self) -> Optional[ArcModel]:
        if self.arc is None and self.use_arc_model:
            self.arc = ArcModel(self.model, np.random.default_rng(self.rng.integers(2 ** 63)))
        return self.arc if (self.arc is not None and self.arc.ok) else None

    # ------------------------------------------------------------------ evaluation
    def __call__(self, X: np.ndarray, T: float = 0.0, mode: Optional[str] = None) -> LogEstimate:
        """Estimate ``log G^T_N`` at individuals X.

        Parameters
        ----------
        X : (P, dx) array
        T : float
            Temperature of the relaxed kernels (0: the exact laws).
        mode : str, optional
            ``prior``, ``laplace`` or None (the objective's current mode).

        Returns
        -------
        LogEstimate
            ``log_value``, ``log_se`` and ``ess``, each (P,), on the current sample set of
            ``n`` draws per individual.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        mode = mode or self.mode
        if self.model.dl == 0:
            mode = "none"
        P = X.shape[0]
        per_ind = max(1, self.N * max(1, self.model.n_cycles()))
        chunk = max(1, self.budget // per_ind)
        log_i = np.empty(P)
        se = np.empty(P)
        ess = np.empty(P)
        for a in range(0, P, chunk):
            Xc = X[a:a + chunk]
            lw = self._log_weights(Xc, T, mode)
            log_i[a:a + chunk], se[a:a + chunk], ess[a:a + chunk] = log_mean_exp(lw)
        self.evaluations += P
        self.draws += P * self.N
        log_value = self.model.log_prior_x(X, T) + log_i
        log_value = np.where(np.isnan(log_value), -np.inf, log_value)
        return LogEstimate(log_value, se, ess, self.N, mode)

    def _log_weights(self, X: np.ndarray, T: float, mode: str) -> np.ndarray:
        """Log importance weights (P, N) of the current sample set at X."""
        m = self.model
        if mode == "none":
            L = np.zeros((1, 1, 0))
            return np.broadcast_to(m.log_integrand(X, L, T), (X.shape[0], 1))
        if mode == "prior":
            return np.broadcast_to(m.log_terms(X, self._prior_poses(X), T), (X.shape[0], self.N))
        if T > 0 and self.REUSE_PROPOSALS:
            return self._reweighted(X, T)
        return self._laplace_fresh(X, T)[0]

    def _laplace_fresh(self, X: np.ndarray, T: float) -> tuple[np.ndarray, list, np.ndarray]:
        """Return importance weights (P, N) from new proposals at T, the closing poses and ``log p(L) - log q(L)``."""
        m = self.model
        mu, C = self.proposal(X, T)
        Lq = mu[:, None, :] + self.Z @ np.swapaxes(C, -1, -2)
        L = np.concatenate([Lq, np.broadcast_to(self.L_def, (X.shape[0],) + self.L_def.shape[1:])], axis=1)
        kw = self._frames_kw(X, L)
        poly = kw.pop("poly", None)
        poses = ([poly.relative(m, b, kw["store"], kw.get("lookup")) for b in m.batches] if poly is not None
                 else m.closing_poses(kw["store"], kw.get("lookup")))
        lp = m.log_prior_l(L)
        corr = lp - self._log_q(L, mu, C, lp)
        return m.log_terms(X, poses, T) + corr, poses, corr

    #: re-use the GA survivors' proposals across temperatures (:meth:`_reweighted`).  Off: it made
    #: the GA's selection noisier and the answers worse although each estimate stays unbiased —
    #: 100-contact sessions (``bench.coverage_sessions``), mean MAP position error 4.26 vs 3.99 mm
    #: (40 sessions, seed 7) and 4.27 vs 3.94 mm (20 sessions, seed 0), 95 % coverage 87.9 vs
    #: 89.2 % and 93.3 vs 94.2 %; it saved ~10 % of a paper calibration solve.  With it on, an
    #: estimate also depends on the proposal cache's state, and the GA's copying of a parent's
    #: value to an equal child (``GeneticAlgorithm._evaluate_kids``) is no longer exact
    REUSE_PROPOSALS = False

    #: a cached proposal is reused at a new T while its ESS there stays above this share of its ESS when built
    REUSE_ESS = 0.5

    def _reweighted(self, X: np.ndarray, T: float) -> np.ndarray:
        """Return importance weights at T > 0, re-using the proposals of individuals seen on this sample set.

        The GA re-evaluates its whole population at every new temperature.  An importance
        estimate is unbiased for any proposal, so a survivor keeps the proposal (and hence
        the samples L and their closing poses) built when it was first evaluated, and only
        its kernels are recomputed at the new T (common random numbers across temperature
        stages).  As T falls the laws narrow and an old proposal grows too wide: it is
        rebuilt once its ESS at T falls below ``REUSE_ESS`` of its ESS when built (the
        measured diagnostic), so the estimator's variance stays that of a fresh proposal's
        order.  Costs the poses of the cached individuals (:class:`_PoseCache`).
        """
        m = self.model
        if self._lap_cache is None:
            self._lap_cache = _PoseCache(self.budget * 8, self.N * max(1, m.n_cycles()))
            self._lap_extra = (np.empty((self._lap_cache.cap, self.N)), np.empty(self._lap_cache.cap))
        cache, (corr_c, ess_c) = self._lap_cache, self._lap_extra
        lw = np.empty((len(X), self.N))
        slots, miss = cache.find(X)
        hit = np.flatnonzero(slots >= 0)
        if hit.size:
            assert cache.t is not None and cache.R is not None, "rows are cached, so put() stored poses"
            poses = [(t[:, slots[hit]], None if R is None else R[:, slots[hit]]) for t, R in zip(cache.t, cache.R)]
            lw[hit] = m.log_terms(X[hit], poses, T) + corr_c[slots[hit]]
            stale = hit[log_mean_exp(lw[hit])[2] < self.REUSE_ESS * ess_c[slots[hit]]]
            cache.forget(slots[stale])
            miss = np.sort(np.concatenate([miss, stale]))
        if miss.size:
            lw[miss], poses, corr = self._laplace_fresh(X[miss], T)
            cache.put(X[miss], poses)
            n = min(len(miss), cache.cap)                 # put() stores the last n rows
            k = np.array([cache.keys[x.tobytes()] for x in X[miss[len(miss) - n:]]], dtype=np.int64)
            corr_c[k] = corr[len(miss) - n:]
            ess_c[k] = log_mean_exp(lw[miss[len(miss) - n:]])[2]
        return lw

    def _frames_kw(self, X: np.ndarray, L: np.ndarray) -> dict:
        """Frame store and lookups for per-individual free samples L (arc model when it fits)."""
        arc = self._arc()
        if arc is None:
            return {"store": self.model.frames(X, L)}
        poly = arc.evaluate(L)
        store = self.model.frames_modelled(X, L, poly)
        return {"store": store, "lookup": self.model.lookup_modelled(store, poly), "poly": poly}

    def _integrand(self, X: np.ndarray, L: np.ndarray, T: float) -> np.ndarray:
        return self.model.log_integrand(X, L, T, **self._frames_kw(X, L))

    def _log_q(self, L: np.ndarray, mu: np.ndarray, C: np.ndarray,
               log_prior: Optional[np.ndarray] = None) -> np.ndarray:
        """Log density of the defensive mixture proposal at L (P, N, dl).

        The first ``n_lap`` samples are ``mu + C z`` with the stored standard normals z,
        so only the defensive (prior) samples need a triangular solve.  ``log_prior``: the
        prior's log density at L (P, N), when the caller has it.
        """
        dl = L.shape[-1]
        logdet = np.sum(np.log(np.diagonal(C, axis1=-2, axis2=-1)), axis=-1)[:, None]
        const = -logdet - 0.5 * dl * math.log(2 * math.pi)
        lq_lap = self._z_log_kernel + const
        if self.n_def == 0:
            return lq_lap
        d = L[:, self.n_lap:] - mu[:, None, :]
        z = np.linalg.solve(C, np.swapaxes(d, -1, -2))                 # (P, dl, n_def)
        lq = np.concatenate([lq_lap, -0.5 * np.sum(z * z, axis=-2) + const], axis=1)
        f = self.n_def / self.N
        lp = self.model.log_prior_l(L) if log_prior is None else log_prior
        return np.logaddexp(math.log1p(-f) + lq, math.log(f) + lp)

    #: individuals whose stencil features are kept (per law selection), at most; the oldest half
    #: goes beyond it or beyond ``8 budget`` stored values (as the pose caches)
    STENCIL_ROWS = 4096

    def _stencil_features(self, X: np.ndarray, steps: np.ndarray, T: float) -> tuple:
        """Proposal features on the stencil around the prior mean (shared by all individuals): (P, S, F), laws.

        The features depend on X only (T picks which laws inform the proposal), and the GA
        re-evaluates its survivors at every new T (~40 % of the rows of a paper calibration):
        they are kept per individual and law selection, and computed for new rows only.
        """
        m = self.model
        if self._stencil_store is None:
            self._stencil_L = (self.m0 + steps)[None]
            self._stencil_store = m.eval_free_frames(self._stencil_L)
        sel = self._law_selection(T)
        rows = self._stencil_rows.setdefault(sel, {})
        keys = [x.tobytes() for x in X]
        miss = [i for i, k in enumerate(keys) if k not in rows]
        if not miss:
            return np.stack([rows[k] for k in keys]), rows["laws"]
        feats, laws = self._stencil_fresh(X[miss], T)
        if feats is None:
            return None, None
        rows["laws"] = laws
        feats = np.broadcast_to(feats, (len(miss),) + feats.shape[1:])
        for i, f in zip(miss, feats):
            rows[keys[i]] = f
        out = np.stack([rows[k] for k in keys])
        cap = max(1, min(self.STENCIL_ROWS, 8 * self.budget // max(1, int(np.prod(feats.shape[1:])))))
        if len(rows) > cap + 1:                                 # down to half the cap, oldest first
            for k in list(rows)[1:len(rows) - cap // 2]:        # ("laws", the first key, stays)
                del rows[k]
        return out, laws

    def _stencil_fresh(self, X: np.ndarray, T: float) -> tuple:
        """:meth:`_stencil_features` computed (the reference of the cached version)."""
        m = self.model
        store = m.frames(X, self._stencil_L, self._stencil_store)
        return m.gauss_features(X, self._stencil_L, T, store=store)

    def _law_selection(self, T: float) -> tuple:
        """Which closing laws inform the proposal at T (every relation's ``batch_gauss`` picks by ``gaussian_approx``)."""
        return tuple(law.gaussian_approx(T) is None for b in self.model.batches if not b.tree for law in b.laws)

    def _gauss(self, X: np.ndarray, L: np.ndarray, T: float) -> tuple:
        kw = self._frames_kw(X, L)
        kw.pop("poly", None)
        return self.model.gauss_features(X, L, T, **kw)

    def proposal(self, X: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-individual Gaussian proposal around the conditional law of L: (mu, chol).

        The closing features are linearised in L (forward differences at the prior mean,
        a tenth of a prior std); each feature's law is a site of expectation propagation (parallel,
        damped updates), so truncated laws such as the contact half-Gaussian are matched
        by the moments of the truncated posterior rather than by their own moments.
        The outer loop re-linearises at the new centre.

        Parameters: X (P, dx), T.  Returns: mu (P, dl) and the lower Cholesky factor
        (P, dl, dl) of the inflated proposal covariance.
        """
        P, dl = X.shape[0], self.model.dl
        lam0 = 1.0 / self.var0
        mu = np.broadcast_to(self.m0, (P, dl)).copy()
        laws = None
        Lam = np.broadcast_to(np.diag(lam0), (P, dl, dl)).copy()
        h = self.fd_step * np.sqrt(self.var0)
        # forward differences (h = a tenth of the prior std): the Jacobian error is ~h times
        # the curvature, 0.05 % here, and the stencil is half the size of a central one
        steps = np.concatenate([np.zeros((1, dl)), np.diag(h)])                    # (S, dl)
        feats, laws = self._stencil_features(X, steps, T)     # all start at the prior mean
        if feats is not None:
            feats = np.broadcast_to(feats, (P,) + feats.shape[1:])
            J = np.swapaxes((feats[:, 1:1 + dl] - feats[:, :1]) / h[None, :, None], 1, 2)  # (P, F, dl)
            phi = feats[:, 0]
            ok = np.all(np.isfinite(J), axis=(1, 2)) & np.all(np.isfinite(phi), axis=1)
            J = np.where(ok[:, None, None], J, 0.0).copy()
            phi = np.where(ok[:, None], phi, 0.0)
            tau, nu = self._initial_sites(laws, T, P, phi.shape[1])
            mu, Lam, Sigma = self._linearised_ep(X, J, phi, laws, T, tau, nu, mu, Lam)
            return self._inflated_cholesky(mu, Sigma)
        return self._inflated_cholesky(mu, _safe_inv(Lam))

    def _linearised_ep(self, X: np.ndarray, J: np.ndarray, phi: np.ndarray, laws: list, T: float, tau: np.ndarray,
                       nu: np.ndarray, mu: np.ndarray, Lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """EP on the closing features linearised at the prior mean, re-linearised at its centre: (mu, Lam, Sigma)."""
        P = len(X)
        lam0 = 1.0 / self.var0
        Sigma = np.empty_like(Lam)
        active = np.ones(P, dtype=bool)
        # while annealing (T > 0) the laws are wide and the GA only ranks individuals:
        # one linearisation and a few EP sweeps are enough; full accuracy at T = 0
        gn_iters, ep_iters = (self.gn_iters, self.ep_iters) if T <= 0 else (1, 3)
        for it in range(gn_iters):
            idx = np.flatnonzero(active)
            if it > 0:
                # chord step: keep the Jacobian, re-evaluate the features at the new
                # centre; the nonlinearity moves the offset most (the Jacobian changes
                # by O(|delta|) relative, the offset by O(|delta|^2) absolute)
                f1, _ = self._gauss(X[idx], mu[idx][:, None, :], T)
                f1 = np.broadcast_to(f1, (len(idx),) + f1.shape[1:])[:, 0]
                phi[idx] = np.where(np.isfinite(f1), f1, phi[idx])
            r = phi[idx] - (J[idx] @ mu[idx][..., None])[..., 0]              # z = r + J L
            mu_prev = mu[idx]
            # the sites' precision depends on J and tau only: a re-linearisation starts
            # from the covariance the previous one ended with
            mu[idx], Lam[idx], Sigma[idx], tau[idx], nu[idx] = self._ep(
                J[idx], r, laws, T, tau[idx], nu[idx], lam0, ep_iters, Sigma[idx] if it > 0 else None)
            if it > 0:
                # an individual stops re-linearising once its centre moves by less
                # than a tenth of its posterior std (per individual, so that a
                # population gives the same proposals as a loop over its members)
                sd = np.sqrt(np.maximum(np.diagonal(Sigma[idx], axis1=1, axis2=2), 1e-300))
                active[idx] = ~np.all(np.abs(mu[idx] - mu_prev) < 0.1 * sd, axis=1)
            if not np.any(active):
                break
        return mu, Lam, Sigma

    def _inflated_cholesky(self, mu: np.ndarray, Sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mu, chol) of the inflated proposal covariances (posterior ``Sigma``); failed ones fall back to the prior."""
        P = len(mu)
        cov = self.inflate ** 2 * Sigma
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        ok = np.all(np.isfinite(cov), axis=(1, 2)) & np.all(np.isfinite(mu), axis=1)
        cov[~ok] = np.diag(self.var0)
        mu[~ok] = self.m0
        try:
            C = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            C = np.empty_like(cov)
            for p in range(P):
                try:
                    C[p] = np.linalg.cholesky(cov[p])
                except np.linalg.LinAlgError:
                    mu[p] = self.m0
                    C[p] = np.diag(np.sqrt(self.var0))
        return mu, C

    @staticmethod
    def _initial_sites(laws: Sequence[tuple[int, int, Any]], T: float, P: int, F: int) -> tuple[np.ndarray, np.ndarray]:
        """Sites start as each law's Gaussian factor (precision tau, shift nu per feature)."""
        tau = np.zeros((P, F))
        nu = np.zeros((P, F))
        for a, b, law in laws:
            mean, sd = law.gaussian_approx(T)
            tau[:, a:b] = 1.0 / np.broadcast_to(np.asarray(sd, dtype=float), (b - a,)) ** 2
            nu[:, a:b] = np.broadcast_to(np.asarray(mean, dtype=float), (b - a,)) * tau[:, a:b]
        return tau, nu

    def _ep(self, J: np.ndarray, r: np.ndarray, laws: list[tuple[int, int, Any]], T: float, tau: np.ndarray,
            nu: np.ndarray, lam0: np.ndarray, iters: int, Sigma0: Optional[np.ndarray] = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Parallel EP on sites in the projections ``z = r + J L``; returns (mu, Lambda, Sigma, tau, nu).

        The compiled kernel (:mod:`.kernels`) when enabled and the laws allow it, else the
        numpy reference.  ``Sigma0``: the inverse of the initial sites' precision, if known.
        """
        if self.jit:
            from . import kernels
            out = kernels.ep_sweeps(J, r, laws, T, tau, nu, lam0, self.m0, iters, self.ep_damping, with_sigma=True)
            if out is not None:
                # the kernel's covariance comes from its Cholesky factor (no batched inverse
                # here; NaN where the precision is not positive definite: such an individual's
                # mean is NaN too and its proposal falls back to the prior)
                mu, Lam, tau, nu, Sigma = out
                return mu, Lam, Sigma, tau, nu
        return _ep_sweeps(J, r, laws, T, tau, nu, lam0, self.m0, iters, self.ep_damping, Sigma0)

    # ------------------------------------------------------------------ adaptation
    def prior_ess(self, x: np.ndarray, T: float = 0.0) -> float:
        """ESS of the paper's prior-sampling estimator at one individual.

        Parameters
        ----------
        x : (dx,) array
        T : float

        Returns
        -------
        float
            At most N (0 when every weight is zero, N without free variables); not counted as an evaluation.
        """
        if self.model.dl == 0:
            return float(self.N)
        est = self(np.atleast_2d(x), T, mode="prior")
        self.evaluations -= 1
        self.draws -= self.N
        return float(est.ess[0])

    def adapt(self, x_ref: np.ndarray, T: float = 0.0) -> Optional[float]:
        """In ``auto`` mode, switch to importance sampling when the prior's ESS collapses.

        Returns the prior ESS at ``x_ref`` (None once switched).  The switch is one-way: once the data have
        made the integrand narrow, it only gets narrower as T decreases and N grows.
        """
        if self.sampler != "auto" or self.mode != "prior":
            return None
        ess = self.prior_ess(x_ref, T)
        if ess < self.ess_switch * self.N:
            self.mode = "laplace"
            self._pose_cache = None        # prior-mode poses are not read again on this sample set
        return ess

    def diagnostics(self) -> dict:
        """Return the counts and the arc model's fit, for the result."""
        out = {"evaluations": int(self.evaluations), "draws": int(self.draws), "mode": self.mode,
               "samples": int(self.N)}
        if self.arc is not None:
            out["arc_model"] = self.arc.report()
        return out
