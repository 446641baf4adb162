"""Elliptical slice samplers against closed-form truncated Gaussians, SBC, and the ESS estimator."""

import numpy as np
import pytest
from scipy import stats

from bayes_cad_ros.core import posterior
from bayes_cad_ros.core.sampling import (
    DifferentialEvolutionMove, ShearMove, effective_sample_size, elliptical_slice, feasible_arcs)


def test_feasible_arcs_match_a_dense_grid():
    rng = np.random.default_rng(0)
    d, K, C = 3, 25, 6
    A = rng.standard_normal((K, d))
    f = rng.standard_normal((C, d))
    c = np.abs(A @ f.T).max(axis=1) * 0.3 + 0.2 - np.min(A @ f.T, axis=1) * 0.0
    c = np.maximum(c, -np.min(A @ f.T, axis=1) + 1e-3)          # the current states are feasible
    nu = rng.standard_normal((C, d))
    ends, lengths = feasible_arcs(f, nu, A, c)
    phi = np.linspace(0, 2 * np.pi, 200001)[:-1]
    for i in range(C):
        pts = f[i] * np.cos(phi)[:, None] + nu[i] * np.sin(phi)[:, None]
        ok = np.all(pts @ A.T + c >= 0, axis=1)
        assert lengths[i].sum() == pytest.approx(ok.mean() * 2 * np.pi, abs=1e-3)
        inside = np.zeros_like(ok)
        for e, length in zip(ends[i], lengths[i]):
            inside |= (phi <= e) & (phi >= e - length)
        assert np.mean(inside != ok) < 1e-4


