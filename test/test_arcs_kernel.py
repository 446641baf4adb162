"""The arc model's monomials and its compiled closing-pose kernel against their plain versions."""

import itertools

import numpy as np
import pytest

from bayes_cad_ros.core import kernels
from bayes_cad_ros.core.arcs import ArcModel, flat_plan, monomials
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
    u = np.random.default_rng(1).standard_normal((5, arc.d))
    phi = np.concatenate([np.ones((5, 1)), u, np.zeros((5, len(src)))], axis=1)
    for r, (s, v) in enumerate(zip(src, var)):
        phi[:, 1 + u.shape[1] + r] = phi[:, s] * u[:, v]
    np.testing.assert_array_equal(phi, monomials(u, arc.degree))


needs_numba = pytest.mark.skipif(not kernels.available(), reason="numba not installed or BAYES_CAD_JIT=0")


@needs_numba
@pytest.mark.parametrize("pl, n, pr", [(1, 5, 1), (1, 130, 4), (4, 40, 4), (3, 50, 1), (2, 300, 2), (0, 4, 0)])
def test_compiled_closing_kernel_equals_its_formula(pl, n, pr):
    """``R_k^T (Phi(u) W_b - t_k)`` for shared and per-individual samples and parents, blocks cut mid-individual, none."""
    rng = np.random.default_rng(pl * n + pr)
    d, B, K = 5, 7, 3
    src, var = flat_plan(d, 3)
    u = rng.standard_normal((pl * n, d))
    W = rng.standard_normal((len(src) + 1 + d, 3 * B))
    parent_of = rng.integers(0, K, B)
    R = np.linalg.qr(rng.standard_normal((K, pr, 3, 3)))[0]
    t = rng.standard_normal((K, pr, 3))
    out = kernels.poly_closing(u, src, var, np.ascontiguousarray(W.T), parent_of, R, t, (pl, n))
    P = max(pl, pr)
    y = (monomials(u, 3) @ W).reshape(pl, n, B, 3)
    ref = np.empty((B, P, n, 3))
    for b, c in enumerate(parent_of):
        for p in range(P):
            q = p if pr > 1 else 0
            ref[b, p] = (y[p if pl > 1 else 0, :, b] - t[c, q]) @ R[c, q]
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)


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


def test_a_free_variable_no_modelled_entry_reads_is_left_out(paper_graph):
    """The paper's probe tip lies on joint 6's axis: its zero moves no tip, the cubic has 56 monomials, not 84.

    Left out, the model still matches exact chains on fresh points where that zero varies
    over three prior standard deviations, and the full six-variable model to the fit tolerance.
    """
    model = Model(paper_graph)
    arc = ArcModel(model, np.random.default_rng(0))
    full = ArcModel(model, np.random.default_rng(0), reduce=False)
    assert model.l_names[5] == "j6_zero" and arc.active.tolist() == [0, 1, 2, 3, 4]
    assert arc.ok and arc.degree == full.degree == 3 and arc.W.shape[0] == 56 and full.W.shape[0] == 84
    assert arc.report()["variables"] == 5
    L = arc.center + arc.scale * np.random.default_rng(1).normal(0, 1.5, (1, 300, 6))
    L[..., 5] = 3 * arc.scale[5] * np.random.default_rng(2).choice([-1.0, 1.0], 300)
    exact = model._gather(model._gather_plan(arc.frames, model.loc), model.eval_free_frames(L), len(arc.frames))
    t = arc.evaluate(L).get(arc.frames, False)[1]
    assert np.max(np.abs(t - exact[..., :3, 3])) < 2e-6
    assert np.max(np.abs(t - full.evaluate(L).get(arc.frames, False)[1])) < 2e-6


def test_the_report_counts_no_variables_when_no_polynomial_was_fitted(paper_graph):
    """A fit that no degree meets (linear, 1 nm) uses exact chains: the report reads no variable."""
    arc = ArcModel(Model(paper_graph), np.random.default_rng(0), degrees=(1,), tol=1e-9)
    rep = arc.report()
    assert not arc.ok and arc.W is None and rep["used"] is False and rep["degree"] is None
    assert rep["variables"] == 0 and rep["frames"] == len(arc.frames) > 0


