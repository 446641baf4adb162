"""Posterior samples of the unknowns around the MAP: adaptive importance sampling.

The marginal posterior ``p(X | data)`` is known up to a constant through the Monte Carlo
estimate ``G_N(X)``.  Draws from a multivariate Student-t centred on the MAP with the
refinement's curvature covariance (inflated) are weighted by ``G_N(X) / q(X)``; the
weighted sample gives means, standard deviations, correlations and 95 % intervals, and
the proposal is refitted to it for the next round (population Monte Carlo).  Because
``G_N`` is an unbiased estimate, the self-normalised weights are consistent (the
pseudo-marginal argument); their noise only lowers the ESS, which is reported.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .distributions import Distribution
    from .model import Model
    from .objective import Objective
    from .sampling import DifferentialEvolutionMove, LogDensity, ShearMove, SliceChains

#: ``(start, stop, law)``: the features ``start:stop`` of a model's ``gauss_features`` and their (stacked) law
LawBlocks = Sequence[tuple[int, int, "Distribution"]]


def _t_logpdf(Z: np.ndarray, df: float, logdet: float) -> np.ndarray:
    """Log density of a standard multivariate t at standardised points Z (n, d)."""
    d = Z.shape[1]
    q = np.sum(Z * Z, axis=1)
    return (math.lgamma(0.5 * (df + d)) - math.lgamma(0.5 * df) - 0.5 * d * math.log(df * math.pi)
            - logdet - 0.5 * (df + d) * np.log1p(q / df))


def positive_definite(cov: np.ndarray, rel_floor: float = 1e-10) -> np.ndarray:
    """Symmetric positive definite version of ``cov`` (eigenvalues floored).

    Parameters
    ----------
    cov : (d, d) array
        A covariance estimate (non-finite entries: replaced by its finite positive diagonal, else 1).
    rel_floor : float
        Eigenvalues are floored at ``rel_floor`` times the largest magnitude.

    Returns
    -------
    (d, d) array
    """
    cov = 0.5 * (cov + cov.T)
    if not np.all(np.isfinite(cov)):
        cov = np.diag(np.where(np.isfinite(np.diag(cov)) & (np.diag(cov) > 0), np.diag(cov), 1.0))
    w, V = np.linalg.eigh(cov)
    top = max(float(np.max(np.abs(w))), 1e-300)
    w = np.maximum(w, top * rel_floor)
    return (V * w) @ V.T


def laplace_cov_on_task(model: Model, x: ArrayLike, tangent_cov: np.ndarray, tangent_basis: Optional[np.ndarray],
                        h: float = 1e-6) -> Optional[np.ndarray]:
    """Laplace covariance of the unknowns of a redundant (IK) task at ``x``.

    Across the task manifold the curvature is ``J_X^T S^-1 J_X``, with ``J_X`` the
    Jacobian of the task's law-constrained parameters in the unknowns and
    ``S = J_L Sigma_L J_L^T + Sigma_law`` their spread under the free variables (the arms'
    joint zeros); along it, the refinement's curvature ``tangent_cov^-1``.  Directions
    with neither (a joint spinning the part about the face normal) get no curvature and
    are bounded by the caller (the search box).

    Parameters
    ----------
    model : :class:`~.model.Model`
    x : array_like (d,)
        The unknowns (on the task manifold).
    tangent_cov : (d, d) array
        The refinement's covariance, used along ``tangent_basis``.
    tangent_basis : (d, k) array or None
        Orthonormal tangent directions of the manifold.
    h : float
        Forward-difference step in the unknowns.

    Returns
    -------
    (d, d) array or None
        None when the model has no closing laws.
    """
    x = np.asarray(x, dtype=float)
    d, dl = len(x), model.dl
    m0, var0 = model.l_moments()
    X = x[None] + np.concatenate([np.zeros((1, d)), h * np.eye(d)])
    fx, laws = model.gauss_features(X, m0[None, None, :], 0.0)
    if fx is None:
        return None
    fx = fx[:, 0, :]
    JX = (fx[1:] - fx[:1]).T / h                                      # (F, d)
    hl = 0.1 * np.sqrt(var0)
    Ls = (m0[None] + np.concatenate([np.zeros((1, dl)), np.diag(hl)]))[None]
    fl, _ = model.gauss_features(x[None], Ls, 0.0)
    JL = (fl[0, 1:] - fl[0, :1]).T / hl                                # (F, dl)
    sd = np.concatenate([np.broadcast_to(np.asarray(law.gaussian_approx(0.0)[1], dtype=float), (b - a,))
                         for a, b, law in laws])
    S = (JL * var0) @ JL.T + np.diag(sd ** 2)
    Lam = JX.T @ np.linalg.solve(S, JX)
    if tangent_basis is not None and tangent_basis.shape[1] > 0:
        B = tangent_basis
        ct = B.T @ tangent_cov @ B
        Lam = Lam + B @ np.linalg.pinv(0.5 * (ct + ct.T)) @ B.T
    w, V = np.linalg.eigh(0.5 * (Lam + Lam.T))
    w = np.maximum(w, 1e-12 * max(w.max(), 1e-300))
    return (V / w) @ V.T


def weighted_quantile(x: np.ndarray, w: np.ndarray, q: ArrayLike) -> np.ndarray:
    """Weighted quantiles (midpoint interpolation of the weighted CDF).

    Parameters
    ----------
    x : (n,) array
        Samples.
    w : (n,) array
        Their normalised weights.
    q : array_like (k,)
        Probabilities in [0, 1].

    Returns
    -------
    (k,) array
    """
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    cw = (cw - 0.5 * w[order]) / cw[-1]
    return np.interp(np.asarray(q, dtype=float), cw, x[order])


class PosteriorSample:
    """Weighted posterior sample and its summaries.

    Attributes
    ----------
    X : (n, dx) array
        Draws; ``w`` (n,) their normalised weights, ``ess`` the effective sample size.
    mean, std : (dx,) arrays
    cov, corr : (dx, dx) arrays
    ci95 : (dx, 2) array
        Weighted 2.5 % and 97.5 % quantiles.
    history : list of float
        ESS of each importance round.
    all_X, all_logG : (m, dx), (m,) arrays
        Every evaluated draw and its log objective (for the quadratic mode).
    """

    history: list[float]
    all_X: np.ndarray
    all_logG: np.ndarray
    # set by slice_posterior only
    slice: SliceChains
    reference: tuple[np.ndarray, np.ndarray]
    reference_report: dict
    ridge_acceptance: list[float]
    ensemble_acceptance: list[float]

    def __init__(self, X: np.ndarray, logw: np.ndarray, rounds: int) -> None:
        self.X = X
        self.history = []
        self.all_X = X
        self.all_logG = np.asarray(logw, dtype=float)
        w = np.exp(logw - np.max(logw))
        self.w = w / w.sum()
        self.ess = float(1.0 / np.sum(self.w ** 2))
        self.mean = self.w @ X
        d = X - self.mean
        self.cov = (self.w[:, None] * d).T @ d
        self.std = np.sqrt(np.maximum(np.diag(self.cov), 0.0))
        s = np.where(self.std > 0, self.std, 1.0)
        self.corr = self.cov / np.outer(s, s)
        self.ci95 = np.array([weighted_quantile(X[:, j], self.w, [0.025, 0.975]) for j in range(X.shape[1])])
        self.rounds = rounds

    def resample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Return n equally weighted draws (systematic resampling).

        Parameters
        ----------
        rng : numpy.random.Generator
        n : int

        Returns
        -------
        (n, dx) array
        """
        u = (rng.random() + np.arange(n)) / n
        idx = np.searchsorted(np.cumsum(self.w), u)
        return self.X[np.minimum(idx, len(self.w) - 1)]


