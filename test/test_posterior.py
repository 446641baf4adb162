"""The post-GA numerics: quantiles, refinement, quadratic mode, Laplace on a task, repair, posterior samplers."""

import numpy as np
import pytest
from scipy import stats

from bayes_cad_ros.core.genetic import SearchSpace
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import LogEstimate, Objective
from bayes_cad_ros.core.posterior import (laplace_cov_on_task, positive_definite, sample_posterior, slice_posterior,
                                          weighted_quantile)
from bayes_cad_ros.core.refine import quadratic_mode, refine
from bayes_cad_ros.core.repair import NominalRepair
from bayes_cad_ros.core.solver import SolverOptions, solve
# x ~ U(-1, 1); a ~ N(0, S1); closing tx = x - a ~ N(0, S2): p(x | data) = N(0, hypot(S1, S2))
from test_objective import S1, S2, linear_gaussian_model


class QuadraticObjective:
    """log G(x) = -0.5 (x - c)^T H (x - c) + noise of s.e. ``se`` (a stand-in for the Monte Carlo objective)."""

    def __init__(self, c, H, se, rng):
        self.c, self.H, self.se, self.rng = np.asarray(c), np.asarray(H), se, rng

    def __call__(self, X, T=0.0):
        d = np.atleast_2d(X) - self.c
        v = -0.5 * np.sum(d @ self.H * d, axis=1) + self.se * self.rng.standard_normal(len(d))
        return LogEstimate(v, np.full(len(d), self.se), np.full(len(d), 100.0), 100, "test")


def test_weighted_quantiles_match_exact_ones():
    rng = np.random.default_rng(0)
    x = rng.normal(size=20000)
    w = np.full(len(x), 1.0 / len(x))
    q = weighted_quantile(x, w, [0.025, 0.5, 0.975])
    np.testing.assert_allclose(q, np.quantile(x, [0.025, 0.5, 0.975]), atol=2e-3)
    # weights change the law: draws from N(0, 1) weighted by N(1, 1) / N(0, 1) are N(1, 1)
    w = np.exp(x - 0.5)
    w /= w.sum()
    np.testing.assert_allclose(weighted_quantile(x, w, [0.5]), [1.0], atol=0.05)
    assert weighted_quantile(np.array([3.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0]), [0.5])[0] == pytest.approx(1.0)


def test_positive_definite_floors_eigenvalues_and_symmetrises():
    A = np.array([[1.0, 2.0], [2.1, 1.0]])
    P = positive_definite(A)
    np.testing.assert_allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    B = np.diag([4.0, 1.0])
    np.testing.assert_allclose(positive_definite(B), B)


def test_quadratic_mode_pools_noisy_evaluations():
    rng = np.random.default_rng(1)
    c = np.array([0.3, -0.2, 0.1])
    H = np.array([[400.0, 50.0, 0.0], [50.0, 100.0, 0.0], [0.0, 0.0, 900.0]])
    obj = QuadraticObjective(c, H, 0.3, rng)
    cov = np.linalg.inv(H)
    X = c + 0.01 + rng.standard_normal((400, 3)) @ np.linalg.cholesky(cov).T
    mode = quadratic_mode(X, obj(X).log_value, X.mean(axis=0), cov, -np.ones(3), np.ones(3))
    # the best single evaluation is off by the winner's curse; the fit is within a tenth of a std
    assert np.all(np.abs(mode - c) < 0.1 * np.sqrt(np.diag(cov)))
    flat = quadratic_mode(X, -obj(X).log_value, X.mean(axis=0), cov, -np.ones(3), np.ones(3))
    assert flat is None                                  # a convex fit has no mode


