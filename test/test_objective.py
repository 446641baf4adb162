"""The Monte Carlo objective: closed-form check, 1/sqrt(N), batching, partial updates, ESS."""

import numpy as np
import pytest
from scipy import stats

from bayes_cad_ros.core.arcs import ArcModel
from bayes_cad_ros.core.distributions import Fixed, Gaussian, Uniform
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective

S1, S2 = 0.02, 0.01      # free-link and closing-law standard deviations (m)


def linear_gaussian_model():
    """world -A-> (tx = a, a ~ N(0, S1)); world -B-> (tx = x); closing A->B with tx ~ N(0, S2).

    I(x) = int N(a; 0, S1) N(x - a; 0, S2) da = N(x; 0, sqrt(S1^2 + S2^2)); p(x) = 1/2 on [-1, 1].
    """
    g = KinematicGraph()
    g.add_unknown("x", Uniform(-1, 1))
    g.add_free("a", Gaussian(0.0, S1), unit="m")
    g.attach("world", "A", Link("wa", pose={"tx": "a"}))
    g.attach("world", "B", Link("wb", pose={"tx": "x"}))
    free = Uniform(-np.pi, np.pi)
    laws = {"tx": Gaussian(0.0, S2), "ty": Fixed(0.0), "tz": Fixed(0.0), "rx": free, "ry": free, "rz": free}
    g.attach("A", "B", Link("close", laws=laws))
    return Model(g)


def exact_log_g(x):
    return np.log(0.5) + stats.norm(0, np.hypot(S1, S2)).logpdf(x)


XS = np.array([[0.0], [0.015], [-0.04]])


@pytest.mark.parametrize("mode", ["prior", "laplace"])
def test_mean_matches_closed_form_within_three_standard_errors(mode):
    model = linear_gaussian_model()
    reps, N = 200, 64
    vals = np.empty((reps, len(XS)))
    for r in range(reps):
        obj = Objective(model, np.random.default_rng(1000 + r), n_samples=N, sampler=mode)
        vals[r] = np.exp(obj(XS).log_value)
    exact = np.exp(exact_log_g(XS[:, 0]))
    mean = vals.mean(axis=0)
    se = vals.std(axis=0, ddof=1) / np.sqrt(reps)
    assert np.all(np.abs(mean - exact) < 3 * se + 1e-12 * exact), (mean, exact, se)


def test_error_shrinks_as_one_over_sqrt_n():
    model = linear_gaussian_model()
    sds = {}
    for N in (64, 1024):
        v = [np.exp(Objective(model, np.random.default_rng(s), n_samples=N, sampler="prior")(XS).log_value)
             for s in range(150)]
        sds[N] = np.std(v, axis=0, ddof=1)
    ratio = sds[64] / sds[1024]
    # 1/sqrt(N): ratio 4; the sd of an sd from 150 replicates is ~6 %, so allow 3.2 .. 5
    assert np.all((ratio > 3.2) & (ratio < 5.0)), ratio


def test_reported_standard_error_is_honest():
    model = linear_gaussian_model()
    logs, ses = [], []
    for s in range(200):
        e = Objective(model, np.random.default_rng(50 + s), n_samples=256, sampler="prior")(XS)
        logs.append(e.log_value)
        ses.append(e.log_se)
    empirical = np.std(logs, axis=0, ddof=1)
    reported = np.mean(ses, axis=0)
    np.testing.assert_allclose(reported, empirical, rtol=0.25)


def test_importance_sampling_beats_the_prior_when_the_data_are_narrow(paper_graph, truth):
    model = Model(paper_graph)
    x = truth + np.array([0.0003, 0.0012, 0.002, 0.0001, 0.0013, 0.0011])   # near the MAP
    prior = Objective(model, np.random.default_rng(0), n_samples=512, sampler="prior")(x[None])
    lap = Objective(model, np.random.default_rng(0), n_samples=512, sampler="laplace")(x[None])
    assert prior.ess[0] < 0.02 * 512          # the paper's estimator degenerates here ...
    assert lap.ess[0] > 0.10 * 512            # ... the adapted proposal does not
    assert np.isfinite(lap.log_value[0])


