"""Laws over single parameters: densities, relaxation (paper 4.2.2), sampling, EP moments."""

import numpy as np
import pytest
from scipy import integrate, stats

from bayes_cad_ros.core import distributions as D

LAWS = [D.Gaussian(0.1, 0.3), D.Uniform(-0.2, 0.5), D.HalfGaussian(0.5e-3), D.HalfGaussian(0.2, lower=1.0)]


@pytest.mark.parametrize("law", LAWS, ids=lambda l: repr(l))
def test_log_pdf_is_normalised(law):
    lo, hi = law.search_range(12.0)
    val, _ = integrate.quad(lambda x: np.exp(law.log_pdf(np.array(x))), lo, hi, points=[law.moments()[0]], limit=200)
    assert val == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("law", LAWS, ids=lambda l: repr(l))
def test_relaxed_kernel_tends_to_the_law(law):
    lo, hi = law.search_range(3.0)
    inside = np.linspace(lo, hi, 11)[1:-1]
    for T in (1e-3, 1e-5, 1e-7):
        np.testing.assert_allclose(law.log_kernel(inside, T), law.log_pdf(inside), atol=5e-3 * (T / 1e-3) + 1e-9)
    s_lo, s_hi = law.support()
    if np.isfinite(s_lo):
        x = np.array([s_lo - 0.1 * (law.search_range()[1] - s_lo)])
        edge = np.array([s_lo])
        assert law.log_pdf(x)[0] == -np.inf
        # the tail beyond the edge, relative to the kernel at the edge
        vals = [law.log_kernel(x, T)[0] - law.log_kernel(edge, T)[0] for T in (10.0, 1.0, 0.1, 0.01)]
        assert all(np.isfinite(vals)), "relaxation must widen the support"
        assert vals == sorted(vals, reverse=True), "the tail shrinks as T decreases"


def test_gaussian_relaxation_is_sigma_one_plus_t():
    g = D.Gaussian(0.2, 0.05)
    x = np.linspace(-0.5, 0.8, 7)
    for T in (0.0, 0.5, 3.0):
        np.testing.assert_allclose(g.log_kernel(x, T), stats.norm(0.2, 0.05 * (1 + T)).logpdf(x), rtol=1e-12)


@pytest.mark.parametrize("law", LAWS, ids=lambda l: repr(l))
def test_sampling_moments(law):
    rng = np.random.default_rng(5)
    n = 40000
    x = law.sample(rng, n)
    mean, var = law.moments()
    assert abs(x.mean() - mean) < 4 * np.sqrt(var / n)
    # variance of the sample variance ~ 2 var^2 / n for near-Gaussian laws; generous for others
    assert abs(x.var() - var) < 6 * var * np.sqrt(2.0 / n)
    lo, hi = law.support()
    assert np.all((x >= lo) & (x <= hi))


def test_stacked_laws_equal_a_loop():
    laws = [D.HalfGaussian(0.5e-3), D.HalfGaussian(1e-3, lower=0.01), D.HalfGaussian(2e-3, lower=-0.02)]
    batch = D.HalfGaussian.stack(laws)
    x = np.random.default_rng(0).normal(0, 0.01, (3, 4, 5))
    for T in (0.0, 0.7):
        out = batch.log_kernel(x, T)
        for i, law in enumerate(laws):
            np.testing.assert_array_equal(out[i], law.log_kernel(x[i], T))


@pytest.mark.parametrize("T", [0.0, 0.3, 2.0])
@pytest.mark.parametrize("m,v", [(0.0, 1e-6), (-2e-3, 4e-7), (1.5e-3, 1e-6), (-8e-3, 1e-6)])
def test_half_gaussian_tilted_moments_match_a_fine_grid(T, m, v):
    # cavity N(m, v) times the relaxed kernel, moments on a 2e6-point grid (the tilted
    # mass can sit in a 0.1 mm sliver next to the edge, too narrow for adaptive quadrature)
    law = D.HalfGaussian(0.5e-3)
    x = np.linspace(m - 15e-3, m + 15e-3, 2_000_001)
    lf = stats.norm(m, np.sqrt(v)).logpdf(x) + law.log_kernel(x, T)
    w = np.exp(lf - lf.max())
    w /= w.sum()
    m1 = float(w @ x)
    var = float(w @ (x * x)) - m1 ** 2
    mt, vt = law.tilted_moments(np.array(m), np.array(v), T)
    assert float(mt) == pytest.approx(m1, abs=1e-3 * np.sqrt(var))
    assert float(vt) == pytest.approx(var, rel=1e-3)


def test_gaussian_tilted_moments_are_products_of_gaussians():
    g = D.Gaussian(1.0, 2.0)
    mt, vt = g.tilted_moments(np.array(0.0), np.array(4.0), 0.0)
    assert vt == pytest.approx(1.0 / (1 / 4 + 1 / 4))
    assert mt == pytest.approx(vt * (0 / 4 + 1.0 / 4))


def test_fixed_and_inequality_kernels():
    f = D.Fixed(0.3, scale=1e-3)
    assert f.log_kernel(np.array([0.3]), 0.0)[0] == 0.0
    assert f.log_kernel(np.array([0.31]), 0.0)[0] == -np.inf
    assert np.isfinite(f.log_kernel(np.array([0.31]), 1.0)[0])
    c = D.Inequality(scale=0.1)
    np.testing.assert_array_equal(c.log_kernel(np.array([-1.0, 0.0]), 0.0), [0.0, 0.0])
    assert c.log_kernel(np.array([0.01]), 0.0)[0] == -np.inf
    assert c.log_kernel(np.array([0.01]), 1.0)[0] == pytest.approx(-0.5 * (0.01 / 0.1) ** 2)


def test_custom_law_is_sampled_by_metropolis():
    # triangular density 2x on [0, 1]: no direct sampler given, so Metropolis (paper 4.1.2)
    law = D.Custom(lambda x: np.where((x >= 0) & (x <= 1), np.log(np.maximum(2 * x, 1e-300)), -np.inf),
                   x0=0.5, step=0.4)
    x = law.sample(np.random.default_rng(3), 20000)
    assert np.all((x >= 0) & (x <= 1))
    assert x.mean() == pytest.approx(2 / 3, abs=0.015)          # iid s.e. 0.0017; chains are correlated
    assert x.var() == pytest.approx(1 / 18, abs=0.006)
    assert stats.kstest(x[::10], lambda t: np.clip(t, 0, 1) ** 2).pvalue > 1e-3


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="sigma"):
        D.Gaussian(0, -1)
    with pytest.raises(ValueError, match="low < high"):
        D.Uniform(1, 0)
    with pytest.raises(ValueError, match="unknown distribution type"):
        D.from_spec({"type": "cauchy"})