def test_refinement_climbs_a_noisy_ridge_and_reports_its_curvature():
    rng = np.random.default_rng(2)
    c = np.array([0.05, -0.03])
    # a long narrow ridge: std 1 mm across, 30 mm along
    R = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    cov_true = R @ np.diag([0.03 ** 2, 0.001 ** 2]) @ R.T
    obj = QuadraticObjective(c, np.linalg.inv(cov_true), 0.05, rng)
    res = refine(obj, c + np.array([0.04, 0.03]), np.array([0.01, 0.01]), -np.ones(2), np.ones(2), rng,
                 iterations=15)
    assert res.log_value > -1.0 and res.iterations >= 1
    # the refined point is within a couple of std of the mode along each principal axis
    z = np.linalg.solve(np.linalg.cholesky(cov_true), res.x - c)
    assert np.all(np.abs(z) < 3.0), z
    # the curvature covariance has the ridge's shape (long axis and widths within a factor 2)
    w, V = np.linalg.eigh(res.cov)
    assert abs(abs(V[:, 1] @ R[:, 0]) - 1.0) < 0.05
    np.testing.assert_allclose(np.sqrt(w), [0.001, 0.03], rtol=1.0)


def test_laplace_covariance_of_the_linear_gaussian_model():
    model = linear_gaussian_model()
    cov = laplace_cov_on_task(model, np.array([0.01]), np.zeros((1, 1)), np.zeros((1, 0)))
    np.testing.assert_allclose(cov, [[S1 ** 2 + S2 ** 2]], rtol=1e-4)


def test_laplace_covariance_adds_the_tangent_curvature():
    model = linear_gaussian_model()
    across = S1 ** 2 + S2 ** 2
    cov = laplace_cov_on_task(model, np.array([0.0]), np.array([[across]]), np.ones((1, 1)))
    np.testing.assert_allclose(cov, [[across / 2]], rtol=1e-4)        # two equal curvatures add


def test_nominal_repair_moves_individuals_onto_the_task_manifold(repo_root):
    import os

    from bayes_cad_ros.problems import ik
    from bayes_cad_ros.scene.loader import load_scene
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "paper_two_arm_ik.yaml"))
    model = Model(scene.graph())
    repair = NominalRepair(model)
    space = SearchSpace.from_model(model)
    rng = np.random.default_rng(0)
    # random bit strings: never on the manifold, and the repair only ever lowers their cost
    X = space.decode(space.random(rng, 30))
    before = np.sum(repair.residuals(X) ** 2, axis=1)
    after = np.sum(repair.residuals(repair(X)) ** 2, axis=1)
    assert np.all(after <= before + 1e-12) and np.median(after) < 0.01 * np.median(before)
    # children of solutions (GA mutations of a few 0.01 rad) are put back onto it
    sols = ik.nominal_ik_solutions(model, "task", n=2, rng=np.random.default_rng(1))
    kids = np.clip(np.repeat(sols, 5, axis=0) + rng.normal(0, 0.02, (10, 12)), space.lo, space.hi)
    back = repair(kids)
    cost_k = np.sum(repair.residuals(kids) ** 2, axis=1)
    cost_b = np.sum(repair.residuals(back) ** 2, axis=1)
    # 8 Broyden-LM iterations: every child improves by > 20x and several land on it (1e-6 in
    # units of the laws' std); the GA's later generations finish the others
    assert np.all(cost_b <= 0.05 * cost_k) and np.sum(cost_b < 1e-6) >= 3, (cost_k, cost_b)
    assert np.all((back >= space.lo) & (back <= space.hi))
    # the tangent basis: orthonormal, 12 - 5 directions that keep the residuals to first order
    x = back[int(np.argmin(cost_b))]
    B = repair.tangent(x)
    assert B.shape == (12, 12 - 5)
    np.testing.assert_allclose(B.T @ B, np.eye(B.shape[1]), atol=1e-9)
    h = 1e-5
    r0 = repair.residuals(x[None])[0]
    J = np.stack([(repair.residuals((x + h * e)[None])[0] - r0) / h for e in np.eye(12)], axis=1)
    assert np.max(np.abs(J @ B)) < 1e-3 * np.max(np.abs(J))


@pytest.mark.parametrize("sampler", ["importance", "slice"])
def test_posterior_samplers_match_the_closed_form_posterior(sampler):
    model = linear_gaussian_model()
    obj = Objective(model, np.random.default_rng(0), n_samples=64, sampler="laplace")
    lo, hi = np.array([-1.0]), np.array([1.0])
    sd = np.hypot(S1, S2)
    rng = np.random.default_rng(3)
    if sampler == "importance":
        ps = sample_posterior(obj, np.array([0.004]), np.array([[sd ** 2]]), lo, hi, rng, n=2000, rounds=2)
    else:
        ps = slice_posterior(obj, np.array([0.004]), lo, hi, rng, chains=64, n_iter=150, burn=30)
    assert ps.ess > 100
    se = sd / np.sqrt(ps.ess)
    assert abs(ps.mean[0]) < 3 * se
    assert abs(ps.std[0] - sd) < 3 * sd / np.sqrt(2 * ps.ess) + 0.02 * sd
    np.testing.assert_allclose(ps.ci95[0], stats.norm(0, sd).ppf([0.025, 0.975]), atol=4 * se)