def _truncated_target(d=3, seed=1):
    """theta = m + Q u, u_k ~ N(0, s_k^2) truncated to [a_k, inf): closed-form mean and covariance."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    s = np.array([1.0, 0.5, 2.0])[:d]
    a = np.array([0.7, -0.2, 1.5])[:d]          # lower bounds in units of the Gaussian's own scale
    m = rng.standard_normal(d)
    tn = [stats.truncnorm(a[k], np.inf, loc=0.0, scale=s[k]) for k in range(d)]
    mu_u = np.array([t.mean() for t in tn])
    cov_u = np.diag([t.var() for t in tn])
    # constraints Q^T (theta - m) / s >= a  <=>  A theta + b >= 0
    A = (Q / s).T
    b = -A @ m - a
    cov_gauss = Q @ np.diag(s ** 2) @ Q.T
    return {"mean": m + Q @ mu_u, "cov": Q @ cov_u @ Q.T, "A": A, "b": b, "m": m, "S": cov_gauss,
            "start": m + Q @ (a * s + 0.1 * s),
            "draw": lambda n, rng: m + np.stack([t.rvs(n, random_state=rng) for t in tn], axis=1) @ Q.T}


def _log_gauss(th, m, S):
    d = th - m
    return -0.5 * np.sum(d @ np.linalg.inv(S) * d, axis=1)


@pytest.mark.parametrize("linear, window", [(True, 1.0), (False, 1.0), (False, 0.15), (False, -1.0)])
def test_slice_samples_match_a_closed_form_truncated_gaussian(linear, window):
    """Linear constraints or hard zeros; the whole ellipse, a narrow fixed bracket or the adapted one."""
    tg = _truncated_target()
    C = 400                                   # independent chains: last states are ~iid draws

    def log_density(th):
        lp = _log_gauss(th, tg["m"], tg["S"])
        if not linear:                        # the truncation as a hard zero of the density only
            lp = np.where(np.all(th @ tg["A"].T + tg["b"] >= 0, axis=1), lp, -np.inf)
        return lp
    x0 = np.tile(tg["start"], (C, 1))
    # the reference is the untruncated Gaussian, whose mean lies outside the feasible region
    out = elliptical_slice(log_density, x0, tg["m"], np.linalg.cholesky(tg["S"]), np.random.default_rng(5),
                           n_iter=30, burn=30, A=tg["A"] if linear else None, b=tg["b"] if linear else None,
                           window=window)
    draws = out.samples[-1]
    n = len(draws)
    mean_se = np.sqrt(np.diag(tg["cov"]) / n)
    assert np.all(np.abs(draws.mean(axis=0) - tg["mean"]) < 3 * mean_se), (draws.mean(axis=0), tg["mean"])
    # covariance entries: s.e. of a sample covariance of iid draws, estimated from the draws
    dc = draws - draws.mean(axis=0)
    prods = dc[:, :, None] * dc[:, None, :]
    cov_se = prods.std(axis=0, ddof=1) / np.sqrt(n)
    assert np.all(np.abs(np.cov(draws.T) - tg["cov"]) < 3 * cov_se + 1e-12)
    assert np.all(np.all(out.samples @ tg["A"].T + tg["b"] >= -1e-9, axis=-1))
    assert out.stuck == 0
    if linear:
        # rejection-free: one evaluation per chain and iteration when the density is the truncated Gaussian
        assert out.evaluations == C * (1 + 60)


def _contact_like_posterior(theta, rng, n_obs=40, sigma=0.3):
    """theta ~ N(0, I); y_i = a_i.theta + |e_i|, e_i ~ N(0, sigma): the contact laws' structure.

    The observation directions cluster around the axes (the faces of a box), so the
    truncation moves the posterior well away from its Gaussian part.
    """
    d = len(theta)
    Aobs = np.eye(d)[np.arange(n_obs) % d] + 0.2 * rng.standard_normal((n_obs, d))
    y = Aobs @ theta + np.abs(rng.normal(0, sigma, n_obs))
    prec = np.eye(d) + Aobs.T @ Aobs / sigma ** 2           # Gaussian part: prior x Gaussian factors
    S = np.linalg.inv(prec)
    m = S @ (Aobs.T @ y / sigma ** 2)
    return m, S, -Aobs, y                                    # truncation: y - a.theta >= 0


def test_adapted_bracket_is_narrower_and_needs_fewer_evaluations():
    """A narrow slice (a tight Gaussian likelihood under a wide reference): fewer shrinkages with the adapted bracket."""
    d, C = 2, 200
    S_ref = np.eye(d)
    m_like, s_like = np.array([0.3, -0.2]), 0.05

    def log_density(th):
        return -0.5 * np.sum((th - m_like) ** 2, axis=1) / s_like ** 2 - 0.5 * np.sum(th ** 2, axis=1)
    x0 = np.tile(m_like, (C, 1))
    runs = [elliptical_slice(log_density, x0, np.zeros(d), np.linalg.cholesky(S_ref), np.random.default_rng(3),
                             n_iter=40, burn=20, window=w) for w in (1.0, -1.0)]
    assert runs[1].window < 0.3 and runs[0].window == 1.0
    assert runs[1].evaluations < 0.75 * runs[0].evaluations
    # the product of the two Gaussians: mean and std in closed form, within 3 s.e. of the adapted run
    prec = 1.0 / s_like ** 2 + 1.0
    mean, sd = m_like / s_like ** 2 / prec, 1.0 / np.sqrt(prec)
    draws = runs[1].samples.reshape(-1, d)
    se = sd / np.sqrt(np.min(runs[1].ess))
    assert np.all(np.abs(draws.mean(axis=0) - mean) < 3 * se)
    assert np.all(np.abs(draws.std(axis=0) - sd) < 3 * sd * np.sqrt(0.5 / np.min(runs[1].ess)) + 1e-3)


def test_sampling_goes_on_until_the_target_ess():
    d, C = 2, 8
    out = elliptical_slice(lambda th: -0.5 * np.sum(th ** 2, axis=1), np.zeros((C, d)), np.zeros(d),
                           2.0 * np.eye(d), np.random.default_rng(4), n_iter=10, burn=5, min_ess=300, max_iter=200)
    assert len(out.samples) > 10 and (np.min(out.ess) >= 300 or len(out.samples) == 200)
    short = elliptical_slice(lambda th: -0.5 * np.sum(th ** 2, axis=1), np.zeros((C, d)), np.zeros(d),
                             2.0 * np.eye(d), np.random.default_rng(4), n_iter=10, burn=5)
    assert len(short.samples) == 10


def test_regression_moves_keep_a_truncated_target():
    """Slice steps plus the straight regression moves: the closed-form truncated Gaussian's mean and covariance."""
    from bayes_cad_ros.core.posterior import regression_moves
    tg = _truncated_target()
    C = 400

    def log_density(th):
        lp = _log_gauss(th, tg["m"], tg["S"])
        return np.where(np.all(th @ tg["A"].T + tg["b"] >= 0, axis=1), lp, -np.inf)
    moves = regression_moves(log_density, tg["m"], tg["S"], 3)
    out = elliptical_slice(log_density, np.tile(tg["start"], (C, 1)), tg["m"], np.linalg.cholesky(tg["S"]),
                           np.random.default_rng(6), n_iter=30, burn=30, moves=moves, window=-1.0)
    draws = out.samples[-1]
    mean_se = np.sqrt(np.diag(tg["cov"]) / C)
    assert np.all(np.abs(draws.mean(axis=0) - tg["mean"]) < 3 * mean_se), (draws.mean(axis=0), tg["mean"])
    dc = draws - draws.mean(axis=0)
    cov_se = (dc[:, :, None] * dc[:, None, :]).std(axis=0, ddof=1) / np.sqrt(C)
    assert np.all(np.abs(np.cov(draws.T) - tg["cov"]) < 3 * cov_se + 1e-12)
    assert all(0 < mv.accepted < mv.proposed for mv in moves)


