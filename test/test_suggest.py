"""Where to touch next: scorer against closed forms, floors, stop rule, reachable suggestions, simulator."""

import json
import math

import numpy as np
import pytest

from bayes_cad_ros.benchmarks import sim_touch as sim
from bayes_cad_ros.core.distributions import Gaussian
from bayes_cad_ros.core.geometry import Face, Vertex
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.poses import mat, vect
from bayes_cad_ros.core.result import SolveResult
from bayes_cad_ros.core.robots import PRISMATIC, ChainJoint, SerialChain
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.problems import candidates as cd
from bayes_cad_ros.problems import suggest as sg

SIGMA = 0.5e-3                      # contact law (Gaussian in the toy: linear-Gaussian)
RAMP = math.radians(30.0)           # the ramp's normal is (sin, 0, cos) of this
BASE = np.array([0.0, 0.0, 1.0])


# ---------------------------------------------------------------------- linear-Gaussian toy
def cartesian_arm(zero_sigma):
    """Three prismatic joints along world x, y, z; the probe points straight down 0.1 m below."""
    frames = [mat([0, 0, 0, 0, math.pi / 2, 0]), mat([0, 0, 0, -math.pi / 2, 0, 0]), np.eye(4)]
    joints, prev = [], np.eye(4)
    for k, (F, s) in enumerate(zip(frames, zero_sigma)):
        rel = np.linalg.inv(prev) @ F
        joints.append(ChainJoint(f"p{k + 1}", PRISMATIC, origin=vect(rel), zero_prior=Gaussian(0.0, s),
                                 limits=(-2.0, 2.0)))
        prev = F
    tool = vect(np.linalg.inv(prev) @ mat([0, 0, -0.1, math.pi, 0, 0]))
    return SerialChain("toy", joints, base=(*BASE, 0, 0, 0), tool=tool)


def toy_graph(readings, sig_h=0.01, sig_u=0.01, zero_sigma=(1e-3, 1e-3, 1e-3)):
    """Top face at unknown height h, a 30-degree ramp at unknown offset u along its normal, contacts.

    ``readings``: [(face, q (3,)), ...].  Every distance is linear in (h, u, zero offsets).
    """
    arm = cartesian_arm(zero_sigma)
    g = KinematicGraph("world")
    h = g.add_unknown("h", Gaussian(0.3, sig_h))
    u = g.add_unknown("u", Gaussian(0.0, sig_u))
    top, ramp = Face.rectangle("top", 0.15, 0.15), Face.rectangle("ramp", 0.15, 0.15)
    g.attach("world", top, Link("world/top", pose={"tx": 0.5, "tz": h}))
    c0 = np.array([0.0, 0.5, 0.2])
    n = np.array([math.sin(RAMP), 0.0, math.cos(RAMP)])
    g.attach("world", ramp, Link("world/ramp", pose={"tx": u * n[0] + c0[0], "ty": c0[1], "tz": u * n[2] + c0[2],
                                                     "ry": RAMP}))
    zeros = arm.declare_zeros(g)
    g.attach("world", "toy/base", Link("toy/base", pose=dict(zip(("tx", "ty", "tz"), BASE))))
    faces = {"top": top, "ramp": ramp}
    for k, (f, q) in enumerate(readings):
        tip = Vertex(f"c{k}/tip")
        arm.add_to_graph(g, f"c{k}", list(q), base_frame="toy/base", zero_vars=zeros, tool_frame=tip.frame)
        g.add_frame(tip.frame, tip)
        g.attach(faces[f], tip, Link(f"c{k}/contact", laws={"tz": Gaussian(0.0, SIGMA)}))
    setup = sg.TouchSetup(arm=arm, zero_vars=zeros, law=Gaussian(0.0, SIGMA),
                          options=cd.CandidateOptions(spacing=0.1, margin=0.03, max_tilt=RAMP, n_tilt=1, n_azimuth=4),
                          artefacts=["top", "ramp"])
    return sg.TouchProblem(g, setup)


def tip_reading(p):
    """Joint readings that put the toy's nominal tip at p (the arm is Cartesian)."""
    return np.asarray(p) - BASE - np.array([0.0, 0.0, -0.1])


