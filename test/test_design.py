"""Workcell design (the wheel-mounting example): IK branches, the shared-zeros objective, the answer."""

import json
import math

import numpy as np
import pytest

from bayes_cad_ros.core.objective import Objective
from bayes_cad_ros.problems import design as D
from bayes_cad_ros.problems import placement as pl

# the RX90 of the paper, written out independently of core.robots (standard DH rows)
DH_D = [0.42, 0.0, 0.0, 0.45, 0.0, 0.085]
DH_A = [0.0, 0.45, 0.0, 0.0, 0.0, 0.0]
DH_ALPHA = [-math.pi / 2, 0.0, math.pi / 2, -math.pi / 2, math.pi / 2, 0.0]
DH_OFFSET = [0.0, -math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0]
TOOL_Z = 0.15


def dh_tool(base, q, delta):
    """Tool frames (n, 4, 4) of a standard-DH RX90 at joints q (6,) with zero errors delta (n, 6)."""
    n = delta.shape[0]
    T = np.broadcast_to(base, (n, 4, 4)).copy()
    for i in range(6):
        th = q[i] + DH_OFFSET[i] + delta[:, i]
        c, s = np.cos(th), np.sin(th)
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        A = np.zeros((n, 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = c, -s * ca, s * sa, DH_A[i] * c
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = s, c * ca, -c * sa, DH_A[i] * s
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, DH_D[i]
        A[:, 3, 3] = 1.0
        T = T @ A
    tool = np.eye(4)
    tool[2, 3] = TOOL_Z
    return T @ tool


def base_matrix(x, y, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def tool_in_targets(problem, placement, joints, delta):
    """Tool frames in each target frame (B, n, 4, 4), by the independent DH model."""
    base = base_matrix(*placement)
    out = []
    for (_, pose), q in zip(problem.targets, joints):
        Tt = np.eye(4)
        cy, sy = math.cos(pose[4]), math.sin(pose[4])     # bolt frames: ry only
        assert pose[3] == 0.0 and pose[5] == 0.0
        Tt[:3, :3] = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]
        Tt[:3, 3] = pose[:3]
        out.append(np.linalg.inv(Tt) @ dh_tool(base, q, delta))
    return np.stack(out)


@pytest.fixture(scope="module")
def wheel():
    return D.wheel_mounting_problem()


def test_closed_form_ik_returns_every_solution(wheel):
    arm = wheel.arm
    rng = np.random.default_rng(0)
    q0 = rng.uniform(-2.9, 2.9, (500, 6))
    T = arm.fk(q0)
    q, reach = pl.closed_form_ik(arm, T)
    assert reach.all()
    Tq = arm.fk(q)
    assert np.max(np.linalg.norm(Tq[..., :3, 3] - T[:, None, :3, 3], axis=-1)) < 1e-9
    assert np.max(np.linalg.norm(Tq[..., :3, 2] - T[:, None, :3, 2], axis=-1)) < 1e-9
    # the drawn configuration is one of the eight (joint 6 spins the tool: not part of the task)
    d = np.abs(pl.wrap_angle(q[..., :5] - q0[:, None, :5])).max(axis=-1)
    assert np.all(d.min(axis=-1) < 1e-7)
    # out of reach is reported, not a wrong answer
    far = np.eye(4)
    far[0, 3] = 2.0
    assert not pl.closed_form_ik(arm, far)[1].any()


def test_closed_form_ik_refuses_other_arms(wheel):
    from bayes_cad_ros.core.robots import rx90
    with pytest.raises(ValueError, match="RX90-type"):
        pl.rx90_geometry(rx90("r", tool=(0.05, 0, 0.1, 0, 0, 0)))


def test_geometric_jacobian_and_manipulability(wheel):
    arm = wheel.arm
    q = np.array([0.3, -0.4, 1.1, 0.5, 0.7, -0.2])
    J = pl.geometric_jacobian(arm, q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        Ta, Tb = arm.fk(q + dq), arm.fk(q - dq)
        np.testing.assert_allclose((Ta[:3, 3] - Tb[:3, 3]) / (2 * h), J[:3, i], atol=1e-7)
        W = (Ta[:3, :3] - Tb[:3, :3]) / (2 * h) @ arm.fk(q)[:3, :3].T        # skew(omega)
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], J[3:, i], atol=1e-7)
    assert pl.manipulability(arm, q) == pytest.approx(abs(np.linalg.det(J)), rel=1e-9)


def test_design_graph_shares_one_set_of_joint_zeros(wheel):
    g = wheel.graph()
    c = g.complexity()
    assert (c["optimization_dim"], c["integration_dim"], c["cycles"]) == (33, 6, 5)
    m = wheel.model()
    assert m.l_names == [f"j{i}_zero" for i in range(1, 7)]
    assert m.x_names[:3] == list(D.PLACEMENT)
    # every bolt's chain reads the same six free variables
    for t in wheel.target_names:
        first = g.links[f"{t}/j1"].pose["rz"].variables()
        assert first == {f"{t}_j1", "j1_zero"}


def test_problem_validation_names_the_field(wheel):
    laws = dict(wheel.task_laws)
    laws.pop("rz")
    with pytest.raises(ValueError, match="missing \\['rz'\\]"):
        D.DesignProblem("x", wheel.arm, wheel.targets, laws, wheel.bounds)
    with pytest.raises(ValueError, match="bounds.base_x"):
        D.DesignProblem("x", wheel.arm, wheel.targets, wheel.task_laws, dict(wheel.bounds, base_x=(0.8, 0.2)))
    with pytest.raises(ValueError, match="grid"):
        D.design(wheel, grid=1, workers=0)


def _log_mean(w):
    m = w.mean()
    return math.log(m), w.std(ddof=1) / (m * math.sqrt(len(w)))


def test_objective_integrates_the_shared_zeros_not_a_product_of_marginals():
    """Two bolts, wide tolerances (so that prior sampling converges): engine vs brute force."""
    prob = D.wheel_mounting_problem(position_sigma=0.005, axis_sigma=0.05, bolts=2)
    X, feas, _ = D.joint_candidates(prob, np.array([[0.4, 0.0]]), np.array([0.0]))
    x = X[0, int(np.flatnonzero(feas[0])[0])]
    placement, joints = prob.split(x)
    # brute force: 400k joint-zero draws, the independent DH model, the laws written out
    rng = np.random.default_rng(11)
    delta = rng.normal(0.0, 0.01, (400_000, 6))
    O = tool_in_targets(prob, placement, joints, delta)
    rx = np.arctan2(-O[..., 1, 2], O[..., 2, 2])
    ry = np.arcsin(np.clip(O[..., 0, 2], -1, 1))

    def log_pdf(v, s):
        return -0.5 * (v / s) ** 2 - math.log(s * math.sqrt(2 * math.pi))
    f = (sum(log_pdf(O[..., i, 3], 0.005) for i in range(3)) + log_pdf(rx, 0.05) + log_pdf(ry, 0.05)
         - math.log(2 * math.pi))                                                   # (2, n); rz uniform
    joint_bf, joint_se = _log_mean(np.exp(f.sum(axis=0)))
    marg = [_log_mean(np.exp(fk)) for fk in f]
    product_bf, product_se = sum(m for m, _ in marg), math.hypot(*[s for _, s in marg])
    # the engine: the whole graph's log G minus the (constant) log prior of the unknowns
    model = prob.model()
    est = Objective(model, np.random.default_rng(3), n_samples=8192, sampler="laplace", arc_model=False)(x[None])
    joint_engine = est.log_value[0] - model.log_prior_x(x[None])[0]
    product_engine, product_engine_se = 0.0, 0.0
    for t in prob.targets:                                   # one-bolt problems: the marginals
        one = D.DesignProblem("one", prob.arm, [t], prob.task_laws, prob.bounds)
        xo = one.x_vector(placement, joints[[prob.target_names.index(t[0])]])
        e = Objective(one.model(), np.random.default_rng(4), n_samples=8192, sampler="laplace", arc_model=False)(xo[None])
        product_engine += e.log_value[0] - one.model().log_prior_x(xo[None])[0]
        product_engine_se = math.hypot(product_engine_se, e.log_se[0])
    # shared zeros correlate the two bolts: the joint integral is twice the product of marginals here
    assert joint_bf - product_bf > 20 * math.hypot(joint_se, product_se) and joint_bf - product_bf > 0.3
    assert abs(joint_engine - joint_bf) < 4 * math.hypot(est.log_se[0], joint_se) + 0.02
    assert abs(product_engine - product_bf) < 4 * math.hypot(product_engine_se, product_se) + 0.02


def test_tool_errors_match_an_independent_simulation(wheel):
    r = D.score_placement(wheel, (0.6, 0.2), np.random.default_rng(2), n_samples=64, draws=20000)
    placement, joints = wheel.split(r["x"])
    delta = np.random.default_rng(8).normal(0.0, 0.01, (20000, 6))
    err = np.linalg.norm(tool_in_targets(wheel, placement, joints, delta)[..., :3, 3], axis=-1)
    q95, se = D.quantile_se(err)
    assert np.all(np.abs(q95 - r["q95"]) < 4 * np.hypot(se, r["q95_se"]))
    assert np.all(r["q95_se"] > 0) and np.all(r["q95_se"] < 0.02 * r["q95"])


COARSE = D.DesignOptions(n_samples=64, n_final=512, draws=4000, map_draws=500, population=16, generations=4,
                         elites=5, finalists=3, manipulability_grid=21)


@pytest.fixture(scope="module")
def coarse(wheel):
    seen = []
    res = D.design(wheel, grid=6, seed=1, workers=0, options=COARSE, progress=lambda s, d, n: seen.append((s, d, n)))
    return res, seen


def test_design_answer_is_reachable_and_nominal(wheel, coarse):
    res, _ = coarse
    assert res.success and res.message == "ok"
    c = res.chosen
    placement, joints = np.array([c["placement"][n] for n in D.PLACEMENT]), np.array(
        [[c["joints"][t][f"j{i}"] for i in range(1, 7)] for t in wheel.target_names])
    b = wheel.bounds
    assert all(b[n][0] <= placement[i] <= b[n][1] for i, n in enumerate(D.PLACEMENT))
    assert np.all(np.abs(joints) <= math.radians(170.0))
    O = tool_in_targets(wheel, placement, joints, np.zeros((1, 6)))[:, 0]          # delta = 0, independent FK
    assert np.all(np.linalg.norm(O[:, :3, 3], axis=-1) < 0.5e-3)
    assert np.all(np.arccos(np.clip(O[:, 2, 2], -1, 1)) < 0.01)
    assert c["nominal_met"] and c["joints_within_limits"]
    # yaw only shifts joint 1: log G is flat over the yaw interval (common random numbers)
    assert res.yaw_check["max_change"] < 1e-6 and len(res.yaw_check["offsets_rad"]) >= 3
    lo, hi = res.placement["yaw_interval"]
    assert lo <= res.placement["base_yaw"] <= hi and hi - lo > math.pi


def test_design_beats_the_comparison_placements(coarse):
    res, _ = coarse
    w = {k: res[k]["worst"] for k in ("chosen", "manipulability", "person")}
    for other in ("manipulability", "person"):
        d = w[other]["error_95_m"] - w["chosen"]["error_95_m"]
        assert d > 3 * math.hypot(w[other]["error_95_se_m"], w["chosen"]["error_95_se_m"])
    assert res.person["placement"] == pytest.approx({"base_x": 0.4, "base_y": 0.0, "base_yaw": 0.0})
    assert res.ratios["chosen/manipulability"] < 1 and res.ratios["chosen/person"] < 1


def test_design_result_document(coarse):
    res, seen = coarse
    doc = json.loads(json.dumps(res.as_dict(), allow_nan=False))
    heat = doc["heat_map"]
    assert len(heat["worst_error_95"]) == 6 and len(heat["worst_error_95"][0]) == 6
    assert len(doc["chosen"]["per_target"]) == 5 and doc["chosen"]["worst"]["target"].startswith("bolt")
    assert set(doc["acceptance"]) >= {"lower_than_manipulability", "lower_than_person", "heat_map_agrees"}
    assert doc["pool"] == {"kind": "inline", "workers": 1}
    stages = {s for s, _, _ in seen}
    assert {"heat map", "finalists", "judge"} <= stages
    assert [d for s, d, n in seen if s == "heat map"][-1] == 36


def test_shipped_scene_file_holds_the_python_problem(repo_root, wheel):
    """The YAML scene (read by the loader in a later phase) has the numbers of wheel_mounting_problem()."""
    import os
    import yaml
    from bayes_cad_ros.core.distributions import from_spec
    from bayes_cad_ros.core.poses import PARAMS, mat
    from bayes_cad_ros.core.robots import SerialChain
    from bayes_cad_ros.scene.exprs import parse_expr
    with open(os.path.join(repo_root, "config", "scenes", "wheel_mounting_design.yaml")) as f:
        doc = yaml.safe_load(f)

    def num(v):
        return parse_expr(v).const if isinstance(v, str) else float(v)

    def pose(d):
        return mat([num(d.get(p, 0.0)) for p in PARAMS])
    hub = pose(doc["links"]["hub"]["pose"])
    assert doc["design"]["targets"] == wheel.target_names
    for t, v in wheel.targets:
        np.testing.assert_allclose(hub @ pose(doc["links"][t]["pose"]), mat(v), atol=1e-12)
    robot = doc["robots"]["robot"]
    rows = [dict(name=r["name"], d=num(r["d"]), a=num(r["a"]), alpha=num(r["alpha"]), offset=num(r["offset"]))
            for r in robot["dh"]["joints"]]
    chain = SerialChain.from_dh("robot", rows, tool=[num(robot["tool"].get(p, 0.0)) for p in PARAMS])
    q = np.random.default_rng(0).uniform(-2.9, 2.9, (20, 6))
    np.testing.assert_allclose(chain.fk(q), wheel.arm.fk(q), atol=1e-12)
    assert [num(v) for v in robot["limits"]["default"]] == pytest.approx(list(wheel.arm.joints[0].limits))
    assert num(robot["joint_zero"]["sigma"]) == wheel.arm.joints[0].zero_sigma
    for n in D.PLACEMENT:
        prior = doc["unknowns"][n]["prior"]
        assert (num(prior["low"]), num(prior["high"])) == pytest.approx(wheel.bounds[n])
    for p, spec in doc["design"]["task_distribution"].items():
        spec = {k: num(v) if k != "type" else v for k, v in spec.items()}
        assert from_spec(spec) == wheel.task_laws[p]
    assert doc["design"]["comparisons"]["person"]["distance"] == 0.6