def test_solver_uses_the_joint_slice_sampler_when_forced_and_reports_it(paper_graph, truth):
    opts = SolverOptions(seed=0, posterior_sampler="slice", slice_chains=32, slice_iterations=40, slice_burn=20)
    res = solve(paper_graph, opts, problem="paper_calibration")
    d = res.diagnostics
    assert d["posterior_sampler"] == "elliptical slice (joint X, L)"
    assert d["slice"]["evaluations"] > 0 and len(d["slice"]["ess"]) == 6
    assert np.all((res.ci95[:, 0] <= truth) & (truth <= res.ci95[:, 1]))
    assert 2e-3 < res.std[0] < 8e-3                       # the joint-1 zero ridge is explored


def test_refinement_stops_once_its_concave_fit_promises_less_than_tol():
    """Noise-free quadratic: the first Newton step lands on the mode, the next fit predicts ~0 gain: stop."""
    rng = np.random.default_rng(3)
    c = np.array([0.02, -0.01, 0.03])
    obj = QuadraticObjective(c, np.diag([1e4, 4e4, 1e4]), 0.0, rng)
    res = refine(obj, c + 0.01, np.full(3, 0.01), -np.ones(3), np.ones(3), rng, iterations=12)
    np.testing.assert_allclose(res.x, c, atol=1e-6)
    assert res.iterations == 2, res.history              # the rule on actual gains alone needs a third


class SpikedQuadratic(QuadraticObjective):
    """A smooth peak plus one lucky evaluation: the start's value on the sample set beats every other point."""

    def __init__(self, c, H, x0):
        super().__init__(c, H, 0.0, None)
        self.x0 = np.asarray(x0)

    def __call__(self, X, T=0.0):
        X = np.atleast_2d(X)
        d = X - self.c
        v = -0.5 * np.sum(d @ self.H * d, axis=1)
        v[np.all(X == self.x0, axis=1)] = 1.0
        return LogEstimate(v, np.zeros(len(X)), np.full(len(X), 100.0), 100, "test")


def test_refinement_stops_after_two_iterations_that_find_nothing_better_than_the_centre():
    """On one sample set an iteration that beats neither the centre nor any design point is not noise: two end it."""
    rng = np.random.default_rng(4)
    c = np.array([0.02, -0.01])
    x0 = c + 0.02
    res = refine(SpikedQuadratic(c, np.diag([1e4, 1e4]), x0), x0, np.full(2, 0.01), -np.ones(2), np.ones(2), rng,
                 iterations=12)
    np.testing.assert_array_equal(res.x, x0)
    assert res.iterations == 2, res.history
    assert res.history == [1.0, 1.0, 1.0]


def test_slice_starts_are_reference_draws_at_full_scale_when_a_few_batches_find_enough():
    # a target cut by a narrow slab in x0 (8 % of reference draws feasible) and free in x1..x3:
    # short chains keep their starting spread in slowly mixing directions, so the starts must
    # spread like the reference there (before: draws at half and quarter scale, spread ~0.7)
    from bayes_cad_ros.core.posterior import _feasible_starts

    def log_density(th):
        return np.where(np.abs(th[:, 0]) <= 0.1, -0.5 * np.sum(th * th, axis=1), -np.inf)
    x0 = _feasible_starts(log_density, np.zeros(4), np.eye(4), np.zeros(4), None, np.random.default_rng(3), 48)
    assert x0.shape == (48, 4) and np.all(np.abs(x0[:, 0]) <= 0.1)
    free = x0[:, 1:].ravel()                      # 144 draws of N(0, 1): s.e. of their std ~0.06
    assert 0.85 < free.std() < 1.15