TOY_READINGS = [("top", tip_reading([0.45, 0.02, 0.3])), ("top", tip_reading([0.55, -0.05, 0.3])),
                ("ramp", tip_reading([0.0, 0.5, 0.2]))]


def toy_closed_form(sig_h, sig_u, zero_sigma, faces):
    """Exact posterior covariance of (h, u, zeros) for contacts on ``faces`` (analytic Jacobians)."""
    rows = {"top": np.array([-1.0, 0.0, 0.0, 0.0, 1.0]),
            "ramp": np.array([0.0, -1.0, math.sin(RAMP), 0.0, math.cos(RAMP)])}
    P = np.diag(1.0 / np.array([sig_h, sig_u, *zero_sigma]) ** 2)
    for f in faces:
        P += np.outer(rows[f], rows[f]) / SIGMA ** 2
    return np.linalg.inv(P), rows


def fake_posterior(x, cov, rng, n=400):
    """A SolveResult carrying an exact Gaussian posterior of X (as the solver would report it)."""
    L = np.linalg.cholesky(cov)
    return SolveResult(x=np.asarray(x, float), std=np.sqrt(np.diag(cov)), names=["h", "u"], success=True,
                       samples=x + rng.standard_normal((n, len(x))) @ L.T, message="ok")


@pytest.fixture(scope="module")
def toy():
    zs = (1e-3, 2e-3, 1.5e-3)
    prob = toy_graph(TOY_READINGS, zero_sigma=zs)
    cov, rows = toy_closed_form(0.01, 0.01, zs, [f for f, _ in TOY_READINGS])
    post = fake_posterior([0.3, 0.0], cov[:2, :2], np.random.default_rng(0))
    model = cd.frame_model(prob.graph, ["top", "ramp"])
    state = sg.linear_state(prob, post, model)
    cand = cd.generate(prob.graph, prob.setup.arm, post.x, prob.setup.options, prob.setup.artefacts, model=model)
    return {"prob": prob, "cov": cov, "rows": rows, "post": post, "model": model, "state": state, "cand": cand,
            "zs": zs}


def test_toy_state_is_the_exact_posterior(toy):
    np.testing.assert_allclose(toy["state"].cov, toy["cov"], rtol=1e-7, atol=1e-16)


def test_toy_candidates_reach_only_with_the_fixed_tool_axis(toy):
    cand = toy["cand"]
    assert set(cand.names()) == {"top", "ramp"}
    np.testing.assert_allclose(cand.axis, np.tile([0.0, 0.0, -1.0], (len(cand), 1)), atol=1e-9)
    np.testing.assert_allclose(cand.T_contact[:, :3, 3], cand.point, atol=1e-9)


def test_expected_std_reduction_equals_the_closed_form(toy):
    state, cand, cov, rows = toy["state"], toy["cand"], toy["cov"], toy["rows"]
    G = sg.candidate_jacobians(toy["prob"], toy["model"], state, cand)
    for name, row in rows.items():
        np.testing.assert_allclose(G[np.array(cand.names()) == name], np.tile(row, (sum(np.array(cand.names()) == name), 1)),
                                   atol=1e-8)
    r = np.full(len(cand), SIGMA ** 2)
    tgt = sg.resolve_target(None, state)
    _, after = sg.score(tgt, state.cov, G, r)
    for k, name in enumerate(cand.names()):
        g = rows[name]
        exact = cov - np.outer(cov @ g, cov @ g) / (SIGMA ** 2 + g @ cov @ g)
        np.testing.assert_allclose(after[k], np.sqrt(np.diag(exact)[:2]), rtol=1e-7)
    # the information gain on (h, u) is the closed form 1/2 log det ratio
    ig = sg.information_gain(np.eye(5)[:2], cov, *sg.rank_one(cov, G, r))
    g = rows["ramp"]
    exact = cov - np.outer(cov @ g, cov @ g) / (SIGMA ** 2 + g @ cov @ g)
    k = cand.names().index("ramp")
    assert ig[k] == pytest.approx(0.5 * math.log(np.linalg.det(cov[:2, :2]) / np.linalg.det(exact[:2, :2])), rel=1e-7)