def sample_posterior(objective: Objective, x_map: np.ndarray, cov: np.ndarray, lows: np.ndarray, highs: np.ndarray,
                     rng: np.random.Generator, n: int = 600, rounds: int = 2, df: float = 5.0, inflate: float = 1.5,
                     max_rounds: int = 5, target_ess: float = 0.25) -> PosteriorSample:
    """Adaptive importance sample of the posterior of X; returns a :class:`PosteriorSample`.

    At least ``rounds`` rounds; more (up to ``max_rounds``) while the ESS of the last round is below
    ``target_ess * n`` (the first proposal, from the refinement's curvature, can be poor when the
    posterior is far from Gaussian).  RuntimeError when every draw has zero probability.

    Parameters
    ----------
    objective : Objective, ``objective(X (n, dx), T).log_value`` (n,), holding its sample set
    x_map, cov : (dx,), (dx, dx) arrays
        Centre and covariance (times ``inflate ** 2``) of the first Student-t (``df``) proposal.
    lows, highs : (dx,) arrays
        The search box (draws outside it have weight 0); each round draws (n, dx).
    """
    d = len(x_map)
    mean = np.asarray(x_map, dtype=float)
    cov = np.asarray(cov, dtype=float) * inflate ** 2
    history: list[float] = []
    X = logw = None
    all_X: list[np.ndarray] = []
    all_logG: list[np.ndarray] = []
    ps_last, shrink = None, 0
    for r in range(max(rounds, max_rounds) + 4):
        cov = positive_definite(cov)
        Lc = np.linalg.cholesky(cov)
        logdet = float(np.sum(np.log(np.diag(Lc))))
        Z = rng.standard_normal((n, d)) / np.sqrt(rng.chisquare(df, n) / df)[:, None]
        X = mean + Z @ Lc.T
        inside = np.all((X >= lows) & (X <= highs), axis=1)
        logG = np.full(n, -np.inf)
        if np.any(inside):
            logG[inside] = objective(X[inside], 0.0).log_value
        logw = logG - _t_logpdf(Z, df, logdet)
        all_X.append(X)
        all_logG.append(logG)
        if not np.any(np.isfinite(logw)):
            if ps_last is not None or shrink >= 4:
                break
            # the proposal missed the posterior entirely: narrow it and draw again
            cov = cov * 0.04
            shrink += 1
            continue
        ps = PosteriorSample(X, logw, len(history) + 1)
        ps_last = ps
        history.append(ps.ess)
        mean = ps.mean
        cov = ps.cov * inflate ** 2
        if len(history) >= max_rounds or (len(history) >= rounds and ps.ess >= target_ess * n):
            break
    if ps_last is None:
        raise RuntimeError("posterior sampling: every draw has zero probability")
    ps = ps_last
    ps.history = history
    ps.all_X = np.concatenate(all_X)
    ps.all_logG = np.concatenate(all_logG)
    return ps