@pytest.mark.parametrize("mode", ["prior", "laplace"])
def test_population_batch_equals_a_loop_of_single_evaluations(paper_graph, truth, mode):
    model = Model(paper_graph)
    rng = np.random.default_rng(3)
    X = truth + rng.normal(0, [0.002, 0.002, 0.004, 0.001, 0.001, 0.001], (7, 6))
    obj = Objective(model, np.random.default_rng(11), n_samples=64, sampler=mode)
    batch = obj(X).log_value
    single = np.array([obj(x[None]).log_value[0] for x in X])
    np.testing.assert_allclose(batch, single, rtol=1e-10, atol=1e-9)
    small = Objective(model, np.random.default_rng(11), n_samples=64, sampler=mode, budget=700)
    np.testing.assert_allclose(small(X).log_value, batch, rtol=1e-10, atol=1e-9)   # chunked == unchunked


def test_x_free_arcs_are_computed_once_per_sample_set(paper_graph, truth, monkeypatch):
    model = Model(paper_graph)
    calls = []
    orig = model.eval_free_frames
    monkeypatch.setattr(model, "eval_free_frames", lambda L: calls.append(L.shape) or orig(L))
    obj = Objective(model, np.random.default_rng(0), n_samples=32, sampler="prior")
    rng = np.random.default_rng(1)
    for _ in range(5):
        obj(truth + rng.normal(0, 0.001, (20, 6)))
    assert calls == [(1, 32, 6)]                 # one arm-chain evaluation for 100 individuals
    obj.resample(64)
    obj(truth[None])
    assert calls[-1] == (1, 64, 6) and len(calls) == 2


def test_arc_polynomial_matches_exact_chains(paper_graph):
    model = Model(paper_graph)
    arc = ArcModel(model, np.random.default_rng(0))
    assert arc.ok and arc.degree == 3
    L = np.random.default_rng(1).normal(0, 0.01, (1, 300, 6)) * 1.5
    exact = model._gather(model._gather_plan(arc.frames, model.loc), model.eval_free_frames(L), len(arc.frames))
    _, t = arc.evaluate(L).get(arc.frames, False)
    assert np.max(np.abs(t - exact[..., :3, 3])) < 2e-6          # m, vs sigma_c = 5e-4 m


@pytest.mark.parametrize("n", [8, 96])          # below and above the folding threshold
def test_modelled_closing_poses_match_exact_chains(paper_graph, truth, n):
    model = Model(paper_graph)
    arc = ArcModel(model, np.random.default_rng(0))
    rng = np.random.default_rng(2)
    X = truth + rng.normal(0, 0.002, (3, 6))
    L = rng.normal(0, 0.01, (3, n, 6))
    poly = arc.evaluate(L)
    store = model.frames_modelled(X, L, poly)
    lookup = model.lookup_modelled(store, poly)
    exact_store = model.frames(X, L)
    fused = [b for b in model.batches if not b.need_R and all(f in arc.index for f in b.children)]
    assert fused
    for b in fused:
        t, _ = poly.relative(model, b, store, lookup)
        t_exact, _ = model._relative(b, exact_store)
        assert t.shape == (len(b.children), 3, n, 3)
        assert np.max(np.abs(t - t_exact)) < 2e-6                  # the arc model's fit error


@pytest.mark.parametrize("pl, n", [(3, 1), (3, 16), (1, 64), (1, 1)])
def test_grouped_and_folded_closing_poses_agree(fused_closing, pl, n):
    """The two fused paths (rotation per parent after the product, or folded into coefficients) agree."""
    poly, model, b, store = fused_closing(pl, n)
    grouped = poly._grouped(model, b, store, pl, n)
    folded = poly._folded(model, b, store, pl, n)
    assert grouped.shape == folded.shape == (len(b.children), 3, n, 3)
    np.testing.assert_allclose(grouped, folded, rtol=0, atol=1e-12)