def test_suggest_reports_the_closed_form_and_ranks_the_informative_face_first(toy):
    res = sg.suggest(toy["prob"], toy["post"], candidates=toy["cand"], n=2, rng=np.random.default_rng(1))
    assert res.success, res.message
    cov, rows = toy["cov"], toy["rows"]
    first = res.suggestions[0]
    g = rows[first.artefact]
    exact = cov - np.outer(cov @ g, cov @ g) / (SIGMA ** 2 + g @ cov @ g)
    # the posterior handed in is the exact one, so the reported (anchored) expectation is exact too
    np.testing.assert_allclose([first.expected_std["h"], first.expected_std["u"]], np.sqrt(np.diag(exact)[:2]),
                               rtol=1e-6)
    floor = res.stop.display.lin_floor
    scores = {n: sg.score(sg.resolve_target(None, toy["state"]), cov, rows[n][None], np.array([SIGMA ** 2]), None,
                          floor)[0][0] for n in rows}
    assert first.artefact == max(scores, key=scores.get)
    json.dumps(res.as_dict())


def test_a_touch_that_measures_only_known_parameters_scores_zero():
    # h and the z joint zero are known to 1 nm: a top touch (reads z0 - h) teaches nothing
    zs = (1e-3, 1e-3, 1e-9)
    prob = toy_graph(TOY_READINGS[:1], sig_h=1e-9, zero_sigma=zs)
    cov, rows = toy_closed_form(1e-9, 0.01, zs, ["top"])
    post = fake_posterior([0.3, 0.0], cov[:2, :2], np.random.default_rng(2))
    res = sg.suggest(prob, post, n=1, rng=np.random.default_rng(3))
    assert res.success, res.message
    state = sg.linear_state(prob, post, cd.frame_model(prob.graph, ["top", "ramp"]))
    cand = res.candidates
    G = sg.candidate_jacobians(prob, cd.frame_model(prob.graph, ["top", "ramp"]), state, cand)
    s, _ = sg.score(sg.resolve_target(None, state), state.cov, G, np.full(len(cand), SIGMA ** 2))
    names = np.array(cand.names())
    assert np.max(np.abs(s[names == "top"])) < 1e-6
    assert np.min(s[names == "ramp"]) > 1.0          # u: 10 mm -> about 0.6 mm
    assert res.suggestions[0].artefact == "ramp"


def test_floors_and_stop_rule_messages_on_the_toy(toy):
    state, cand, cov, rows = toy["state"], toy["cand"], toy["cov"], toy["rows"]
    G = sg.candidate_jacobians(toy["prob"], toy["model"], state, cand)
    r = np.full(len(cand), SIGMA ** 2)
    tgt = sg.resolve_target(None, state)
    fl, shares, _ = sg.floors(tgt, state, G, r)
    # the limit: both measured combinations known exactly, the rest as uncertain as now
    U = np.stack([rows["top"], rows["ramp"]])
    exact = cov - cov @ U.T @ np.linalg.solve(U @ cov @ U.T, U @ cov)
    np.testing.assert_allclose(fl, np.sqrt(np.diag(exact)[:2]), rtol=2e-3)
    label = "the joint-zero uncertainty of arm 'toy'"
    assert shares[label][0] > 0.99                  # h's floor is the z joint zero's uncertainty
    rule = sg.stop_rule(tgt, state, G, r, target_std={"h": 0.5 * fl[0], "u": 2 * toy["post"].std[1]})
    h, u = rule.entries
    assert not h["reachable"] and h["message"].startswith(f"h cannot go below ~{fl[0] * 1e3:.2g} mm: {label}")
    assert "p3_zero" in h["message"] and "calibrate the robot first" in h["message"]
    assert u["reached"] and u["message"].endswith("reached")
    assert rule.stop                                # nothing left that touches can do
    between = 0.5 * (fl[1] + toy["post"].std[1])
    rule = sg.stop_rule(tgt, state, G, r, target_std={"u": between})
    assert not rule.stop and rule.entries[1]["reachable"] and rule.entries[1]["touches_to_target"] >= 1
    assert "more touch" in rule.entries[1]["message"]


