"""Compiled kernels against their numpy reference versions."""

import numpy as np
import pytest

from bayes_cad_ros.core import kernels
from bayes_cad_ros.core.distributions import Gaussian, HalfGaussian
from bayes_cad_ros.core.model import Model, _compose_rz
from bayes_cad_ros.core.objective import Objective, expectation_propagation

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba not installed or BAYES_CAD_JIT=0")


@pytest.mark.parametrize("T", [0.0, 0.7, 5.0])
def test_compiled_ep_equals_the_numpy_reference(T):
    rng = np.random.default_rng(0)
    P, F, d = 40, 12, 6
    J = rng.standard_normal((P, F, d)) * 0.5
    r = rng.standard_normal((P, F)) * 1e-3
    laws = [(0, 8, HalfGaussian.stack([HalfGaussian(5e-4 * (1 + k)) for k in range(8)])),
            (8, 12, Gaussian.stack([Gaussian(1e-4 * k, 1e-3) for k in range(4)]))]
    tau = np.full((P, F), 1 / 5e-4 ** 2)
    nu = np.zeros((P, F))
    lam0, m0 = np.full(d, 1e4), rng.normal(0, 1e-3, d)
    ref = expectation_propagation(J, r, laws, T, tau.copy(), nu.copy(), lam0, m0, 20)
    fast = kernels.ep_sweeps(J, r, laws, T, tau.copy(), nu.copy(), lam0, m0, 20)
    for a, b in zip(ref, fast):
        # the same sweeps in another floating-point order (Cholesky vs inverse): agreement to
        # round-off amplified by the sweeps, far below the sites' own scale
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-8 * np.max(np.abs(a)))


@pytest.mark.parametrize("T", [0.0, 2.0])
def test_compiled_ep_leaves_out_the_variables_no_feature_reads(paper_graph, truth, T):
    """Zero Jacobian columns (the paper's joint-6 zero; one more set to zero here) decouple exactly.

    The sweeps on the other variables, the prior factor filled in for these: the answer of
    the EP without them (bit for bit) and of the numpy reference on all six (to round-off).
    """
    obj = Objective(Model(paper_graph), np.random.default_rng(0), n_samples=64, sampler="laplace", jit=True)
    X = truth + np.random.default_rng(1).normal(0, 0.003, (12, 6))
    h = obj.fd_step * np.sqrt(obj.var0)
    feats, laws = obj._stencil_features(X, np.concatenate([np.zeros((1, 6)), np.diag(h)]), T)
    J = np.swapaxes((feats[:, 1:] - feats[:, :1]) / h[None, :, None], 1, 2)
    assert np.all(J[:, :, 5] == 0.0) and np.all(np.any(J[:, :, :5] != 0.0, axis=(0, 1)))
    J[:, :, 2] = 0.0
    J[3] = 0.0                                   # an individual reading nothing (failed features) changes nothing
    r = feats[:, 0] - J @ obj.m0
    tau, nu = obj._initial_sites(laws, T, len(X), r.shape[1])
    lam0, m0 = 1.0 / obj.var0, obj.m0 + 1e-4 * np.arange(6)
    mu, Lam, tau_o, nu_o, Sig = kernels.ep_sweeps(J, r, laws, T, tau, nu, lam0, m0, 20, with_sigma=True)
    act = [0, 1, 3, 4]
    sub = kernels.ep_sweeps(np.ascontiguousarray(J[:, :, act]), r, laws, T, tau, nu, lam0[act], m0[act], 20,
                            with_sigma=True)
    idx = np.ix_(range(len(X)), act, act)
    for got, want in zip((mu[:, act], Lam[idx], tau_o, nu_o, Sig[idx]), sub):
        np.testing.assert_array_equal(got, want)
    v = 1.0 / np.sqrt(lam0[[2, 5]]) ** 2
    np.testing.assert_allclose(Sig[:, [2, 5], [2, 5]], np.broadcast_to(v, (len(X), 2)), rtol=1e-15)
    np.testing.assert_allclose(mu[:, [2, 5]], np.broadcast_to(m0[[2, 5]], (len(X), 2)), rtol=1e-15)
    off = ~np.eye(6, dtype=bool)
    off[np.ix_(act, act)] = False
    assert np.all(Sig[:, off] == 0.0) and np.all(Lam[:, off] == 0.0)
    ref = expectation_propagation(J, r, laws, T, tau, nu, lam0, m0, 20)
    for a, b in zip(ref, (mu, Lam, tau_o, nu_o)):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-8 * np.max(np.abs(a)))


