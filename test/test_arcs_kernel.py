"""The arc model's monomials and its compiled closing-pose kernel against their plain versions."""

import itertools

import numpy as np
import pytest

from bayes_cad_ros.core import kernels
from bayes_cad_ros.core.arcs import ArcModel, monomials
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective


@pytest.mark.parametrize("d, degree", [(1, 0), (3, 1), (6, 2), (6, 3), (4, 4)])
def test_monomials_are_the_products_in_combination_order(d, degree):
    u = np.random.default_rng(d + degree).standard_normal((9, d))
    plain = [np.prod(u[:, list(c)], axis=1) for k in range(degree + 1)
             for c in itertools.combinations_with_replacement(range(d), k)]
    np.testing.assert_array_equal(monomials(u, degree), np.stack(plain, axis=1))


def test_flat_plan_rebuilds_the_monomials(paper_graph):
    """The kernel's plan (feature 1 + d + r = feature src[r] x u[var[r]]) gives monomials() exactly."""
    arc = ArcModel(Model(paper_graph), np.random.default_rng(0))
    src, var = arc.plan()
    u = np.random.default_rng(1).standard_normal((5, arc.model.dl))
    phi = np.concatenate([np.ones((5, 1)), u, np.zeros((5, len(src)))], axis=1)
    for r, (s, v) in enumerate(zip(src, var)):
        phi[:, 1 + u.shape[1] + r] = phi[:, s] * u[:, v]
    np.testing.assert_array_equal(phi, monomials(u, arc.degree))


needs_numba = pytest.mark.skipif(not kernels.available(), reason="numba not installed or BAYES_CAD_JIT=0")


@needs_numba
@pytest.mark.parametrize("pl, n", [(3, 1), (3, 16), (1, 64), (3, 130)])
def test_compiled_closing_poses_equal_the_grouped_ones(fused_closing, pl, n):
    """Same products and sums as the numpy path (one BLAS product per block): equal to round-off."""
    poly, model, b, store = fused_closing(pl, n)
    fast = poly._compiled(model, b, store, pl, n)
    grouped = poly._grouped(model, b, store, pl, n)
    assert fast.shape == grouped.shape == (len(b.children), 3, n, 3)
    np.testing.assert_allclose(fast, grouped, rtol=0, atol=1e-15)


@needs_numba
@pytest.mark.parametrize("T", [0.0, 2.0])
def test_objective_with_compiled_kernels_equals_the_numpy_one(paper_graph, truth, T):
    """The whole laplace-mode estimate (EP and closing poses compiled) agrees with the numpy path."""
    X = truth + np.random.default_rng(5).normal(0, 0.003, (20, 6))
    out = []
    for jit in (False, True):
        model = Model(paper_graph)
        model.jit = jit
        out.append(Objective(model, np.random.default_rng(4), n_samples=64, sampler="laplace", jit=jit)(X, T).log_value)
    np.testing.assert_allclose(out[1], out[0], rtol=0, atol=1e-8)


def test_paper_calibration_uses_the_compiled_kernels_when_available(paper_graph):
    """``jit: auto`` compiles the 10-contact calibration (JIT_MIN_RELATIONS); ``off`` keeps numpy."""
    from bayes_cad_ros.core.solver import Solver, SolverOptions
    assert Solver(paper_graph, SolverOptions(seed=0)).objective.jit == kernels.available()
    assert not Solver(paper_graph, SolverOptions(seed=0, jit="off")).objective.jit
