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


# ---------------------------------------------------------------------- joint slice sampling
def _joint_linearisation(objective, x, mu_l, h_x=1e-6):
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


def joint_reference(objective, x, lows, highs, iters=40):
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

    Returns
    -------
    m : (dx + dl,) array
    S : (dx + dl, dx + dl) array
    """
    from .objective import expectation_propagation
    model = objective.model
    x = np.asarray(x, dtype=float)
    mu_l, _ = objective.proposal(x[None], 0.0)
    mu_l = mu_l[0]
    theta0 = np.concatenate([x, mu_l])
    var_x = ((np.asarray(highs) - np.asarray(lows)) ** 2 / 12.0)
    lam0 = np.concatenate([1.0 / var_x, 1.0 / objective.var0])
    m0 = np.concatenate([x, objective.m0])
    f0, J, laws = _joint_linearisation(objective, x, mu_l)
    if f0 is None:
        return m0, np.diag(1.0 / lam0)
    r = f0 - J @ theta0
    tau, nu = objective._initial_sites(laws, 0.0, 1, len(f0))
    mu, Lam, _, _ = expectation_propagation(J[None], r[None], laws, 0.0, tau, nu, lam0, m0, iters)
    return mu[0], positive_definite(np.linalg.inv(Lam[0]))


def slice_posterior(objective, x, lows, highs, rng, chains=64, n_iter=60, burn=30, inflate=1.2):
    """Joint posterior samples of (X, L) by elliptical slice sampling; returns a :class:`PosteriorSample`.

    The target is the exact joint density ``p(X) p(L) prod_i p(O_i | X, L)`` at T = 0 (the
    class-L frames from the objective's arc model), so the X part of the chains is a
    sample of the marginal posterior without estimating ``I(X)``; the search box is a
    linear constraint handled on the ellipse's feasible arcs.  The reference is
    :func:`joint_reference`, inflated.

    Parameters
    ----------
    objective : Objective
    x : (dx,) array
        A point in the posterior's basin (the GA's best).
    lows, highs : (dx,) arrays
    rng : numpy.random.Generator
    chains, n_iter, burn : int

    Returns
    -------
    PosteriorSample
        Equally weighted X draws (``n_iter * chains``) with ``ess`` the smallest effective
        sample size over the unknowns, and ``slice`` the :class:`~.sampling.SliceChains`.
    """
    from .sampling import elliptical_slice
    model = objective.model
    dx = model.dx
    lows, highs = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)

    def log_density(th):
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

    m, S = joint_reference(objective, x, lows, highs)
    chol = np.linalg.cholesky(S) * inflate
    x0 = _feasible_starts(log_density, m, np.linalg.cholesky(S), x, objective, rng, chains)
    d = len(m)
    A = np.zeros((2 * dx, d))
    A[:dx, :dx] = np.eye(dx)
    A[dx:, :dx] = -np.eye(dx)
    b = np.concatenate([-lows, highs])
    sc = elliptical_slice(log_density, x0, m, chol, rng, n_iter=n_iter, burn=burn, A=A, b=b)
    Xs = sc.samples[:, :, :dx].reshape(-1, dx)
    ps = PosteriorSample(Xs, np.zeros(len(Xs)), 1)
    ps.ess = float(np.min(sc.ess[:dx]))
    ps.slice = sc
    ps.reference = (m, S)
    return ps


def _feasible_starts(log_density, m, chol, x, objective, rng, chains, tries=4):
    """Starting states with finite density: reference draws, else the objective's L proposal at x."""
    d = len(m)
    good = np.zeros((0, d))
    for _ in range(tries):
        cand = m + rng.standard_normal((4 * chains, d)) @ chol.T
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