def test_relaxed_objective_tends_to_the_exact_one():
    # same samples (prior mode, common random numbers): only the kernels depend on T
    model = linear_gaussian_model()
    obj = Objective(model, np.random.default_rng(0), n_samples=256, sampler="prior")
    v0 = obj(XS, 0.0).log_value
    gaps = [np.max(np.abs(obj(XS, T).log_value - v0)) for T in (1e-1, 1e-2, 1e-3, 1e-4)]
    assert gaps == sorted(gaps, reverse=True) and gaps[-1] < 1e-3
    np.testing.assert_allclose(v0, exact_log_g(XS[:, 0]), atol=0.2)


def test_prior_mode_pose_cache_equals_fresh_evaluation(paper_graph):
    """Cached closing poses re-weighted at another T equal a fresh evaluation (hits, misses, evictions)."""
    model = Model(paper_graph)
    rng = np.random.default_rng(5)
    obj = Objective(model, rng, n_samples=16, sampler="prior")
    lo = np.array([v.bounds[0] for v in model.x_vars])
    hi = np.array([v.bounds[1] for v in model.x_vars])
    X = rng.uniform(lo, hi, (12, model.dx))
    obj._log_weights(X, 3.0, "prior")
    obj._pose_cache.cap = 16                       # force evictions below
    obj._pose_cache.owner = obj._pose_cache.owner[:16]
    for T, Xt in ((1.0, X), (0.0, np.concatenate([X[::3], rng.uniform(lo, hi, (9, model.dx)), X[1:2]])),
                  (0.5, X[::-1])):
        got = obj._log_weights(Xt, T, "prior")
        want = model.log_integrand(Xt, obj.L_prior, T)
        np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
        np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-12, atol=1e-9)
    assert len(obj._pose_cache.keys) <= 16
    obj.resample(16)
    assert obj._pose_cache is None                 # a new sample set drops the cache


def test_laplace_reweighting_reuses_proposals_across_temperatures(paper_graph, truth):
    """At a new T > 0 a seen individual keeps its proposal (samples, poses) while its ESS holds; else a fresh one."""
    from bayes_cad_ros.core.objective import log_mean_exp
    model = Model(paper_graph)
    X = truth + np.random.default_rng(4).normal(0, [0.004, 0.004, 0.01, 0.002, 0.002, 0.002], (10, 6))
    obj = Objective(model, np.random.default_rng(11), n_samples=16, sampler="laplace")
    obj.REUSE_PROPOSALS = True                      # off by default (see Objective.REUSE_PROPOSALS)
    ref = Objective(model, np.random.default_rng(11), n_samples=16, sampler="laplace")   # the same sample set
    lw_built, poses, corr = ref._laplace_fresh(X, 3.0)
    np.testing.assert_array_equal(obj._log_weights(X, 3.0, "laplace"), lw_built)
    got = obj._log_weights(X, 1.5, "laplace")
    reused = model.log_terms(X, poses, 1.5) + corr
    keep = log_mean_exp(reused)[2] >= Objective.REUSE_ESS * log_mean_exp(lw_built)[2]
    assert keep.any()
    np.testing.assert_allclose(got[keep], reused[keep], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[~keep], ref._laplace_fresh(X[~keep], 1.5)[0], rtol=1e-12, atol=1e-12)
    # T = 0 (refinement, posterior): always fresh proposals
    np.testing.assert_array_equal(obj._log_weights(X, 0.0, "laplace"), ref._laplace_fresh(X, 0.0)[0])
    obj.resample(16)
    assert obj._lap_cache is None                  # a new sample set drops the cache


