"""The nominal repair's analytic Jacobians and its compiled kernel against plain references.

References independent of the code under test: central finite differences of the
residuals (``Model.repair_residuals``, the plain frame evaluation), the numpy path for the
compiled kernel, the primal normal equations for the dual LM step.
"""

import math
import os

import numpy as np
import pytest

from bayes_cad_ros.core import chain_kernel
from bayes_cad_ros.core.distributions import Gaussian, Uniform
from bayes_cad_ros.core.geometry import Face
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.repair import NominalRepair, _lm_step
from bayes_cad_ros.core.robots import PRISMATIC, REVOLUTE, ChainJoint, SerialChain

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def two_arm_model():
    from bayes_cad_ros.scene.loader import load_scene
    scene = load_scene(os.path.join(REPO, "config", "scenes", "paper_two_arm_ik.yaml"))
    return Model(scene.graph())


def mixed_arm_model(reverse_holder=False, unknown_tilt=False):
    """A revolute-prismatic-revolute arm (uncertain zeros) whose tool face must lie on a fixed face.

    ``reverse_holder``: the tool face hangs from a frame reached through a link declared the
    other way round (a reverse tree link below the unknowns); ``unknown_tilt``: an unknown
    also tilts the fixed face (an rx the analytic Jacobian does not cover).
    """
    joints = [ChainJoint("r1", REVOLUTE, origin=(0, 0, 0.3, 0, 0, 0), zero_prior=Gaussian(0.0, 0.01)),
              ChainJoint("p2", PRISMATIC, origin=(0.2, 0, 0, -math.pi / 2, 0, 0), zero_prior=Gaussian(0.0, 1e-3),
                         limits=(-0.3, 0.3)),
              ChainJoint("r3", REVOLUTE, origin=(0, 0, 0.25, math.pi / 2, 0.3, 0), offset=0.2,
                         zero_prior=Gaussian(0.0, 0.02))]
    arm = SerialChain("arm", joints, tool=(0, 0, 0.1, 0, 0, 0))
    g = KinematicGraph("world")
    q = [g.add_unknown(f"q{i}", Uniform(-2.0, 2.0), unit="rad" if i != 1 else "m") for i in range(3)]
    zeros = arm.declare_zeros(g)
    tool = arm.add_to_graph(g, "a", q, zero_vars=zeros)
    base, probe = Face.rectangle("base", 0.1, 0.1), Face.rectangle("probe", 0.02, 0.02)
    tilt = g.add_unknown("tilt", Uniform(-0.5, 0.5), unit="rad") if unknown_tilt else 0.1
    g.attach("world", base, Link("world/base", pose={"tx": 0.4, "ty": 0.1, "tz": 0.2, "rx": tilt}))
    if reverse_holder:
        # declared holder -> tool: the tree reaches "holder" from the tool, through the inverse
        g.attach("holder", tool, Link("holder/tool", pose={"tz": 0.05, "rx": 0.2, "ry": -0.1, "rz": 0.3}))
        g.attach("holder", probe, Link("holder/probe", pose={"tx": 0.01, "ry": math.pi}))
    else:
        g.attach(tool, probe, Link("tool/probe", pose={"tx": 0.01, "ry": math.pi}))
    g.attach(base, probe, Link("contact", laws={"tz": Gaussian(0.0, 1e-3), "rx": Gaussian(0.0, 0.01),
                                                "ry": Gaussian(0.0, 0.01)}))
    return Model(g)


def central_differences(model, X, L0, h=1e-6):
    """(P, F, dx) by central differences of the plain residuals."""
    cols = [(model.repair_residuals(X + h * e, L0) - model.repair_residuals(X - h * e, L0))[:, 0] / (2 * h)
            for e in np.eye(model.dx)]
    return np.stack(cols, axis=-1)


def random_unknowns(model, n, rng):
    lo = np.array([v.bounds[0] for v in model.x_vars])
    hi = np.array([v.bounds[1] for v in model.x_vars])
    return rng.uniform(lo, hi, (n, model.dx))


@pytest.mark.parametrize("build", [two_arm_model, mixed_arm_model, lambda: mixed_arm_model(reverse_holder=True)],
                         ids=["two-arm", "revolute-prismatic", "reverse-link"])