# ---------------------------------------------------------------------- joint slice sampling
def _joint_linearisation(objective: Objective, x: np.ndarray, mu_l: np.ndarray, h_x: float = 1e-6) -> tuple[Any, Any, Any]:
    """Features of the closing laws and their Jacobian in (X, L) at ``(x, mu_l)``: (f0 (F,), J (F, d), laws)."""
    model = objective.model
    dx, dl = model.dx, model.dl
    Xs = x[None] + np.concatenate([np.zeros((1, dx)), h_x * np.eye(dx)])
    fx, laws = model.gauss_features(Xs, mu_l[None, None, :], 0.0)
    if fx is None:
        return None, None, None
    fx = np.broadcast_to(fx, (dx + 1,) + fx.shape[1:])[:, 0]
    h_l = objective.fd_step * np.sqrt(objective.var0)
    Ls = (mu_l[None] + np.concatenate([np.zeros((1, dl)), np.diag(h_l)]))[None]
    fl, _ = model.gauss_features(x[None], Ls, 0.0)
    fl = fl[0]
    J = np.concatenate([(fx[1:] - fx[:1]).T / h_x, (fl[1:] - fl[:1]).T / h_l], axis=1)
    return fx[0], J, laws


#: relinearisations of :func:`joint_reference` at most (more than ``relinearise`` while its mean moves)
REFERENCE_MAX_LINEARISATIONS = 12
#: its mean has settled when the last linearisation moved it by at most this many of its std in every coordinate
REFERENCE_SETTLED = 0.5