def _paper_arm_model(tool_tx=0.0, ball_on_tip=False):
    """Return the paper's model with the probe tip ``tool_tx`` off joint 6's axis, or one tip's rotation read.

    ``ball_on_tip``: a point at an unknown offset along contact 0's tip x axis touches the
    top face, so the arc model needs that tip's rotation (a ``full`` frame), which joint 6's zero turns.
    """
    from bayes_cad_ros.core.distributions import Gaussian, HalfGaussian
    from bayes_cad_ros.core.geometry import Vertex
    from bayes_cad_ros.core.graph import KinematicGraph, Link
    from bayes_cad_ros.core.robots import rx90
    from bayes_cad_ros.problems import calibration as cal
    from bayes_cad_ros.problems.contacts import load_contacts_yaml
    from bayes_cad_ros.resources import find
    arm = rx90("arm", base=cal.ARM_BASE, tool=(tool_tx, 0, cal.PROBE_LENGTH, 0, 0, 0), zero_sigma=cal.ZERO_SIGMA)
    g = KinematicGraph("world")
    faces = cal.add_box(g)
    zeros = arm.declare_zeros(g)
    g.attach("world", "arm/base", Link("arm/base", pose=dict(zip(("tx", "ty", "tz", "rx", "ry", "rz"), arm.base))))
    for k, c in enumerate(load_contacts_yaml(find("msg_examples/paper_contacts.yaml"))):
        cal.add_contact(g, faces, arm, zeros, c, k)
    if ball_on_tip:
        ball = Vertex("c0/ball")
        g.attach("c0/tip", ball, Link("c0/ball_on_tip", pose={"tx": g.add_unknown("ball_x", Gaussian(0.0, 1e-3))}))
        g.attach(faces["top"], ball, Link("c0/ball_contact", laws={"tz": HalfGaussian(5e-4)}))
    return Model(g)


@pytest.mark.parametrize("tool_tx, ball_on_tip", [(1e-6, False), (0.0, True)])
def test_a_free_variable_some_modelled_entry_reads_is_kept(tool_tx, ball_on_tip):
    """Joint 6's zero is kept when it moves a tip by ~4e-8 m only (1 um off its axis), or turns a needed rotation."""
    model = _paper_arm_model(tool_tx, ball_on_tip)
    arc = ArcModel(model, np.random.default_rng(0))
    assert bool(arc.full) == ball_on_tip
    assert arc.active.tolist() == list(range(6)) and arc.d == model.dl == 6
    assert _paper_arm_model().dl == 6 and ArcModel(_paper_arm_model(), np.random.default_rng(0)).d == 5


def test_a_variable_whose_change_gives_nan_is_kept(paper_graph):
    """A NaN move (an entry undefined where one variable changed) counts as a dependence, not as none."""
    arc = ArcModel(Model(paper_graph), np.random.default_rng(0))
    L = np.random.default_rng(3).normal(0.0, 1.0, (200, 6))
    L[:, 2] = np.abs(L[:, 0]) + np.abs(L[:, 2])                  # x2 >= x0 at every sample, not after a roll
    arc._exact = lambda Ls: np.column_stack([Ls[:, 1], np.sqrt(Ls[:, 2] - Ls[:, 0])])
    Y = arc._exact(L)
    assert np.all(np.isfinite(Y))
    with np.errstate(invalid="ignore"):                        # the stub's sqrt of a negative: NaN
        assert arc._active_variables(L, Y, 1e-12).tolist() == [0, 1, 2]


@needs_numba
def test_compiled_closing_kernel_refuses_coefficients_of_another_plan():
    """The kernel checks no bounds: coefficients that do not match the plan are an error, not a write past them."""
    rng = np.random.default_rng(0)
    src, var = flat_plan(5, 3)
    R, t = np.broadcast_to(np.eye(3), (1, 1, 3, 3)), np.zeros((1, 1, 3))
    for W in (np.zeros((6, 1 + 4 + len(flat_plan(4, 3)[0]))), np.zeros((3, 1 + 5 + len(src)))):
        with pytest.raises(ValueError, match="poly_closing"):
            kernels.poly_closing(rng.standard_normal((4, 5)), src, var, W, np.zeros(2, dtype=np.int64), R, t, (1, 4))