def test_target_subsets_tcp_targets_and_bad_targets(toy):
    state = toy["state"]
    sub = sg.resolve_target(["u"], state)
    assert sub.labels == ["u"]
    # a predicted tool point that moves with h: its RMS std is h's std
    tcp = sg.TcpErrorTarget(lambda x: np.array([[0.1, 0.2, x[0]], [0.0, 0.0, x[0]]])).resolve(state)
    one = sg.resolve_target(["h"], state)
    h_std = one.quantities(one.row_var(state.cov))[0]
    assert tcp.quantities(tcp.row_var(state.cov))[0] == pytest.approx(np.sqrt(2 / 6) * h_std)
    with pytest.raises(KeyError, match="not among the unknowns"):
        sg.resolve_target(["sx"], state)
    with pytest.raises(ValueError, match="target_std"):
        sg.stop_rule(sub, state, np.zeros((1, 5)), np.ones(1), target_std=-1.0)


def test_untrusted_posterior_gives_a_failed_result(toy):
    bad = SolveResult(dict(toy["post"]), success=False, message="ESS collapse")
    res = sg.suggest(toy["prob"], bad)
    assert not res.success and "ESS collapse" in res.message and res.suggestions == []


# ---------------------------------------------------------------------- kinematics, batch vs single
def test_batched_frames_and_jacobian_against_single_fk():
    arm = cal.calibration_arm()
    rng = np.random.default_rng(4)
    q, d = rng.normal(0, 1, (7, 6)), rng.normal(0, 0.01, 6)
    _, T = cd.chain_frames(arm, q, d)
    np.testing.assert_allclose(T, np.stack([arm.fk(qi, d) for qi in q]), atol=1e-14)
    p, a, Jp, Ja, _, _ = cd.tip_jacobian(arm, q[0], d)
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6
        dT = (arm.fk(q[0] + e, d) - arm.fk(q[0] - e, d)) / 2e-6
        np.testing.assert_allclose(Jp[:, i], dT[:3, 3], atol=1e-8)
        np.testing.assert_allclose(Ja[:, i], dT[:3, 2], atol=1e-8)


def test_batched_probe_ik_matches_the_single_probe_ik():
    arm = cal.calibration_arm()
    targets, axes = [], []
    for f, pt in zip(cal.PAPER_FACES, cal.PAPER_POINTS):
        F2W, _ = cal.face_to_world(cal.TRUTH, f)
        targets.append(F2W[:3, :3] @ [pt[0], pt[1], 0.0] + F2W[:3, 3])
        axes.append(cal.probe_axis(f, F2W[:3, 2]))
    targets, axes = np.array(targets), np.array(axes)
    single = np.array([cal.solve_probe_ik(arm, p, a) for p, a in zip(targets, axes)])
    q, ok = cd.probe_ik(arm, targets, axes, cd.ik_starts(arm, targets, sg.RX90_STARTS)[0])
    assert ok.all()
    T = arm.fk(q)
    np.testing.assert_allclose(T[:, :3, 3], targets, atol=1e-9)
    np.testing.assert_allclose(T[:, :3, 2], axes, atol=1e-7)
    # the same elbow and shoulder (the roll about the probe may differ: a wrist flip is allowed)
    np.testing.assert_allclose(q[:, :3], single[:, :3], atol=1e-6)


# ---------------------------------------------------------------------- the paper's box
@pytest.fixture(scope="module")
def box(paper_contacts):
    prob = sg.calibration_problem(paper_contacts)
    post = solve(prob.graph, SolverOptions(seed=0), problem="paper_calibration")
    res = sg.suggest(prob, post, n=4, target_std={"x": 0.002, "sx": 1e-3}, rng=np.random.default_rng(5))
    return {"prob": prob, "post": post, "res": res}