def joint_reference(objective: Objective, x: ArrayLike, lows: ArrayLike, highs: ArrayLike, iters: int = 40,
                    relinearise: int = 3, max_linearisations: Optional[int] = None,
                    report: Optional[dict] = None) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian reference ``N(m, S)`` of the joint posterior of (X, L) near ``x``.

    Expectation propagation on the closing laws linearised in (X, L) at ``x`` and the
    conditional mode of L there, with the free variables' prior and a weak Gaussian
    stand-in for the unknowns' prior (the variance of their search box): the truncated
    laws (contacts) are matched by their tilted moments, so ``m`` lies inside the
    many-facet feasible region and ``S`` has its width.

    Parameters
    ----------
    objective : Objective
    x : (dx,) array
    lows, highs : (dx,) arrays
        The search box.
    iters : int
        EP sweeps.
    relinearise : int
        Linearisations at least, each at the previous EP mean.
    max_linearisations : int, optional
        Then more until the mean settles (see :func:`_relinearised`), this many in all at
        most (default ``REFERENCE_MAX_LINEARISATIONS``; never fewer than ``relinearise``).
    report : dict, optional
        Filled with ``linearisations`` (how many ran) and ``settled`` (False: stopped at the
        limit, by a non-finite EP mean, or with the mean clipped to the box).

    Returns
    -------
    m : (dx + dl,) array
    S : (dx + dl, dx + dl) array
    """
    x = np.asarray(x, dtype=float)
    mu_l, _ = objective.proposal(x[None], 0.0)
    var_x = ((np.asarray(highs) - np.asarray(lows)) ** 2 / 12.0)
    lam0 = np.concatenate([1.0 / var_x, 1.0 / objective.var0])
    m0 = np.concatenate([x, objective.m0])
    box = (np.asarray(lows, dtype=float), np.asarray(highs, dtype=float))
    most = REFERENCE_MAX_LINEARISATIONS if max_linearisations is None else max_linearisations
    theta0, S, laws, k, settled = _relinearised(objective, np.concatenate([x, mu_l[0]]), (lam0, m0), box, iters,
                                                relinearise, max(relinearise, most))
    if report is not None:
        report.update(linearisations=k, settled=settled)
    if S is None:
        return m0, np.diag(1.0 / lam0)
    return _inside(objective, theta0, S, laws), S


def _relinearised(objective: Objective, theta0: np.ndarray, prior: tuple[np.ndarray, np.ndarray],
                  box: tuple[np.ndarray, np.ndarray], iters: int, least: int,
                  most: int) -> tuple[np.ndarray, Optional[np.ndarray], Any, int, bool]:
    """EP on the closing laws linearised at ``theta0``, then at each new mean, until it settles.

    Settled: the last linearisation moved the mean by at most ``REFERENCE_SETTLED`` of its
    std in every coordinate, with no unknown's mean outside the box (clipped to it, a
    coordinate stuck outside would not move).  Returns ``(theta, S, laws, linearisations,
    settled)``: the last finite EP's mean (unknowns clipped to the box) and covariance,
    ``S`` None when the closing laws have no Gaussian features.
    """
    from .objective import expectation_propagation
    (lam0, m0), (lo, hi), dx = prior, box, objective.model.dx
    S, laws, k = None, None, 0
    for k in range(1, most + 1):
        # re-linearised at the new mean: the GA's best can be many posterior std away in
        # the directions the facets bound (measured: 12 std in sx at 1000 contacts)
        f0, J, laws_k = _joint_linearisation(objective, theta0[:dx], theta0[dx:])
        if f0 is None:
            return theta0, None, None, k, False
        tau, nu = objective._initial_sites(laws_k, 0.0, 1, len(f0))
        mu, Lam, _, _ = expectation_propagation(J[None], (f0 - J @ theta0)[None], laws_k, 0.0, tau, nu, lam0, m0, iters)
        if not np.all(np.isfinite(mu)):
            # the last finite linearisation's mean and covariance, together (the first: as before)
            if S is None:
                S, laws = positive_definite(np.linalg.inv(Lam[0])), laws_k
            return theta0, S, laws, k, False
        cov = np.linalg.inv(Lam[0])
        S, laws, prev = positive_definite(cov), laws_k, theta0
        theta0 = np.concatenate([np.clip(mu[0, :dx], lo, hi), mu[0, dx:]])
        step = np.abs(theta0 - prev) / np.sqrt(np.maximum(np.diag(cov), 1e-300))
        # then until the mean settles: from GA bests 11-40 mm and mrad off (1000 contacts,
        # sessions 2000 and 2001) the third linearisation's EP mean lay up to 0.8 m outside
        # the box (no feasible start, a degenerate posterior); the 7th-9th was the posterior's
        inside = np.all((mu[0, :dx] >= lo) & (mu[0, :dx] <= hi))
        if k >= least and np.max(step) <= REFERENCE_SETTLED and inside:
            return theta0, S, laws, k, True
    return theta0, S, laws, k, False


def _inside(objective: Objective, theta: np.ndarray, S: np.ndarray, laws: LawBlocks, iters: int = 8,
            sweeps: int = 200) -> np.ndarray:
    """Move ``theta`` into the feasible side of every truncated closing law (S-metric projections).

    EP with many nearly redundant facets can leave its mean slightly outside a few of
    them (measured: 3 of 1000 contacts by up to 15 um, and then no reference draw was
    feasible).  Cyclic projections on the linearised facets (Hildreth), with a margin of
    half each feature's reference std, re-linearised until the exact features agree.
    """
    model = objective.model
    dx = model.dx
    lower = np.concatenate([np.broadcast_to(_law_lower(law), (b - a,)) for a, b, law in laws])
    for _ in range(iters):
        f0, J, _ = _joint_linearisation(objective, theta[:dx], theta[dx:])
        if f0 is None:
            return theta
        sd = np.sqrt(np.maximum(np.sum((J @ S) * J, axis=1), 1e-300))
        target = lower + 0.5 * sd
        if np.all(f0 >= lower + 0.25 * sd):
            return theta
        step = np.zeros_like(theta)
        SJ = J @ S                                                        # (F, d)
        for _ in range(sweeps):
            f = f0 + J @ step
            bad = np.flatnonzero(f < target)
            if len(bad) == 0:
                break
            i = bad[np.argmin(f[bad] - target[bad])]
            step = step + SJ[i] * (target[i] - f[i]) / (sd[i] ** 2)
        theta = theta + step
    return theta


def _law_lower(law: Distribution) -> np.ndarray:
    """Hard lower edge of a law (half-Gaussian contacts), -inf for laws without one."""
    from .distributions import HalfGaussian
    return np.asarray(law.lower, dtype=float) if isinstance(law, HalfGaussian) else np.asarray(-np.inf)


#: relation links from which the slice posterior adds regression moves and adapts its bracket
MANY_FACETS = 200
#: burn-in iterations with the adapted bracket after the whole-ellipse ones, with ``MANY_FACETS`` or more
MANY_FACET_SETTLE = 30
#: differential-evolution sweeps over the chains after each slice step (0: none); see :func:`ensemble_moves`
ENSEMBLE_SWEEPS = 3
#: their scale of the chains' differences
ENSEMBLE_GAMMA = 0.25
#: their jitter's std, as a share of the reference std
ENSEMBLE_JITTER = 1e-6


def slice_posterior(objective: Objective, x: np.ndarray, lows: ArrayLike, highs: ArrayLike, rng: np.random.Generator,
                    chains: int = 64, n_iter: int = 60, burn: int = 30, inflate: float = 1.2,
                    window: Optional[float] = None, min_ess: float = 0.0, max_iter: Optional[int] = None,
                    settle: Optional[int] = None) -> PosteriorSample:
    """Joint posterior samples of (X, L) by elliptical slice sampling; returns a :class:`PosteriorSample`.

    The target is the exact joint density ``p(X) p(L) prod_i p(O_i | X, L)`` at T = 0 (the
    class-L frames from the objective's arc model), so the X part of the chains is a
    sample of the marginal posterior without estimating ``I(X)``; the search box is a
    linear constraint handled on the ellipse's feasible arcs.  The reference is
    :func:`joint_reference`, inflated; :func:`ensemble_moves` follow each slice step.

    Parameters
    ----------
    objective : Objective
    x : (dx,) array
        A point in the posterior's basin (the GA's best).
    lows, highs : (dx,) arrays
    rng : numpy.random.Generator
    chains, n_iter, burn : int
    window, min_ess, max_iter, settle
        As :func:`~.sampling.elliptical_slice`; window and settle None: see :func:`_moves_and_window`.

    Returns
    -------
    PosteriorSample
        Equally weighted X draws (``n_iter * chains``) with ``ess`` the smallest effective
        sample size over the unknowns, and ``slice`` the :class:`~.sampling.SliceChains`.
    """
    from .sampling import elliptical_slice
    model, dx = objective.model, objective.model.dx
    lows, highs = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)

    def log_density(th: np.ndarray) -> np.ndarray:
        X, L = th[:, :dx], th[:, None, dx:]
        inside = np.all((X >= lows) & (X <= highs), axis=1)
        out = np.full(len(th), -np.inf)
        if np.any(inside):
            Xi, Li = X[inside], L[inside]
            out[inside] = (model.log_prior_x(Xi, 0.0) + model.log_prior_l(Li)[:, 0]
                           + objective._integrand(Xi, Li, 0.0)[:, 0])
        objective.evaluations += int(inside.sum())
        objective.draws += int(inside.sum())
        return np.where(np.isnan(out), -np.inf, out)

    m, S = joint_reference(objective, x, lows, highs, report=(linearised := dict[str, Any]()))
    chol = np.linalg.cholesky(S) * inflate
    moves, window, settle = _moves_and_window(objective, log_density, m, S, lows, highs, window, settle)
    x0 = _feasible_starts(log_density, m, np.linalg.cholesky(S), x, objective, rng, chains, moves)
    A, b = _box_constraints(lows, highs, len(m))
    sc = elliptical_slice(log_density, x0, m, chol, rng, n_iter=n_iter, burn=burn, A=A, b=b,
                          moves=[*moves, *(ensemble := ensemble_moves(log_density, S, moves))],
                          window=window, min_ess=min_ess, max_iter=max_iter, ess_coords=np.arange(dx), settle=settle)
    Xs = sc.samples[:, :, :dx].reshape(-1, dx)
    ps = PosteriorSample(Xs, np.zeros(len(Xs)), 1)
    ps.ess = float(np.min(sc.ess[:dx]))
    ps.slice, ps.reference, ps.reference_report = sc, (m, S), linearised
    ps.ridge_acceptance, ps.ensemble_acceptance = ([mv.accepted / max(mv.proposed, 1) for mv in ms]
                                                   for ms in (moves, ensemble))
    return ps


def _moves_and_window(objective: Objective, log_density: LogDensity, m: np.ndarray, S: np.ndarray, lows: np.ndarray,
                      highs: np.ndarray, window: Optional[float],
                      settle: Optional[int] = None) -> tuple[list[ShearMove], float, int]:
    """Ridge moves, plus regression moves, an adapted bracket and a longer burn-in with ``MANY_FACETS`` links or more.

    Measured at 1000 contacts; with fewer (e.g. the 40-contact self-calibration) the
    sampler is the one they were tuned with: the whole ellipse and the ridge moves (the
    differential-evolution sweeps of :func:`ensemble_moves` are added in both regimes).
    Returns (moves, window, settle iterations).
    """
    many = objective.model.n_cycles() >= MANY_FACETS
    moves = ridge_moves(objective, log_density, m, S, lows, highs)
    if many:
        # one per coordinate, the free variables' too: with the unknowns' only, the wrist-roll
        # zero's slice samples spread 0.74x as wide as a long random-walk Metropolis reference
        # at 1000 contacts (median over 20 sessions; its error up to 3.3 reported std)
        moves += regression_moves(log_density, m, S, len(m))
    if settle is None:
        # the starts (reference draws) are narrower than the posterior in the box sizes (EP:
        # 0.78-0.95x a random-walk Metropolis reference at 1000 contacts) and the sizes mix
        # slowly: without the differential-evolution sweeps their cross-chain spread grew for
        # ~100 iterations.  With them (measured, sessions 2001/2022/2028, 3-7 solver seeds
        # each, 280 iterations): from 0.73-0.89x the reference at the start to 0.9-1.0x within
        # ~10 iterations, and level from ~40 on (the sizes' mean over windows of 10-80
        # iterations after 40: 0.91-1.10x, no trend); hence 30 after the 20 whole-ellipse
        # ones (80 before the sweeps)
        settle = MANY_FACET_SETTLE if many else 0
    return moves, (window if window is not None else (-1.0 if many else 1.0)), settle


def ensemble_moves(log_density: LogDensity, S: np.ndarray, moves: Sequence[ShearMove],
                   sweeps: Optional[int] = None) -> list[DifferentialEvolutionMove]:
    """``ENSEMBLE_SWEEPS`` differential-evolution sweeps over the chains, straightened along the curved ridges.

    The slice chains mix slowly in the box sizes, which lie along a thin facet-bounded
    ridge with the wrist zero (correlation -0.92): at 100 contacts (joint-zero std 0.03)
    their autocorrelation time was ~240 iterations, and their reported std 0.81-0.98x a
    long random-walk Metropolis reference.  The chains' differences carry that ridge's
    direction and width (measured, session 6055, 400 kept iterations: the sizes' ESS
    74-87 without, 209-472 with three sweeps of gamma 0.2-0.3, for 1.35x the evaluations).  ``gamma`` 0.25
    rather than ter Braak's ``2.38 / sqrt(2 d)`` (0.49 for d = 12; acceptance 0.02-0.07
    there on these thin targets, 0.22 at 0.25 at 1000 contacts); the jitter is tiny
    because the target is thin (a jitter of 1e-3 reference std cut the acceptance at 1000
    contacts from 0.22 to 0.06).  The ridge moves' curves (``moves`` with a curvature)
    are taken out of the differences: along the joint-1 zero's curved ridge the acceptance
    at 100 contacts (gamma 0.3, exact draws) was 0.05 with the curvature left in the
    differences and 0.19 with it taken out.

    The sweeps couple the chains, which :func:`~.sampling.effective_sample_size` treats as
    independent.  Checked: over 6-8 solver seeds per session (2001 at 1000 contacts, 6004,
    6055, 6082, 6092 at 100), the spread of the reported means implies an ESS at or above
    the reported one (box sizes: 56-813 implied vs 56-122 reported; noisy, ~±50 % each).

    Parameters
    ----------
    log_density : callable
        ``(M, d) -> (M,)`` joint log density of (X, L).
    S : (d, d) array
        Reference covariance; the jitter is ``ENSEMBLE_JITTER`` of its marginal stds.
    moves : sequence of ShearMove
        The ridge (and regression) moves; those with a curved ``curve`` are straightened.
    sweeps : int, optional
        Number of sweeps (moves returned); default ``ENSEMBLE_SWEEPS``.

    Returns
    -------
    list of DifferentialEvolutionMove
        ``sweeps`` moves, each a sweep over both halves of the chains (``gamma`` ``ENSEMBLE_GAMMA``).
    """
    from .sampling import DifferentialEvolutionMove
    one = np.ones(1)
    curved = [mv for mv in moves if np.any(mv.curve(one) + mv.curve(-one) - 2.0 * mv.curve(0 * one) != 0.0)]
    jitter = ENSEMBLE_JITTER * np.sqrt(np.diag(S))
    n = ENSEMBLE_SWEEPS if sweeps is None else sweeps
    return [DifferentialEvolutionMove(log_density, jitter, ENSEMBLE_GAMMA, curved) for _ in range(n)]


def regression_moves(log_density: LogDensity, m: np.ndarray, S: np.ndarray, dx: int,
                     step: float = 1.0) -> list[ShearMove]:
    """Metropolis moves of each of the first ``dx`` coordinates with the rest along their regression on it.

    Moving coordinate ``j`` by ``tau`` reference std and every other coordinate by its
    reference regression on ``j`` (direction ``S e_j / sqrt(S_jj)``) follows the ridges the
    reference's correlations describe; slice ellipses cross such a thin, facet-bounded ridge
    and move slowly along it (measured at 1000 contacts: the box size sx, correlated -0.92
    with the wrist zero, drifted ~0.01 std per iteration; with these moves its ESS doubled
    and its spread grew by a third).  A straight move (a shear with no curve) is symmetric,
    so the Metropolis acceptance keeps the target invariant.
    """
    from .sampling import ShearMove
    zero = np.zeros((1, len(m)))

    def flat(t: np.ndarray) -> np.ndarray:
        return np.broadcast_to(zero, (len(t), len(m)))
    return [ShearMove(log_density, m, S[:, j] / np.sqrt(S[j, j]), flat, step) for j in range(dx) if S[j, j] > 0]


def _box_constraints(lows: np.ndarray, highs: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Write the search box of the first ``len(lows)`` coordinates as ``A theta + b >= 0``: (2 dx, d), (2 dx,)."""
    dx = len(lows)
    A = np.zeros((2 * dx, d))
    A[:dx, :dx] = np.eye(dx)
    A[dx:, :dx] = -np.eye(dx)
    return A, np.concatenate([-lows, highs])