def test_reused_proposal_estimates_agree_with_fresh_ones_within_their_errors():
    """An importance estimate is unbiased for any proposal: one built at T = 1 and used at T = 0.5 agrees."""
    model = linear_gaussian_model()
    X = np.concatenate([XS, XS + 0.01])
    reuse = Objective(model, np.random.default_rng(1), n_samples=4000, sampler="laplace")
    reuse.REUSE_PROPOSALS = True
    reuse(X, 1.0)
    a = reuse(X, 0.5)
    assert reuse._lap_cache is not None and len(reuse._lap_cache.keys) == len(X)
    b = Objective(model, np.random.default_rng(2), n_samples=4000, sampler="laplace")(X, 0.5)
    z = (a.log_value - b.log_value) / np.hypot(a.log_se, b.log_se)
    assert np.all(np.abs(z) < 3.0), z


def test_by_default_every_temperature_builds_fresh_proposals(paper_graph, truth):
    """Proposal re-use is off by default (it made the GA's answers worse): T = 1.5 after T = 3 is a fresh proposal."""
    model = Model(paper_graph)
    X = truth + np.random.default_rng(4).normal(0, [0.004, 0.004, 0.01, 0.002, 0.002, 0.002], (10, 6))
    obj = Objective(model, np.random.default_rng(11), n_samples=16, sampler="laplace")
    ref = Objective(model, np.random.default_rng(11), n_samples=16, sampler="laplace")
    obj._log_weights(X, 3.0, "laplace")
    np.testing.assert_array_equal(obj._log_weights(X, 1.5, "laplace"), ref._laplace_fresh(X, 1.5)[0])
    assert obj._lap_cache is None


def test_pose_cache_keeps_the_keys_of_duplicate_rows():
    """A row put twice owns two slots; overwriting the older one must not drop the newer one's key."""
    from bayes_cad_ros.core.objective import _PoseCache
    cache = _PoseCache(budget=4, per_row=1)
    assert cache.cap == 4
    rows = np.arange(6.0)[:, None]

    def poses(X):
        return [(np.asarray(X, dtype=float)[None, :, None, :] * np.ones((1, 1, 1, 3)), None)]
    for batch in ([0, 1, 0], [2, 0], [3, 4, 0], [0, 0, 5]):
        X = rows[batch]
        cache.put(X, poses(X))
        assert all(cache.owner[k] == key for key, k in cache.keys.items())
        slots, miss = cache.find(X)
        assert miss.size == 0                      # every row just put is found ...
        assert cache.t is not None
        np.testing.assert_array_equal(cache.t[0][0, slots, 0, 0], X[:, 0])   # ... with its own poses


def test_cached_stencil_features_equal_fresh_ones(paper_graph):
    """Stencil features kept per individual equal freshly computed ones (hits, misses, evictions, both law selections)."""
    model = Model(paper_graph)
    rng = np.random.default_rng(6)
    obj = Objective(model, rng, n_samples=16, sampler="laplace")
    lo = np.array([v.bounds[0] for v in model.x_vars])
    hi = np.array([v.bounds[1] for v in model.x_vars])
    X = rng.uniform(lo, hi, (12, model.dx))
    h = obj.fd_step * np.sqrt(obj.var0)
    steps = np.concatenate([np.zeros((1, model.dl)), np.diag(h)])
    obj.STENCIL_ROWS = 8                           # force evictions below (fewer rows than one call asks for)
    for T, Xt in ((3.0, X), (1.0, np.concatenate([X[::3], rng.uniform(lo, hi, (9, model.dx)), X[1:2]])),
                  (0.0, X[::-1]), (0.5, X)):
        got, laws = obj._stencil_features(Xt, steps, T)
        want, want_laws = obj._stencil_fresh(Xt, T)
        assert got.shape == (len(Xt),) + want.shape[1:]
        np.testing.assert_array_equal(got, np.broadcast_to(want, got.shape))
        assert [(a, b) for a, b, _ in laws] == [(a, b) for a, b, _ in want_laws]
    assert all(len(rows) <= 1 + obj.STENCIL_ROWS for rows in obj._stencil_rows.values())
    assert any(len(rows) > 1 for rows in obj._stencil_rows.values())