def test_box_suggestions_are_reachable_and_on_the_artefact(box):
    res, post = box["res"], box["post"]
    assert res.success, res.message
    assert res.counts["on_artefact"] >= 500            # the >= 500 candidates of the speed goal
    arm = box["prob"].setup.arm
    lim = np.radians(170.0)
    for s in res.suggestions:
        for q in (s.q_contact, s.q_standoff):
            assert np.all(np.abs(q) <= lim + 1e-12)
        Tc, Ts = arm.fk(s.q_contact), arm.fk(s.q_standoff)
        np.testing.assert_allclose(Tc[:3, 3], s.point, atol=1e-8)
        np.testing.assert_allclose(Tc[:3, 2], s.axis, atol=1e-6)
        np.testing.assert_allclose(Ts[:3, 3], s.point - s.stand_off * s.axis, atol=1e-8)
        np.testing.assert_allclose(Ts[:3, :3], Tc[:3, :3], atol=1e-6)     # a straight approach
        assert s.stand_off >= 0.02 - 1e-12 and s.tilt <= math.radians(45) + 1e-9
        F2W, half = cal.face_to_world(post.x, s.artefact)
        local = np.linalg.inv(F2W) @ np.r_[s.point, 1.0]
        assert abs(local[2]) < 1e-9                                      # on the face plane at the MAP
        assert abs(local[0]) <= half[0] - 0.03 + 1e-9 and abs(local[1]) <= half[1] - 0.03 + 1e-9
        assert -s.axis @ F2W[:3, 2] >= math.cos(math.radians(45)) - 1e-9  # towards the face
        assert s.p_on_artefact >= 0.95
    d = json.loads(json.dumps(res.as_dict()))
    pose = d["suggestions"][0]["contact_pose"]
    from scipy.spatial.transform import Rotation
    np.testing.assert_allclose(Rotation.from_quat(pose["orientation"]).as_matrix(), res.suggestions[0].T_contact[:3, :3],
                               atol=1e-9)
    assert d["suggestions"][0]["joints"]["name"] == ["j1", "j2", "j3", "j4", "j5", "j6"]


def test_box_floor_of_the_position_is_the_joint_one_zero(box):
    res = box["res"]
    x = next(e for e in res.stop.entries if e["name"] == "x")
    # turning the box with joint 1 about the arm base is invisible to every touch: the
    # position keeps 0.01 rad x 0.49 m / sqrt(2) = 3.5 mm of uncertainty
    assert 3.2e-3 < x["floor"] < 3.8e-3
    assert not x["reachable"]
    assert x["message"].startswith("x cannot go below ~3.")
    assert "joint-zero uncertainty of arm 'arm' (j1_zero" in x["message"] and "calibrate the robot first" in x["message"]
    sx = next(e for e in res.stop.entries if e["name"] == "sx")
    assert sx["reachable"] and sx["floor"] < 0.5e-3 and not res.stop.stop
    first = res.suggestions[0]
    assert first.expected_std["sx"] < 0.5 * res.current_std["sx"]     # the plan leaves sx to gain


# ---------------------------------------------------------------------- the simulator
def test_simulator_kinematics_agree_with_the_model_and_touches_land_on_the_true_box():
    arm = cal.calibration_arm()
    rng = np.random.default_rng(6)
    d = rng.normal(0, 0.01, 6)
    for q in rng.normal(0, 1, (5, 6)):
        np.testing.assert_allclose(sim.Arm(d).fk(q), arm.fk(q, d), atol=1e-12)
    box = sim.Box(cal.TRUTH)
    F2W, _ = cal.face_to_world(cal.TRUTH, "+x")
    target = F2W[:3, :3] @ [0.02, 0.0, 0.0] + F2W[:3, 3]
    axis = cal.probe_axis("+x", F2W[:3, 2])
    q_c = cal.solve_probe_ik(arm, target, axis)
    prob = sg.calibration_problem([])
    c = cd.Candidates(artefacts=[], artefact=np.zeros(1, int), point=target[None], normal=F2W[None, :3, 2],
                      axis=axis[None], tilt=np.zeros(1), local=np.zeros((1, 3)), q_contact=q_c[None],
                      T_contact=arm.fk(q_c)[None])
    q_s, ok = cd.standoff_ik(arm, c, np.array([0.02]), prob.setup.options)
    assert ok[0]
    dists = []
    for _ in range(20):
        t = sim.touch(sim.Arm(d), box, q_s[0], rng)
        assert t.ok and t.face == "+x"
        tip = arm.fk(t.q, d)[:3, 3]
        dists.append(F2W[:3, 2] @ (tip - F2W[:3, 3]))
        assert 0.0 < t.travel < 0.045
    # contact distances are half-Gaussian (sigma 0.5 mm): mean sigma sqrt(2/pi), s.e. ~0.07 mm
    assert np.min(dists) >= 0 and abs(np.mean(dists) - SIGMA * math.sqrt(2 / math.pi)) < 0.25e-3
    far = sim.touch(sim.Arm(d), box, q_s[0] + np.array([0.3, 0, 0, 0, 0, 0]), rng, max_travel=0.02)
    assert not far.ok