@pytest.mark.parametrize("nan_residual", [False, True])
def test_compiled_ep_with_zero_columns_equals_the_full_sweeps_bit_for_bit(nan_residual):
    """Leaving zero Jacobian columns out gives what the full sweeps on every column give, bit for bit.

    Compared with the compiled single-individual sweeps on the whole J (not with the
    decoupled path itself); with a NaN residual too (NaN mean, finite covariance, as there).
    """
    rng = np.random.default_rng(4)
    P, F, d = 8, 10, 6
    J = rng.standard_normal((P, F, d)) * 0.5
    J[:, :, [2, 5]] = 0.0
    r = rng.standard_normal((P, F)) * 1e-3
    if nan_residual:
        r[3, 4] = np.nan
    laws = [(0, F, HalfGaussian.stack([HalfGaussian(5e-4 * (1 + k)) for k in range(F)]))]
    tau, nu = np.full((P, F), 1 / 5e-4 ** 2), np.zeros((P, F))
    lam0, m0 = np.full(d, 1e4) * (1 + np.arange(d)), rng.normal(0, 1e-3, d)
    got = kernels.ep_sweeps(J, r, laws, 0.5, tau, nu, lam0, m0, 20, with_sigma=True)
    kind, a, b = kernels.site_arrays(laws, F, 0.5)
    for p in range(P):
        mu, Lam, Sig = np.empty(d), np.empty((d, d)), np.empty((d, d))
        tp, nup = tau[p].copy(), nu[p].copy()
        kernels._ep_individual(J[p], r[p], kind, a, b, 0.5, tp, nup, lam0, m0, 20, 0.8, mu, Lam, Sig)
        for g, w in zip((got[0][p], got[1][p], got[2][p], got[3][p], got[4][p]), (mu, Lam, tp, nup, Sig)):
            np.testing.assert_array_equal(g, w)
    assert np.isnan(got[0][3]).all() == nan_residual and np.isfinite(got[4]).all()


def test_compiled_ep_with_a_zero_column_of_zero_prior_precision_fails_as_the_full_sweeps():
    """A zero column whose prior precision is zero is not decoupled (1 / 0): NaN, as the full sweeps give."""
    rng = np.random.default_rng(5)
    J = rng.standard_normal((3, 4, 3))
    J[:, :, 2] = 0.0
    laws = [(0, 4, HalfGaussian.stack([HalfGaussian(5e-4) for _ in range(4)]))]
    tau, nu = np.full((3, 4), 1 / 5e-4 ** 2), np.zeros((3, 4))
    mu, Lam, tau_o, nu_o, Sig = kernels.ep_sweeps(J, rng.standard_normal((3, 4)) * 1e-3, laws, 0.5, tau, nu,
                                                  np.array([1e4, 1e4, 0.0]), np.zeros(3), 20, with_sigma=True)
    assert np.isnan(mu).all() and np.isnan(Sig).all()


def test_scalar_tail_functions_match_scipy():
    from scipy.special import erfcx, log_ndtr
    for x in (-30.0, -5.0, -0.3, 0.0, 2.0, 24.9, 25.1, 80.0):
        assert kernels.erfcx(x) == pytest.approx(erfcx(x), rel=1e-9) or np.isinf(erfcx(x))
        assert kernels.log_ndtr(x) == pytest.approx(log_ndtr(x), rel=1e-9, abs=1e-12)
    m, v = np.array([[-3e-3, 0.0, 2e-4]]), np.array([[1e-6, 4e-7, 1e-8]])
    law = HalfGaussian.stack([HalfGaussian(5e-4)])
    for T in (0.0, 0.5):
        mt, vt = law.tilted_moments(m, v, T)
        for k in range(3):
            got = kernels.half_gauss_tilted(m[0, k], v[0, k], 0.0, 5e-4, T)
            assert got[0] == pytest.approx(mt[0, k], rel=1e-9, abs=1e-15)
            assert got[1] == pytest.approx(vt[0, k], rel=1e-7)


@pytest.mark.parametrize("shapes", [((3, 1, 1), (3, 5, 4)), ((3, 5, 4), (3, 5, 4)), ((3, 5, 1), (3, 1, 4)),
                                    ((3, 5, 4), (3, 5, 1))])
