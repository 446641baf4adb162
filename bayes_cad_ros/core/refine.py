"""Local refinement after the GA (the paper's future work, section 8).

The log posterior near its mode is a long, narrow ridge (a joint-zero error looks like a
rotation of the part about the arm base, so some combinations of unknowns are known to
0.1 mm and others to several mm), and its Monte Carlo estimate is smooth only up to the
estimator's noise.  A derivative-based method on finite differences would chase that
noise.  Instead each iteration evaluates a batch of points drawn around the current
centre with the current covariance estimate, fits a quadratic model of ``log G`` by
least squares (which averages the noise), and takes a trust-region Newton step to the
model's maximum.  The model's curvature ``-H^-1`` becomes the next design covariance,
and at the end it is the Laplace covariance handed to the posterior sampler.

All evaluations of one refinement use one sample set (common random numbers).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Optional

import numpy as np
from numpy.typing import ArrayLike

from .arcs import monomials

if TYPE_CHECKING:
    from .repair import NominalRepair

#: ``objective(X (n, d), T) -> estimate`` with ``log_value`` and ``log_se`` arrays (n,)
Objective = Callable[[np.ndarray, float], Any]
Fix = Callable[[np.ndarray], np.ndarray]

#: stop after this many successive iterations that found nothing better than the centre.  All
#: evaluations share one sample set, so such an iteration is not noise: on that set neither the
#: model's maximiser nor any design point beats the centre.  Measured on the two-arm IK (12 seeds,
#: judged on one 4096-sample set): 3 -> 2 cut the iterations per start from 6.2 to 3.9 on average,
#: 8 % fewer objective evaluations per solve, mean log posterior -12.42 vs -12.45, every MAP still
#: beats the 20 nominal IK solutions; the paper calibration never reaches this stop (its answers are
#: identical).  A third stale iteration improved seed 9 only, by less than the estimator's s.e.
STALE_STOP = 2

#: design points per quadratic term when the search runs on a task manifold (three off it in low
#: dimension): every point there costs a repair too.  Two-arm IK, 12 seeds with STALE_STOP = 2:
#: 72 instead of 108 points per iteration, mean log posterior -12.37 vs -12.42 (not worse), every
#: MAP beats the 20 nominal IK solutions with tz std <= half their median
MANIFOLD_POINTS = 2


def quadratic_mode(X: np.ndarray, logG: np.ndarray, center: np.ndarray, cov: np.ndarray, lows: np.ndarray,
                   highs: np.ndarray) -> Optional[np.ndarray]:
    """Mode of a quadratic fitted by least squares to log G at points X (n, d).

    Pooling many evaluations removes the noise that picks the maximum of single noisy
    evaluations (the winner's curse), which matters along flat directions of the
    posterior.  Coordinates are standardised by ``center`` and ``cov``.

    Parameters
    ----------
    X : (n, d) array
        Evaluated points.
    logG : (n,) array
        Their log objective (non-finite ones are left out).
    center : (d,) array
    cov : (d, d) array
        Standardisation of the coordinates.
    lows, highs : (d,) arrays
        The search box (the mode is clipped into it).

    Returns
    -------
    (d,) array or None
        None when there are too few points, the fit is not concave, or its mode is outside
        the sampled region (more than 3 standardised units from ``center``).
    """
    ok = np.isfinite(logG)
    d = X.shape[1]
    if ok.sum() < 2 * (d + 1) * (d + 2) // 2:
        return None
    Lc = np.linalg.cholesky(0.5 * (cov + cov.T) + 1e-18 * np.eye(d))
    U = np.linalg.solve(Lc, (X[ok] - center).T).T
    g, H = _fit_quadratic(U, logG[ok])
    if not np.all(np.linalg.eigvalsh(H) < 0):
        return None
    u = -np.linalg.solve(H, g)
    if np.linalg.norm(u) > 3.0:          # outside the sampled region: do not extrapolate
        return None
    return np.clip(center + Lc @ u, lows, highs)


class RefineResult:
    """Refined point, its value, and the curvature-based covariance estimate."""

    def __init__(self, x: np.ndarray, log_value: float, log_se: float, cov: np.ndarray, iterations: int,
                 evaluations: int, history: list[float]) -> None:
        self.x = x
        self.log_value = log_value
        self.log_se = log_se
        self.cov = cov
        self.iterations = iterations
        self.evaluations = evaluations
        self.history = history


def _fit_quadratic(U: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares quadratic in standardised coordinates: returns (g, H) at 0."""
    d = U.shape[1]
    Phi = monomials(U, 2)
    coef, *_ = np.linalg.lstsq(Phi, y, rcond=None)
    g = coef[1:1 + d]
    H = np.zeros((d, d))
    k = 1 + d
    for i in range(d):
        for j in range(i, d):
            if i == j:
                H[i, i] = 2.0 * coef[k]
            else:
                H[i, j] = H[j, i] = coef[k]
            k += 1
    return g, H


def refine(objective: Objective, x0: ArrayLike, scale: ArrayLike, lows: np.ndarray, highs: np.ndarray,
           rng: np.random.Generator, n_points: Optional[int] = None, iterations: int = 12, trust: float = 3.0,
           tol: float = 0.05, window: float = 30.0, repair: Optional[NominalRepair] = None) -> RefineResult:
    """Quadratic-model trust-region ascent of ``log G`` from ``x0``.

    ``scale``: initial per-parameter design standard deviations; ``lows/highs``: the
    search box (points are clipped into it).  Each iteration fits the quadratic to the
    design points within ``window`` log units of the best one (far points would make
    the fit global), steps to the model's maximum within the trust radius, and adapts
    the radius by the ratio of actual to predicted gain.  Stops after ``iterations``, or when
    two successive iterations gain (or one concave fit predicts) less than ``tol`` with a small step.  The
    ``objective`` must already hold the sample set to use.

    With ``repair`` (redundant tasks) the search runs in the tangent space of the
    nominal task manifold (``repair.tangent(x)``, 7 of the 12 joint directions for two
    arms and a face-on-face task) and every point is projected back onto the manifold:
    the quadratic then has 36 terms instead of 91 and models the objective along it.

    Parameters
    ----------
    objective : callable
        ``objective(X (n, d), T)`` with ``log_value``, ``log_se`` (n,) arrays.
    x0, scale : array_like (d,)
        Start, and initial design standard deviations.
    lows, highs : (d,) arrays
        The search box.
    rng : numpy.random.Generator
    n_points : int, optional
        Design points per iteration (default: 2 or 3 per quadratic term, at least 40).

    Returns
    -------
    RefineResult
        ``x`` (d,), ``log_value``, ``log_se``, ``cov`` (d, d), ``iterations``,
        ``evaluations``, ``history`` (best value after each iteration).
    """
    fix: Fix = repair if repair is not None else (lambda X: X)
    x = np.asarray(x0, dtype=float).copy()
    d = len(x)
    basis = repair.tangent(x) if repair is not None else np.eye(d)
    k = basis.shape[1]
    if k == 0:
        # an exactly determined task: the repaired point is the only candidate
        x = fix(x[None])[0]
        est = objective(x[None], 0.0)
        return RefineResult(x, float(est.log_value[0]), float(est.log_se[0]), np.diag(np.asarray(scale) ** 2 * 1e-6),
                            0, 1, [float(est.log_value[0])])
    n_quad = (k + 1) * (k + 2) // 2
    # three points per quadratic term in low dimension; two in high dimension and on a manifold (MANIFOLD_POINTS)
    n_points = n_points or max((MANIFOLD_POINTS if repair is not None else 3 if k <= 8 else 2) * n_quad, 40)
    su = np.sqrt(np.maximum(np.diag(basis.T @ np.diag(np.asarray(scale, dtype=float) ** 2) @ basis), 1e-24))
    est = objective(x[None], 0.0)
    st = _RefineState(x=x, fx=float(est.log_value[0]), sx=float(est.log_se[0]), basis=basis, C=np.diag(su ** 2),
                      trust=trust, cov=basis @ np.diag(su ** 2) @ basis.T)
    st.history.append(st.fx)
    it = 0
    for it in range(iterations):
        if _refine_iteration(st, objective, fix, repair, rng, lows, highs, n_points, n_quad, tol, window):
            break
    return RefineResult(st.x, st.fx, st.sx, st.cov, it + 1, st.evals, st.history)


class _RefineState:
    """Mutable state of :func:`refine` (current point, design covariance, trust radius, counters)."""

    def __init__(self, x: np.ndarray, fx: float, sx: float, basis: np.ndarray, C: np.ndarray, trust: float,
                 cov: np.ndarray) -> None:
        self.x, self.fx, self.sx, self.basis, self.C, self.trust, self.cov = x, fx, sx, basis, C, trust, cov
        self.history: list[float] = []
        self.evals = 1
        self.small = 0
        self.stale = 0


def _model_step(st: _RefineState, g: np.ndarray, H: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, bool]:
    """Trust-region step on the fitted quadratic: (step in tangent coords, predicted gain, model cov, flat)."""
    w, V = np.linalg.eigh(H)
    gv = V.T @ g
    curved = w < -0.05
    # concave directions: Newton step and curvature-based scale; flat or convex ones
    # (typically the long ridge, seen at too small a scale): move along the gradient
    # by the trust radius and widen the design so the next fit sees curvature
    step_v = np.where(curved, -gv / np.where(curved, w, -1.0), np.sign(gv) * st.trust * (np.abs(gv) > 0.2))
    cov_u = V @ np.diag(np.where(curved, -1.0 / np.where(curved, w, -1.0), 4.0)) @ V.T
    norm = np.linalg.norm(step_v)
    if norm > st.trust:
        step_v *= st.trust / norm
    predicted = float(gv @ step_v + 0.5 * np.sum(w * step_v ** 2))
    return V @ step_v, step_v, predicted, cov_u, not np.all(curved)


def _refine_iteration(st: _RefineState, objective: Objective, fix: Fix, repair: Optional[NominalRepair],
                      rng: np.random.Generator, lows: np.ndarray, highs: np.ndarray, n_points: int, n_quad: int,
                      tol: float, window: float) -> bool:
    """One design, fit and step of :func:`refine`; returns True when it should stop."""
    Lc = np.linalg.cholesky(st.C)
    Z = rng.standard_normal((n_points, st.basis.shape[1]))
    Xs = fix(np.clip(st.x + (Z @ Lc.T) @ st.basis.T, lows, highs))
    e = objective(Xs, 0.0)
    st.evals += n_points
    y = e.log_value
    top = np.max(y[np.isfinite(y)], initial=-np.inf)
    good = np.isfinite(y) & (y > min(top, st.fx) - window)
    if good.sum() < n_quad + 4:
        st.C = st.C * 0.1                                        # design too wide for the peak
        st.history.append(st.fx)
        return False
    g, H = _fit_quadratic(Z[good], y[good])
    step_u, step_v, predicted, cov_u, flat = _model_step(st, g, H)
    cand = fix(np.clip(st.x + st.basis @ (Lc @ step_u), lows, highs)[None])[0]
    ec = objective(np.stack([cand, st.x]), 0.0)
    st.evals += 2
    f_old = st.fx
    fc, fx_now = float(ec.log_value[0]), float(ec.log_value[1])
    rho = (fc - fx_now) / predicted if predicted > 1e-12 else 0.0
    if rho > 0.75 and np.linalg.norm(step_v) > 0.9 * st.trust:
        st.trust = min(st.trust * 2.0, 30.0)
    elif rho < 0.25:
        st.trust = max(st.trust * 0.5, 0.5)
    ib = int(np.argmax(np.where(good, y, -np.inf)))
    # the best sampled point competes with the model's maximiser: the model can be
    # wrong near the walls of the feasible region.  (The winner's-curse bias this
    # brings in flat directions is removed at the end, see quadratic_mode.)
    options = [(fc, cand, float(ec.log_se[0])), (fx_now, st.x, float(ec.log_se[1])),
               (float(y[ib]), Xs[ib], float(e.log_se[ib]))]
    st.fx, x, st.sx = max(options, key=lambda t: t[0])
    st.x = x.copy()
    st.small = st.small + 1 if (st.fx - f_old < tol and np.linalg.norm(step_u) < 1.0 and not flat) else 0
    # a concave fit promising < tol for a small step: within sqrt(2 tol) ~ 0.3 std of its maximum
    # in every direction (actual gains, single noisy values, need two confirmations; the fit
    # averages the design).  Paper calibration: ~1 iteration fewer of 5-10, same MAP accuracy; a
    # bound at the MC s.e. (~0.15) stopped up to 0.55 std off along the ridge (alpha 5.2 mrad)
    converged = predicted < tol and not flat and np.linalg.norm(step_u) < 1.0
    cu = Lc @ cov_u @ Lc.T
    cu = 0.5 * (cu + cu.T)
    st.cov = st.basis @ cu @ st.basis.T
    # next design: the model's covariance (allowed to change fast: with many contacts
    # the peak is 100 times narrower in some directions than in others)
    s_old = np.sqrt(np.diag(st.C))
    s_new = np.clip(np.sqrt(np.maximum(np.diag(cu), 1e-300)), 0.01 * s_old, 100.0 * s_old)
    corr = cu / np.sqrt(np.outer(np.diag(cu), np.diag(cu)))
    st.C = corr * np.outer(s_new, s_new) + 1e-18 * np.eye(len(s_new))
    if repair is not None:
        # the manifold curves: new tangent basis at x, rotated to match the old one
        new = repair.tangent(st.x)
        Uo, _, Vt = np.linalg.svd(new.T @ st.basis)
        st.basis = new @ (Uo @ Vt)
    st.history.append(st.fx)
    st.stale = st.stale + 1 if st.fx <= f_old else 0
    return bool(st.small >= 2 or st.stale >= STALE_STOP or converged)