def test_many_facet_slice_posterior_has_a_regression_move_per_coordinate(monkeypatch):
    # the free variables' regression moves too (measured at 1000 contacts: without them the
    # wrist-roll zero's samples were 0.74x as wide as a long random-walk reference)
    from bayes_cad_ros.core import posterior as post

    class FakeModel:
        dx = 2

        def n_cycles(self):
            return post.MANY_FACETS

    class FakeObjective:
        model = FakeModel()

    monkeypatch.setattr(post, "ridge_moves", lambda *a, **k: [])
    S = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    moves, window, settle = post._moves_and_window(FakeObjective(), lambda th: np.zeros(len(th)), np.zeros(5), S,
                                                   np.full(2, -1.0), np.ones(2), None)
    assert window < 0 and len(moves) == 5 and settle == post.MANY_FACET_SETTLE > 0
    dirs = np.array([mv.direction for mv in moves])
    assert np.allclose(dirs, np.diag(np.sqrt(np.diag(S))))


#: the GA's best at session 2001, solver seed 2005 (d2d1d22): 11-22 mm and mrad off the truth, a
#: fixed input here, so that a change to the GA cannot move what this test examines
FAR_GA_BEST_2001 = [0.8886714503152859, -0.9145359593809486, 0.7630448052740814, 0.30540355990264817,
                    0.30159264825934035, 0.3068096680425113]


def test_joint_reference_relinearises_until_its_mean_settles():
    """From a GA best far off at 1000 contacts, the reference's mean is the posterior's, not a box corner.

    With three linearisations (the rule before) the EP mean's sizes sat on the box's upper
    edge, hundreds of reference std from the truth, and no draw from the reference was
    feasible (a degenerate posterior, measured on the solve).  Relinearised until it
    settles (9 linearisations), the mean is within a few reference std of the truth (the
    EP's size std is narrower than the posterior's: sx at 3.6 of it), the position std is
    the shared joint-1 zero's (~3.5 mm, not the box's), and it and some draws around it are
    feasible (none with three).
    """
    from bayes_cad_ros.benchmarks.common import TRUTH
    from bayes_cad_ros.core.posterior import joint_reference
    from bayes_cad_ros.core.solver import Solver
    from bayes_cad_ros.problems import calibration as cal
    contacts, _ = cal.random_session(np.random.default_rng(2001), 1000)
    solver = Solver(cal.build_graph(contacts), SolverOptions(seed=2005))
    obj, lo, hi, dx = solver.objective, solver.space.lo, solver.space.hi, solver.model.dx
    x = np.array(FAR_GA_BEST_2001)
    report: dict = {}
    m, S = joint_reference(obj, x, lo, hi, report=report)
    sd = np.sqrt(np.diag(S))[:dx]
    assert report["settled"] and report["linearisations"] > 3
    assert np.all(np.abs(m[:dx] - TRUTH) < 5.0 * sd) and np.max(sd[:2]) < 0.01
    mean_ok, n_ok = _feasible_share(obj, m, S, lo, hi)
    assert mean_ok and n_ok >= 3                   # measured: 9 of 256
    report3: dict = {}
    m3, S3 = joint_reference(obj, x, lo, hi, max_linearisations=3, report=report3)
    assert not report3["settled"] and report3["linearisations"] == 3
    assert np.allclose(m3[3:dx], hi[3:])           # the three sizes on the box's upper edge
    assert _feasible_share(obj, m3, S3, lo, hi) == (False, 0)


def _feasible_share(obj, m, S, lo, hi, n=256):
    """Whether the reference mean has a finite joint density, and how many of n draws around it do.

    At full scale about 5 % of a good reference's draws are feasible at 1000 contacts (the
    slice posterior's starts are drawn so, then moved onto the ridges).
    """
    dx = len(lo)
    th = np.vstack([m, np.random.default_rng(0).multivariate_normal(m, S, n)])
    inside = np.all((th[:, :dx] >= lo) & (th[:, :dx] <= hi), axis=1)
    ok = np.zeros(len(th), dtype=bool)
    ok[inside] = np.isfinite(obj._integrand(th[inside, :dx], th[inside, None, dx:], 0.0)[:, 0])
    return bool(ok[0]), int(ok[1:].sum())