def test_analytic_repair_jacobian_matches_finite_differences(build):
    model = build()
    assert model.has_repair_jacobian()
    L0 = model.l_moments()[0][None, None, :]
    X = random_unknowns(model, 6, np.random.default_rng(0))
    r, J = model.repair_jacobian(X, L0)
    np.testing.assert_allclose(r, model.repair_residuals(X, L0), rtol=1e-12, atol=1e-12)
    Jfd = central_differences(model, X, L0)
    # forward twist differences (step 1e-6): relative error ~1e-6 of the largest entry
    assert np.max(np.abs(J[:, 0] - Jfd)) < 1e-5 * np.max(np.abs(Jfd))


@pytest.mark.skipif(not chain_kernel.available(), reason="numba not installed or BAYES_CAD_JIT=0")
@pytest.mark.parametrize("build", [two_arm_model, lambda: mixed_arm_model(reverse_holder=True)],
                         ids=["two-arm", "reverse-link"])
def test_compiled_closing_twists_equal_the_numpy_path(build):
    model = build()
    L0 = model.l_moments()[0][None, None, :]
    X = random_unknowns(model, 9, np.random.default_rng(1))
    model.jit = False
    r0, J0 = model.repair_jacobian(X, L0)
    model.jit = True
    r1, J1 = model.repair_jacobian(X, L0)
    # the same products in another order: round-off of the residual scale (1/sigma ~ 1e3)
    np.testing.assert_allclose(r1, r0, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(J1, J0, rtol=1e-6, atol=1e-9 * np.max(np.abs(J0)))
    # several samples of the free values: the kernel declines, the numpy path answers
    L = np.repeat(L0, 3, axis=1)
    assert model._closing_twists_jit(X, L, [b for b in model.batches if not b.tree]) is None


def test_unknowns_outside_joints_fall_back_to_finite_differences():
    model = mixed_arm_model(unknown_tilt=True)
    assert not model.has_repair_jacobian()
    L0 = model.l_moments()[0][None, None, :]
    assert model.repair_jacobian(np.zeros((1, model.dx)), L0) is None
    rep = NominalRepair(model)
    X = random_unknowns(model, 20, np.random.default_rng(2))
    r, J = rep.jacobian(X)
    np.testing.assert_allclose(J, central_differences(model, X, L0), rtol=1e-4, atol=1e-4 * np.max(np.abs(J)))
    before = np.sum(rep.residuals(X) ** 2, axis=1)
    after = np.sum(rep.residuals(rep(X)) ** 2, axis=1)         # the Broyden path, from random starts
    assert np.all(after <= before + 1e-12) and np.median(after) < 0.2 * np.median(before)


def test_exact_jacobian_repair_lands_mutated_solutions_on_the_manifold():
    model = two_arm_model()
    rep = NominalRepair(model)
    rng = np.random.default_rng(3)
    from bayes_cad_ros.problems import ik
    sols = ik.nominal_ik_solutions(model, "task", n=2, rng=np.random.default_rng(1))     # scipy least squares
    # children of solutions (GA mutations of 0.02 rad) go back onto the manifold: exact
    # Jacobians converge quadratically (measured: 1e-10 of the start; Broyden updates: 1/20)
    kids = np.clip(np.repeat(sols, 10, axis=0) + rng.normal(0, 0.02, (20, 12)), rep.lo, rep.hi)
    cost_k = np.sum(rep.residuals(kids) ** 2, axis=1)
    back = rep(kids)
    cost_b = np.sum(rep.residuals(back) ** 2, axis=1)
    assert np.all(cost_b <= 1e-6 * cost_k) and np.all(cost_b < 1e-6), (cost_k, cost_b)
    assert np.all((back >= rep.lo) & (back <= rep.hi))
    # the tangent basis: the 7 directions that keep the residuals, from the same Jacobian
    B = rep.tangent(back[0])
    _, J = rep.jacobian(back[:1])
    assert B.shape == (12, 12 - 5)
    np.testing.assert_allclose(B.T @ B, np.eye(7), atol=1e-9)
    assert np.max(np.abs(J[0] @ B)) < 1e-9 * np.max(np.abs(J))


def test_dual_lm_step_equals_the_normal_equations():
    rng = np.random.default_rng(4)
    P, F, d = 30, 5, 12
    J = rng.standard_normal((P, F, d)) * rng.uniform(0.1, 1e3, (P, F, 1))
    r = rng.standard_normal((P, F))
    lam = 10.0 ** rng.uniform(-6, 2, P)
    JtJ = np.swapaxes(J, 1, 2) @ J
    D = np.einsum("pii->pi", JtJ) + 1e-9
    ref = -np.linalg.solve(JtJ + lam[:, None, None] * (D[:, :, None] * np.eye(d)),
                           np.swapaxes(J, 1, 2) @ r[..., None])[..., 0]
    np.testing.assert_allclose(_lm_step(J, r, lam), ref, rtol=1e-6, atol=1e-9 * np.max(np.abs(ref)))
    # more residuals than unknowns: the primal form
    Jt = rng.standard_normal((P, 8, 4))
    rt = rng.standard_normal((P, 8))
    JtJ = np.swapaxes(Jt, 1, 2) @ Jt
    D = np.einsum("pii->pi", JtJ) + 1e-9
    ref = -np.linalg.solve(JtJ + lam[:, None, None] * (D[:, :, None] * np.eye(4)),
                           np.swapaxes(Jt, 1, 2) @ rt[..., None])[..., 0]
    np.testing.assert_allclose(_lm_step(Jt, rt, lam), ref, rtol=1e-9, atol=1e-12)


def two_arm_model_reading_the_cube():
    """The two-arm model with a frame inside the flange -> cube -> face run of constant links read out."""
    from bayes_cad_ros.scene.loader import load_scene
    scene = load_scene(os.path.join(REPO, "config", "scenes", "paper_two_arm_ik.yaml"))
    return Model(scene.graph(), extra_frames=["left_cube", "right/flange"])


def calibration_model():
    from bayes_cad_ros.problems import calibration as cal
    return Model(cal.build_graph(cal.paper_contacts()))


@pytest.mark.skipif(not chain_kernel.available(), reason="numba not installed or BAYES_CAD_JIT=0")
@pytest.mark.parametrize("build", [two_arm_model, two_arm_model_reading_the_cube,
                                   lambda: mixed_arm_model(reverse_holder=True),
                                   lambda: mixed_arm_model(unknown_tilt=True), calibration_model],
                         ids=["two-arm", "two-arm-cube-read", "reverse-link", "unknown-tilt", "calibration"])
def test_compiled_frames_equal_the_numpy_path(build):
    """The objective's frames (classes X and XL) by the compiled tree kernel and group by group."""
    model = build()
    rng = np.random.default_rng(4)
    X = random_unknowns(model, 6, rng)
    shared = model.sample_l(rng, 5)[None]                                    # (1, N, dl)
    own = np.stack([model.sample_l(rng, 5) for _ in range(6)])               # (P, N, dl)
    for L in (shared, own):
        model.jit = False
        ref = model.frames(X, L)
        model.jit = True
        got = model.frames(X, L)
        assert set(got) == set(ref)
        for gid, arr in ref.items():
            assert got[gid].shape == arr.shape, gid
            np.testing.assert_allclose(got[gid], arr, rtol=0, atol=1e-12)
        # the relations read them alike (the objective's closing poses)
        for (t0, R0), (t1, R1) in zip(model.closing_poses(ref), model.closing_poses(got)):
            np.testing.assert_allclose(t1, t0, rtol=0, atol=1e-12)
            if R0 is not None:
                np.testing.assert_allclose(R1, R0, rtol=0, atol=1e-12)
    tab = model.frame_table()
    assert tab.out_l.size + tab.out_x.size > 0
    # every output frame is computed (a folded run of constant links still yields the frames read)
    assert set(tab.out_l.tolist()) | set(tab.out_x.tolist()) <= set(tab.todo.tolist())


@pytest.mark.skipif(not chain_kernel.available(), reason="numba not installed or BAYES_CAD_JIT=0")
def test_warm_compiles_the_specialisations_the_two_arm_model_uses():
    """``warmup.warm`` on its own small arm leaves nothing for a real model's calls to compile."""
    from bayes_cad_ros.core import warmup
    warmup.warm()
    kernels = (chain_kernel._closing_all, chain_kernel._frames_all)
    before = [len(k.signatures) for k in kernels]
    assert before == [1, 1]
    model = two_arm_model()
    model.jit = True
    X = random_unknowns(model, 4, np.random.default_rng(5))
    L0 = model.l_moments()[0][None, None, :]
    model.frames(X, model.sample_l(np.random.default_rng(6), 3)[None])
    assert model.repair_jacobian(X, L0) is not None
    assert [len(k.signatures) for k in kernels] == before