# ---------------------------------------------------------------------- spheres and cylinders
def test_sphere_and_cylinder_candidates_lie_on_their_surfaces_and_are_reachable():
    from bayes_cad_ros.core.distributions import HalfGaussian
    from bayes_cad_ros.core.geometry import Cylinder, Sphere
    g = KinematicGraph("world")
    c = {n: g.add_unknown(n, Gaussian(m, 0.004)) for n, m in (("cx", 0.85), ("cy", -0.75), ("cz", 0.35))}
    g.attach("world", Sphere("ball", 0.05), Link("world/ball", pose={"tx": c["cx"], "ty": c["cy"], "tz": c["cz"]}))
    g.attach("world", Cylinder("post", 0.04, 0.25), Link("world/post", pose={"tx": 0.65, "ty": -1.0, "tz": 0.2}))
    arm = cal.calibration_arm()
    zeros = arm.declare_zeros(g)
    g.attach("world", "arm/base", Link("arm/base", pose=dict(zip(("tx", "ty", "tz"), arm.base[:3]))))
    opt = cd.CandidateOptions(spacing=0.025, margin=0.03, floor_z=0.0)
    prob = sg.TouchProblem(g, sg.TouchSetup(arm, zeros, HalfGaussian(SIGMA), opt, ik_starts=sg.RX90_STARTS))
    x = np.array([0.85, -0.75, 0.35])
    rng = np.random.default_rng(7)
    post = SolveResult(x=x, std=np.full(3, 0.004), names=["cx", "cy", "cz"], success=True,
                       samples=x + 0.004 * rng.standard_normal((300, 3)))
    res = sg.suggest(prob, post, n=3, rng=rng)
    assert res.success, res.message
    cand = res.candidates
    names = np.array(cand.names())
    assert {"ball", "post"} <= set(names)
    ball, post_ = names == "ball", names == "post"
    np.testing.assert_allclose(np.linalg.norm(cand.point[ball] - x, axis=1), 0.05, atol=1e-12)
    radial = cand.point[post_, :2] - [0.65, -1.0]
    np.testing.assert_allclose(np.linalg.norm(radial, axis=1), 0.04, atol=1e-12)
    assert np.all(np.abs(cand.point[post_, 2] - 0.2) <= 0.125 - 0.03 + 1e-12)
    cos_tilt = -np.sum(cand.axis * cand.normal, axis=1)
    assert np.all(cos_tilt >= math.cos(opt.max_tilt) - 1e-9)
    np.testing.assert_allclose(arm.fk(cand.q_contact)[:, :3, 3], cand.point, atol=1e-8)
    # the ball's centre is the only unknown and no contact is in yet: the touch reads
    # |tip - c| - r, so g = (-n, n . dtip/dzeros) and the update has a closed form
    first = res.suggestions[0]
    assert first.artefact == "ball"
    k = first.index
    n = cand.normal[k]
    Jz = np.stack([(arm.fk(cand.q_contact[k] + e)[:3, 3] - arm.fk(cand.q_contact[k] - e)[:3, 3]) / 2e-7
                   for e in 1e-7 * np.eye(6)], axis=1)
    gvec = np.concatenate([-n, n @ Jz])
    cov = np.diag([0.004 ** 2] * 3 + [cal.ZERO_SIGMA ** 2] * 6)
    var_c = (1 - 2 / math.pi) * SIGMA ** 2                      # the half-Gaussian's variance
    exact = cov - np.outer(cov @ gvec, cov @ gvec) / (var_c + gvec @ cov @ gvec)
    np.testing.assert_allclose([first.expected_std[v] for v in ("cx", "cy", "cz")], np.sqrt(np.diag(exact)[:3]),
                               rtol=1e-5)
