"""Posterior samples of the unknowns around the MAP: adaptive importance sampling.

The marginal posterior ``p(X | data)`` is known up to a constant through the Monte Carlo
estimate ``G_N(X)``.  Draws from a multivariate Student-t centred on the MAP with the
refinement's curvature covariance (inflated) are weighted by ``G_N(X) / q(X)``; the
weighted sample gives means, standard deviations, correlations and 95 % intervals, and
the proposal is refitted to it for the next round (population Monte Carlo).  Because
``G_N`` is an unbiased estimate, the self-normalised weights are consistent (the
pseudo-marginal argument); their noise only lowers the ESS, which is reported.
"""

import math

import numpy as np
from scipy.special import gammaln


def _t_logpdf(Z, df, logdet):
    """Log density of a standard multivariate t at standardised points Z (n, d)."""
    d = Z.shape[1]
    q = np.sum(Z * Z, axis=1)
    return (gammaln(0.5 * (df + d)) - gammaln(0.5 * df) - 0.5 * d * math.log(df * math.pi)
            - logdet - 0.5 * (df + d) * np.log1p(q / df))


def positive_definite(cov, rel_floor=1e-10):
    """Symmetric positive definite version of ``cov`` (eigenvalues floored)."""
    cov = 0.5 * (cov + cov.T)
    if not np.all(np.isfinite(cov)):
        cov = np.diag(np.where(np.isfinite(np.diag(cov)) & (np.diag(cov) > 0), np.diag(cov), 1.0))
    w, V = np.linalg.eigh(cov)
    top = max(float(np.max(np.abs(w))), 1e-300)
    w = np.maximum(w, top * rel_floor)
    return (V * w) @ V.T


def laplace_cov_on_task(model, x, tangent_cov, tangent_basis, h=1e-6):
    """Laplace covariance of the unknowns of a redundant (IK) task at ``x``.

    Across the task manifold the curvature is ``J_X^T S^-1 J_X``, with ``J_X`` the
    Jacobian of the task's law-constrained parameters in the unknowns and
    ``S = J_L Sigma_L J_L^T + Sigma_law`` their spread under the free variables (the arms'
    joint zeros); along it, the refinement's curvature ``tangent_cov^-1``.  Directions
    with neither (a joint spinning the part about the face normal) get no curvature and
    are bounded by the caller (the search box).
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


def weighted_quantile(x, w, q):
    """Quantiles ``q`` of samples x (n,) with normalised weights w (n,)."""
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    cw = (cw - 0.5 * w[order]) / cw[-1]
    return np.interp(q, cw, x[order])


class PosteriorSample:
    """Weighted posterior sample and its summaries."""

    def __init__(self, X, logw, rounds):
        self.X = X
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

    def resample(self, rng, n):
        """Return n equally weighted draws (systematic resampling)."""
        u = (rng.random() + np.arange(n)) / n
        idx = np.searchsorted(np.cumsum(self.w), u)
        return self.X[np.minimum(idx, len(self.w) - 1)]


def sample_posterior(objective, x_map, cov, lows, highs, rng, n=600, rounds=2, df=5.0, inflate=1.5,
                     max_rounds=5, target_ess=0.25):
    """Adaptive importance sample of the posterior of X; returns a :class:`PosteriorSample`.

    At least ``rounds`` rounds; more (up to ``max_rounds``) while the ESS of the last
    round is below ``target_ess * n`` (the first proposal, from the refinement's
    curvature, can be poor when the posterior is far from Gaussian).
    """
    d = len(x_map)
    mean = np.asarray(x_map, dtype=float)
    cov = np.asarray(cov, dtype=float) * inflate ** 2
    history = []
    X = logw = None
    all_X, all_logG = [], []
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