def ridge_moves(objective: Objective, log_density: LogDensity, m: np.ndarray, S: np.ndarray, lows: ArrayLike,
                highs: ArrayLike, prior_share: float = 0.25, grid: int = 7, span: float = 3.0) -> list[ShearMove]:
    """Shear moves along the free variables' prior-dominated directions (curved ridges).

    A direction of L that the data leave to its prior (EP posterior variance above
    ``prior_share`` of the prior's, in prior-whitened coordinates) is usually confounded
    with the unknowns: a joint-1 zero error is a rotation of the part about the arm base,
    so the joint posterior is a thin curved ridge along which slice ellipses move slowly.
    For each such direction the conditional mean of X is computed by EP on a grid of
    ``grid`` points over +-``span`` posterior std, fitted by a quadratic, and used as the
    curve of a :class:`~.sampling.ShearMove`.

    Returns
    -------
    list of ShearMove
    """
    from .sampling import ShearMove
    model = objective.model
    dx = model.dx
    s0 = np.sqrt(objective.var0)
    SLL = S[dx:, dx:]
    w, V = np.linalg.eigh(SLL / np.outer(s0, s0))
    moves = []
    for j in np.flatnonzero(w > prior_share):
        v_l = s0 * V[:, j]                                  # one prior std along the eigenvector
        sd = float(np.sqrt(w[j]))
        ts = sd * np.linspace(-span, span, grid)
        Xg = _conditional_x(objective, m, S, v_l, ts, lows, highs)
        if Xg is None:
            continue
        coef = np.polyfit(ts, Xg - Xg[grid // 2], 2)        # (3, dx)
        direction = np.concatenate([np.zeros(dx), v_l])

        def curve(t: np.ndarray, coef: np.ndarray = coef) -> np.ndarray:
            X = coef[0] * t[:, None] ** 2 + coef[1] * t[:, None] + coef[2]
            return np.concatenate([X, np.zeros((len(t), model.dl))], axis=1)
        moves.append(ShearMove(log_density, m, direction, curve, sd))
    return moves


def _conditional_x(objective: Objective, m: np.ndarray, S: np.ndarray, v_l: np.ndarray, ts: np.ndarray, lows: ArrayLike,
                   highs: ArrayLike, relinearise: int = 2) -> Optional[np.ndarray]:
    """EP means of X given L = m_L + t v_l for each t of ``ts``: (G, dx), or None."""
    from .objective import expectation_propagation
    model = objective.model
    dx = model.dx
    G = len(ts)
    mX, mL = m[:dx], m[dx:]
    B = S[:dx, dx:] @ np.linalg.inv(S[dx:, dx:])
    Ls = mL + ts[:, None] * v_l                                          # (G, dl)
    Xc = mX + (Ls - mL) @ B.T                                            # linear prediction
    lam0 = 12.0 / (np.asarray(highs) - np.asarray(lows)) ** 2
    h = 1e-6
    for _ in range(relinearise):
        st = (Xc[:, None, :] + np.concatenate([np.zeros((1, dx)), h * np.eye(dx)])[None]).reshape(-1, dx)
        f, laws = model.gauss_features(st, np.repeat(Ls, dx + 1, axis=0)[:, None, :], 0.0)
        if f is None:
            return None
        f = f[:, 0].reshape(G, dx + 1, -1)
        J = np.swapaxes((f[:, 1:] - f[:, :1]) / h, 1, 2)                 # (G, F, dx)
        r = f[:, 0] - (J @ Xc[..., None])[..., 0]
        tau, nu = objective._initial_sites(laws, 0.0, G, f.shape[-1])
        mu, _, _, _ = expectation_propagation(J, r, laws, 0.0, tau, nu, lam0, mX, 30)
        if not np.all(np.isfinite(mu)):
            return None
        Xc = mu
    return Xc


def _on_ridges(cand: np.ndarray, moves: Sequence[ShearMove]) -> np.ndarray:
    """Move reference draws (n, d) onto the ridge curves of ``moves`` (their curvature only)."""
    for mv in moves:
        # the reference already holds each ridge's linear part: add its curvature only
        t = (cand - mv.origin) @ mv.unit
        one = np.ones_like(t)
        slope = 0.5 * (mv.curve(one) - mv.curve(-one))
        cand = cand + mv.curve(t) - mv.curve(0 * t) - t[:, None] * slope
    return cand


#: batches of ``4 x chains`` full-scale reference draws tried for starting states before shrinking
FULL_SCALE_BATCHES = 6


def _feasible_starts(log_density: LogDensity, m: np.ndarray, chol: np.ndarray, x: np.ndarray, objective: Objective,
                     rng: np.random.Generator, chains: int, moves: Sequence[ShearMove] = (), tries: int = 4) -> np.ndarray:
    """Return starting states with finite density, spread along the ridges.

    Reference draws at full scale (up to ``FULL_SCALE_BATCHES`` batches), moved onto the
    ridge curves (:func:`ridge_moves`); then draws at a shrinking scale; else the
    objective's proposal for L at ``x``.  Short chains keep much of their starting spread
    in the directions they mix slowly: starts drawn at half scale (the first batch at
    1000 contacts is ~5 % feasible) left the slice samples 0.5-0.75x as wide as the
    posterior there.
    """
    d = len(m)
    good = np.zeros((0, d))
    # the reference mean is inside every facet (see _inside): draws around it, at full
    # scale first, then at a shrinking one
    scales = [1.0] * FULL_SCALE_BATCHES + [0.5 ** k for k in range(1, tries)]
    for scale in scales:
        cand = _on_ridges(m + scale * rng.standard_normal((4 * chains, d)) @ chol.T, moves)
        good = np.concatenate([good, cand[np.isfinite(log_density(cand))]])
        if len(good) >= chains:
            return good[:chains]
    mu, C = objective.proposal(np.asarray(x, dtype=float)[None], 0.0)
    L = mu[0] + rng.standard_normal((4 * chains, len(mu[0]))) @ C[0].T
    cand = np.concatenate([np.broadcast_to(x, (len(L), len(x))), L], axis=1)
    good = np.concatenate([good, cand[np.isfinite(log_density(cand))]])
    if len(good) == 0:
        raise RuntimeError("slice posterior: no starting state with non-zero density")
    return good[rng.integers(0, len(good), chains)] if len(good) < chains else good[:chains]