def test_compiled_chain_step_equals_the_numpy_reference(shapes):
    rng = np.random.default_rng(1)
    (B, Pp, Np), th_shape = shapes
    A = rng.standard_normal((B, Pp, Np, 4, 4))
    A[..., 3, :] = [0, 0, 0, 1]
    R_xy = np.linalg.qr(rng.standard_normal((B, 3, 3)))[0]
    t = rng.standard_normal((B, 3))
    theta = rng.uniform(-3, 3, th_shape)
    np.testing.assert_allclose(kernels.compose_rz(A, R_xy, t, theta), _compose_rz(A, R_xy, t, theta), atol=1e-12)


def test_objective_with_kernels_equals_numpy_on_the_two_arm_task(repo_root):
    import os

    from bayes_cad_ros.scene.loader import load_scene
    graph = load_scene(os.path.join(repo_root, "config", "scenes", "paper_two_arm_ik.yaml")).graph()
    X = np.random.default_rng(0).uniform(-2.5, 2.5, (30, 12))
    out = []
    for jit in (False, True):
        model = Model(graph)
        model.jit = jit
        out.append(Objective(model, np.random.default_rng(2), n_samples=32, sampler="laplace", jit=jit)(X, 3.0).log_value)
    np.testing.assert_allclose(out[1], out[0], rtol=1e-9, atol=1e-9)


def test_calibration_objective_with_kernels_equals_numpy(paper_graph, truth):
    X = truth + np.random.default_rng(3).normal(0, 2e-3, (20, 6))
    out = [Objective(Model(paper_graph), np.random.default_rng(4), n_samples=64, sampler="laplace", jit=jit)(X).log_value
           for jit in (False, True)]
    np.testing.assert_allclose(out[1], out[0], rtol=1e-9, atol=1e-7)


_WARM_THEN_SOLVE = """
import json, os, sys
from dataclasses import replace
from bayes_cad_ros.core import chain_kernel, kernels, warmup
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.scene.loader import load_scene

def signatures():
    return {f"{mod.__name__}.{name}": len(f.signatures) for mod in (kernels, chain_kernel)
            for name, f in vars(mod).items() if hasattr(f, "signatures")}

warmup.warm()
before = signatures()
solve(cal.build_graph(cal.paper_contacts()), SolverOptions(seed=0, jit="on", posterior="off"),
      problem="paper_calibration")
scene = load_scene(os.path.join(sys.argv[1], "config", "scenes", "paper_two_arm_ik.yaml"))
solve(scene.graph(), replace(scene.solver, seed=0, jit="on", posterior="off"), problem=scene.name)
print(json.dumps([before, signatures()]))
"""


def test_warm_leaves_nothing_for_the_calibration_or_the_ik_to_compile(repo_root):
    """After ``warmup.warm()`` (the worker and dev.sh call it) no solve compiles or loads a kernel.

    In a fresh process: in this one, earlier tests have compiled whatever they called.
    """
    import json
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", _WARM_THEN_SOLVE, repo_root], cwd=repo_root, capture_output=True,
                         text=True, timeout=300, check=True)
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    for entry in ("kernels._poly_closing_all", "kernels._ep_all", "kernels._compose_rz_all",
                  "chain_kernel._frames_all", "chain_kernel._closing_all"):
        assert before[f"bayes_cad_ros.core.{entry}"] >= 1, entry
    assert after == before


def test_ep_sweeps_covariance_is_the_inverse_precision():
    # with_sigma: the kernel's Cholesky-based covariance is Lam^-1, NaN where EP failed
    rng = np.random.default_rng(11)
    P, F, d = 6, 5, 3
    J = rng.normal(size=(P, F, d))
    r = rng.normal(0, 1e-3, (P, F))
    laws = [(0, F, HalfGaussian.stack([HalfGaussian(5e-4 * (1 + k)) for k in range(F)]))]
    tau = np.full((P, F), 1 / 5e-4 ** 2)
    nu = np.zeros((P, F))
    lam0, m0 = np.full(d, 1e4), np.zeros(d)
    mu, Lam, tau2, nu2, Sig = kernels.ep_sweeps(J, r, laws, 0.5, tau, nu, lam0, m0, 5, with_sigma=True)
    plain = kernels.ep_sweeps(J, r, laws, 0.5, tau, nu, lam0, m0, 5)
    for a, b in zip(plain, (mu, Lam, tau2, nu2)):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(mu))
    np.testing.assert_allclose(Sig, np.linalg.inv(Lam), rtol=1e-9, atol=0)