def test_simulation_based_calibration_of_the_linear_slice_sampler():
    # Talts et al. (2018): with truths drawn from the prior, the rank of each truth among
    # posterior draws is uniform if the sampler is exact.
    rng = np.random.default_rng(7)
    d, reps, draws, bins = 2, 300, 19, 5
    ranks = np.empty((reps, d), dtype=int)
    for r in range(reps):
        theta = rng.standard_normal(d)
        m, S, A, b = _contact_like_posterior(theta, rng)
        x0 = np.tile(theta, (draws, 1))                      # the truth is feasible: a valid start
        out = elliptical_slice(lambda th: _log_gauss(th, m, S), x0, m, np.linalg.cholesky(S), rng,
                               n_iter=1, burn=25, A=A, b=b)
        ranks[r] = np.sum(out.samples[-1] < theta, axis=0)
    counts = np.array([np.bincount(ranks[:, j] * bins // (draws + 1), minlength=bins) for j in range(d)])
    chi2 = ((counts - reps / bins) ** 2 / (reps / bins)).sum(axis=1)
    assert np.all(chi2 < stats.chi2(bins - 1).ppf(0.999)), counts


def test_sbc_detects_a_biased_sampler():
    # the same check on the untruncated Gaussian part (a wrong posterior) must fail
    rng = np.random.default_rng(7)
    d, reps, draws, bins = 2, 300, 19, 5
    ranks = np.empty((reps, d), dtype=int)
    for r in range(reps):
        theta = rng.standard_normal(d)
        m, S, _, _ = _contact_like_posterior(theta, rng)
        ranks[r] = np.sum(rng.multivariate_normal(m, S, draws) < theta, axis=0)
    counts = np.array([np.bincount(ranks[:, j] * bins // (draws + 1), minlength=bins) for j in range(d)])
    chi2 = ((counts - reps / bins) ** 2 / (reps / bins)).sum(axis=1)
    assert np.any(chi2 > stats.chi2(bins - 1).ppf(0.999)), counts


def test_effective_sample_size_of_ar1_chains():
    rng = np.random.default_rng(0)
    n, C, rho = 4000, 8, 0.8
    x = np.zeros((n, C, 2))
    e = rng.standard_normal((n, C, 2))
    for t in range(1, n):
        x[t] = rho * x[t - 1] + np.sqrt(1 - rho ** 2) * e[t]
    expected = n * C * (1 - rho) / (1 + rho)                 # tau = (1 + rho) / (1 - rho)
    ess = effective_sample_size(x)
    assert np.all(np.abs(ess / expected - 1) < 0.15), (ess, expected)
    iid = effective_sample_size(rng.standard_normal((n, C, 1)))
    assert 0.85 * n * C < iid[0] < 1.15 * n * C


def _thin_ridge(rho=-0.96, edge=0.5):
    """N(0, S) with correlation rho, cut at u <= edge: (S, log density, closed-form marginal stds)."""
    S = np.array([[1.0, rho], [rho, 1.0]])

    def log_density(th):
        return np.where(th[:, 0] <= edge, _log_gauss(th, np.zeros(2), S), -np.inf)
    # u is N(0, 1) truncated above at edge; v | u ~ N(rho u, 1 - rho^2)
    tn = stats.truncnorm(-np.inf, edge, loc=0.0, scale=1.0)
    return S, log_density, np.sqrt([tn.var(), rho ** 2 * tn.var() + 1.0 - rho ** 2])


def test_settle_iterations_let_tight_starts_spread_to_a_thin_bounded_target():
    """A thin ridge (correlation -0.96) cut by a hard edge, a reference 0.78x too narrow along it, one start.

    The 1000-contact posterior's box sizes in miniature: with a narrow bracket the chains
    spread slowly from their starts, so the kept draws are too narrow after the short
    burn-in alone and match the closed-form std after the settle iterations.
    """
    C = 200
    S, log_density, sd = _thin_ridge()
    D = np.diag([0.78, 1.0])
    x0 = np.tile([0.0, 0.0], (C, 1))
    runs = {settle: elliptical_slice(log_density, x0, np.zeros(2), np.linalg.cholesky(D @ S @ D),
                                     np.random.default_rng(8), n_iter=60, burn=5, window=0.1, settle=settle)
            for settle in (0, 300)}
    for settle, out in runs.items():
        draws = out.samples.reshape(-1, 2)
        tol = 3 * sd * np.sqrt(0.5 / np.min(out.ess))      # s.e. of a std from ESS draws, x3
        ok = np.abs(draws.std(axis=0) - sd) < tol
        assert np.all(ok) if settle else not np.all(ok), (settle, draws.std(axis=0) / sd, out.ess)


def _moments_within_3_se(draws, mean, cov):
    """Sample mean and covariance of (nearly) independent draws against closed-form ones, 3 s.e. each."""
    n = len(draws)
    assert np.all(np.abs(draws.mean(axis=0) - mean) < 3 * np.sqrt(np.diag(cov) / n)), (draws.mean(axis=0), mean)
    dc = draws - draws.mean(axis=0)
    cov_se = (dc[:, :, None] * dc[:, None, :]).std(axis=0, ddof=1) / np.sqrt(n)
    assert np.all(np.abs(np.cov(draws.T) - cov) < 3 * cov_se + 1e-12), (np.cov(draws.T), cov)


def test_differential_evolution_move_alone_keeps_a_truncated_target():
    """DE sweeps only, from a population twice too wide: the closed-form truncated Gaussian's mean and covariance."""
    tg = _truncated_target()
    C, rng = 400, np.random.default_rng(11)

    def log_density(th):
        lp = _log_gauss(th, tg["m"], tg["S"])
        return np.where(np.all(th @ tg["A"].T + tg["b"] >= 0, axis=1), lp, -np.inf)
    wide = tg["mean"] + 2.0 * rng.standard_normal((20 * C, 3)) @ np.linalg.cholesky(tg["cov"]).T
    x = wide[np.isfinite(log_density(wide))][:C]
    assert len(x) == C
    mv = DifferentialEvolutionMove(log_density, 1e-6 * np.ones(3))
    lp = log_density(x)
    for _ in range(150):
        x, lp, n = mv(x, lp, rng)
        assert n == C
    _moments_within_3_se(x, tg["mean"], tg["cov"])
    assert 0.1 < mv.accepted / mv.proposed < 0.9


def test_straightened_differential_evolution_keeps_a_curved_ridge():
    """x1 ~ N(0, 1), x2 | x1 ~ N(c x1^2, s^2): DE in the coordinates with the ridge's curvature taken out.

    Moments in closed form: E x2 = c, Var x2 = 2 c^2 + s^2, Cov(x1, x2) = 0.  Straightening
    (a shear, unit Jacobian) must keep the target: a wrong Jacobian or an asymmetric
    proposal would shift x2's mean or spread.
    """
    c, s, C = 1.5, 0.05, 400
    rng = np.random.default_rng(12)

    def log_density(th):
        return -0.5 * th[:, 0] ** 2 - 0.5 * ((th[:, 1] - c * th[:, 0] ** 2) / s) ** 2

    def curve(t):
        return np.stack([np.zeros_like(t), c * t ** 2], axis=1)
    ridge = ShearMove(log_density, np.zeros(2), np.array([1.0, 0.0]), curve, 1.0)
    mv = DifferentialEvolutionMove(log_density, 1e-6 * np.ones(2), straighten=[ridge])
    u = rng.standard_normal(C) * 0.5                      # half-width start on the ridge
    x = np.stack([u, c * u ** 2 + s * rng.standard_normal(C)], axis=1)
    lp = log_density(x)
    for _ in range(200):
        x, lp, _ = mv(x, lp, rng)
    _moments_within_3_se(x, np.array([0.0, c]), np.diag([1.0, 2 * c ** 2 + s ** 2]))
    # on the bent ridge the plain move hardly accepts: straightening is what makes its steps long
    plain = DifferentialEvolutionMove(log_density, 1e-6 * np.ones(2))
    plain(x, lp, rng)
    assert mv.accepted / mv.proposed > 2 * plain.accepted / plain.proposed


def test_differential_evolution_mixes_the_direction_the_reference_is_too_narrow_in():
    """A thin bounded ridge (correlation -0.96), a reference 0.3x too narrow along it, 64 chains, 30 + 60 iterations.

    The slice chains alone random-walk outwards slowly and their std misses the closed
    form (measured 0.45x, 0.61x); with the ensemble move (1.02x, 1.00x) the population's differences carry
    the ridge's width and the std matches within 3 s.e. of its ESS.
    """
    C = 64
    S, log_density, sd = _thin_ridge()
    D = np.diag([0.3, 1.0])
    chol = np.linalg.cholesky(D @ S @ D)
    x0 = 0.5 * np.random.default_rng(13).standard_normal((C, 2)) @ chol.T
    for ensemble in (False, True):
        moves = [DifferentialEvolutionMove(log_density, 1e-6 * np.ones(2))] if ensemble else []
        out = elliptical_slice(log_density, x0[log_density(x0) > -np.inf], np.zeros(2), 1.2 * chol,
                               np.random.default_rng(14), n_iter=60, burn=30, moves=moves)
        draws = out.samples.reshape(-1, 2)
        ok = np.abs(draws.std(axis=0) - sd) < 3 * sd * np.sqrt(0.5 / np.min(out.ess))
        assert np.all(ok) if ensemble else not np.any(ok), (ensemble, draws.std(axis=0) / sd, out.ess)


class _AllChainsMove(DifferentialEvolutionMove):
    """The classic mistake: every chain moved at once by differences of any two chains, itself included."""

    def __call__(self, x, lp, rng):
        C = len(x)
        j = rng.integers(0, C, C)
        k = (j + 1 + rng.integers(0, C - 1, C)) % C
        cand = x + self.gamma * (x[j] - x[k]) + rng.standard_normal(x.shape) * self.jitter
        lc = self.log_density(cand)
        ok = np.isfinite(lc) & (np.log(rng.random(C)) < lc - lp)
        return np.where(ok[:, None], cand, x), np.where(ok, lc, lp), C


class _SameHalfMove(DifferentialEvolutionMove):
    """Differences of chains of the half being moved (i itself excluded): the fault the half-split avoids."""

    def __call__(self, x, lp, rng):
        x, lp = x.copy(), lp.copy()
        perm = rng.permutation(len(x))
        for mine in (perm[:len(x) // 2], perm[len(x) // 2:]):
            j = rng.integers(0, len(mine), len(mine))
            k = rng.integers(0, len(mine) - 1, len(mine))
            k = k + (k >= j)
            noise = rng.standard_normal((len(mine), x.shape[1])) * self.jitter
            cand = x[mine] + self.gamma * (x[mine[j]] - x[mine[k]]) + noise
            lc = self.log_density(cand)
            ok = np.isfinite(lc) & (np.log(rng.random(len(mine))) < lc - lp[mine])
            x[mine[ok]], lp[mine[ok]] = cand[ok], lc[ok]
        return x, lp, len(x)


def _moments_after_sweeps(move_type, seed, replicates=1500, C=8, sweeps=3):
    """Exact draws of small populations, a few sweeps: (mean, cov) deviations in standard errors.

    A kernel that keeps the target leaves exact draws exact, whatever C; the populations are
    independent, so their per-population averages give the standard errors.  Small
    populations make an O(1/C) fault (a chain's own state in its proposal) visible.
    """
    tg = _truncated_target()
    rng = np.random.default_rng(seed)

    def log_density(th):
        lp = _log_gauss(th, tg["m"], tg["S"])
        return np.where(np.all(th @ tg["A"].T + tg["b"] >= 0, axis=1), lp, -np.inf)
    mv = move_type(log_density, 1e-3 * np.ones(3), gamma=0.8)
    first, second = [], []
    for _ in range(replicates):
        x = tg["draw"](C, rng)
        lp = log_density(x)
        for _ in range(sweeps):
            x, lp, _ = mv(x, lp, rng)
        dx = x - tg["mean"]
        first.append(dx.mean(axis=0))
        second.append((dx[:, :, None] * dx[:, None, :]).mean(axis=0))
    first, second = np.array(first), np.array(second)
    z_mean = first.mean(axis=0) / (first.std(axis=0, ddof=1) / np.sqrt(replicates))
    z_cov = (second.mean(axis=0) - tg["cov"]) / (second.std(axis=0, ddof=1) / np.sqrt(replicates))
    return z_mean, z_cov, mv.accepted / max(mv.proposed, 1)


def test_differential_evolution_keeps_exact_draws_of_small_populations_exact():
    """Populations of 8 exact draws, 3 sweeps: mean and covariance within 3.5 s.e. (12 statistics at once).

    The same statistics flag the same-half variant and the all-chains one (a chain's own
    state among the differences, every chain moved at once; measured max |z| 17-18 and
    8-10 over seeds 21-23, vs 1.5-2.0 for the move), so the check has the power to see such faults.
    """
    z_mean, z_cov, acc = _moments_after_sweeps(DifferentialEvolutionMove, 21)
    assert np.all(np.abs(z_mean) < 3.5) and np.all(np.abs(z_cov) < 3.5), (z_mean, z_cov)
    assert 0.1 < acc < 0.9
    for wrong in (_SameHalfMove, _AllChainsMove):
        z_mean, z_cov, _ = _moments_after_sweeps(wrong, 21)
        assert max(np.max(np.abs(z_mean)), np.max(np.abs(z_cov))) > 5.0, (wrong.__name__, z_mean, z_cov)


def test_bend_removes_constant_and_linear_terms_and_is_undone_exactly():
    """A ridge curve g(t) = a + b t + c t^2 (in x2, x3; the direction is x1): u straightens it, u^-1 undoes u."""
    a, b, c = np.array([0.0, 0.3, -0.2]), np.array([0.0, 0.5, 1.0]), np.array([0.0, -1.2, 0.7])

    def curve(t):
        return a + b * t[:, None] + c * t[:, None] ** 2
    ridge = ShearMove(lambda th: np.zeros(len(th)), np.array([0.4, 0.0, 0.0]), np.array([2.0, 0.0, 0.0]), curve, 1.0)
    mv = DifferentialEvolutionMove(lambda th: np.zeros(len(th)), np.zeros(3), straighten=[ridge])
    rng = np.random.default_rng(5)
    x = rng.standard_normal((50, 3))
    np.testing.assert_allclose(mv._bend(mv._bend(x, -1.0), 1.0), x, atol=1e-12)
    # points on the curved ridge map onto a straight line (the curvature alone is taken out)
    t = np.linspace(-2.0, 2.0, 9)
    on_ridge = ridge.origin + t[:, None] * ridge.direction + curve(t)
    u = mv._bend(on_ridge, -1.0)
    np.testing.assert_allclose(np.diff(u, 2, axis=0), 0.0, atol=1e-12)
    assert np.max(np.abs(np.diff(on_ridge, 2, axis=0))) > 0.1


def test_ensemble_moves_straighten_the_curved_moves_only_and_refuse_a_non_orthogonal_curve():
    d = 4
    S = np.diag([4.0, 1.0, 0.25, 9.0])

    def flat(t):
        return np.zeros((len(t), d))

    def bent(t):
        return np.stack([0.5 * t ** 2, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)], axis=1)

    def zero(th):
        return np.zeros(len(th))
    straight = ShearMove(zero, np.zeros(d), np.eye(d)[1], flat, 1.0)
    curved = ShearMove(zero, np.zeros(d), np.eye(d)[3], bent, 1.0)
    out = posterior.ensemble_moves(zero, S, [straight, curved])
    assert len(out) == posterior.ENSEMBLE_SWEEPS
    for mv in out:
        assert mv.gamma == posterior.ENSEMBLE_GAMMA and mv.straighten == [curved]
        np.testing.assert_allclose(mv.jitter, posterior.ENSEMBLE_JITTER * np.sqrt(np.diag(S)))
    assert len(posterior.ensemble_moves(zero, S, [straight], sweeps=1)) == 1
    along = ShearMove(zero, np.zeros(d), np.eye(d)[0], bent, 1.0)     # its curve moves its own direction
    with pytest.raises(ValueError, match="not orthogonal"):
        DifferentialEvolutionMove(zero, np.zeros(d), straighten=[along])
