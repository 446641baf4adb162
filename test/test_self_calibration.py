"""Robot self-calibration (issue 11): one simulated arm end to end, artefacts, identifiability of zero_j6.

The simulator (bayes_cad_ros/benchmarks/sim_selfcal.py) is independent of the solver's code;
the bench runs the full protocol (20 arms x 40 contacts); here one arm with 20 contacts.
"""

import ast
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bayes_cad_ros.benchmarks import sim_selfcal as sim
from bayes_cad_ros.core.distributions import Gaussian
from bayes_cad_ros.core.expressions import Expr
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import self_calibration as sc
from bayes_cad_ros.problems.contacts import Contact

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_simulator_is_independent_of_the_solver():
    path = os.path.join(ROOT, "bayes_cad_ros", "benchmarks", "sim_selfcal.py")
    with open(path) as f:
        tree = ast.parse(f.read())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {("." * n.level) + (n.module or "") for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert imported <= {"math", "dataclasses", "numpy", "scipy.optimize"}, imported
    out = subprocess.run([sys.executable, "-c", "import sys, bayes_cad_ros.benchmarks.sim_selfcal; "
                          "print(sorted(m for m in sys.modules if m.startswith('bayes_cad_ros.')))"],
                         cwd=ROOT, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.replace("'", '"')) == ["bayes_cad_ros.benchmarks", "bayes_cad_ros.benchmarks.sim_selfcal"]


def test_model_and_simulator_agree_on_the_tip():
    """Two independent forward kinematics (textbook DH product; one graph link per joint)."""
    rng = np.random.default_rng(0)
    arm = sc.calibration_arm()
    for _ in range(5):
        truth = sim.draw_arm(rng)
        q = rng.uniform(-2.9, 2.9, (40, 6))
        x = np.array([truth.params()[n] for n in sc.NAMES])
        ref = np.array([sim.tip(qq, truth) for qq in q])
        assert np.max(np.abs(sc.predict_tips(arm, list(sc.NAMES), x, q) - ref)) < 1e-12


@pytest.fixture(scope="module")
def session():
    rng = np.random.default_rng(11)
    truth = sim.draw_arm(rng)
    contacts = sc.contacts_from_readings(sim.session(truth, rng, per_sphere=5))
    q_held, tips_held = sim.held_out(truth, rng, n=20)
    res, graph = sc.solve_self_calibration(contacts, sc.default_options(seed=0), tcp_grid=(3, 3, 2))
    return truth, contacts, q_held, tips_held, res, graph


def rms_mm(x, q, tips):
    err = sc.predict_tips(sc.calibration_arm(), list(sc.NAMES), x, q) - tips
    return 1e3 * float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def test_one_simulated_arm_is_calibrated(session):
    truth, contacts, q, tips, res, graph = session
    assert res.success and res.names == list(sc.NAMES)
    assert graph.complexity()["integration_dim"] == 12 and graph.complexity()["cycles"] == len(contacts) == 20
    xt = np.array([truth.params()[n] for n in sc.NAMES])
    nominal = rms_mm(np.array([sc.nominal_values()[n] for n in sc.NAMES]), q, tips)
    calibrated = rms_mm(res.x, q, tips)
    assert nominal > 2.0 and calibrated < 0.3 and calibrated < nominal / 10, (nominal, calibrated)
    # every unknown within 4 reported std of the truth (a 4-sigma miss has probability ~6e-5)
    assert np.all(np.abs(res.x - xt) <= 4 * res.std), (res.x - xt) / res.std


def test_zero_j6_is_reported_unobservable_and_keeps_its_prior(session):
    _, _, _, _, res, _ = session
    ident = res["identifiability"]
    assert ident["rank"] == 10 and ident["condition_number"] == float("inf")
    (weak,) = ident["weak_directions"]
    top = weak["parameters"][0]
    assert top["name"] == "zero_j6" and top["weight"] > 0.95
    assert weak["posterior_to_prior_std"] > 0.7 and "zero_j6" in weak["message"]
    j6 = res.names.index("zero_j6")
    assert res.std[j6] >= 0.5 * sc.ZERO_SIGMA
    assert any("zero_j6" in n for n in res.diagnostics["notes"])
    # the others are determined (a2, seen only through the arm's reach, least: ~0.3 with 20 contacts)
    ratios = {p["name"]: p["posterior_to_prior_std"] for p in ident["parameters"]}
    assert all(r < 0.5 for n, r in ratios.items() if n != "zero_j6"), ratios


def test_result_document_and_tcp_error_map(session):
    _, _, _, _, res, _ = session
    doc = json.loads(json.dumps(sc.result_document(res), allow_nan=False))        # strict JSON
    assert {"identifiability", "tcp_error_map", "parameters"} <= set(doc)
    assert doc["identifiability"]["condition_number"] is None                   # infinite: zero_j6
    tcp = doc["tcp_error_map"]
    assert len(tcp["points"]) == 18 and all(tcp["reachable"])
    # tool straight down, except at the far top corners (out of reach vertically): tilted outwards
    assert sum(t == 0.0 for t in tcp["tool_tilt_rad"]) >= 14 and max(tcp["tool_tilt_rad"]) <= math.radians(60)
    # predicted 95 % tip errors: tenths of a millimetre, far below the nominal model's millimetres (max
    # measured over solver seeds 0-2: 0.49 mm from the importance posterior, 0.53-0.54 from the slice
    # one with its differential-evolution sweeps, 0.43-0.52 before them, when its ESS was half)
    assert 0.0 < tcp["median_m"] <= tcp["max_m"] < 7e-4


def test_least_squares_baseline_on_the_same_arm(session):
    truth, contacts, q, tips, _, _ = session
    x, std, cost = sc.least_squares_fit(contacts)
    assert rms_mm(x, q, tips) < 0.5 and cost < 1e-6


def _touch_points(truth, rng, points, axes):
    """Readings of the true arm with its tip at ``points``, stylus along ``axes`` (tip to flange)."""
    out = []
    for p, u in zip(points, axes):
        q = sim.ik(truth, p, sim.frame_from_axis(-u, rng.uniform(-np.pi, np.pi)), rng)
        assert q is not None
        out.append(q)
    return out


def _cylinder_points(rng, centre, radius, n):
    """Points on the upper side of a cylinder whose axis is world x, and their normals."""
    phi = rng.uniform(-1.0, 1.0, n)
    s = rng.uniform(-0.1, 0.1, n)
    normals = np.stack([np.zeros(n), np.sin(phi), np.cos(phi)], axis=1)
    return np.asarray(centre) + np.stack([s, np.zeros(n), np.zeros(n)], axis=1) + radius * normals, normals


def test_planes_and_cylinders_are_artefacts_too():
    """Touches on a table (point-on-face) and a rod (point-on-cylinder) close their cycles exactly."""
    rng = np.random.default_rng(2)
    truth = sim.draw_arm(rng)
    table = np.column_stack([rng.uniform(0.45, 0.7, 4), rng.uniform(-0.3, 0.3, 4), np.full(4, 0.02)])
    rod, rod_n = _cylinder_points(rng, (0.55, -0.1, 0.2), 0.02, 4)
    tilt = [sim.frame_from_axis(n, 0.0) @ [math.sin(0.3), 0.0, math.cos(0.3)] for n in [(0, 0, 1)] * 4 + list(rod_n)]
    q = _touch_points(truth, rng, np.concatenate([table, rod]), tilt)
    contacts = sc.contacts_from_readings([("table", qq) for qq in q[:4]] + [("rod", qq) for qq in q[4:]])

    def artefacts(g):
        return {"table": sc.add_plane(g, "table", {"tz": 0.02}), "rod": sc.add_cylinder(
            g, "rod", {"tx": 0.55, "ty": -0.1, "tz": 0.2, "ry": math.pi / 2}, radius=0.02, length=0.3)}
    g = sc.build_graph(contacts, spheres={}, extra_artefacts=artefacts)
    kinds = sorted(lk.relation.kind for lk in g.compile().closing)
    assert kinds == ["point_on_cylinder"] * 4 + ["point_on_face"] * 4
    m = Model(g)
    x = np.array([[truth.params()[n] for n in m.x_names]])
    feats, _ = m.gauss_features(x, np.zeros((1, 1, 0)), 0.0)
    assert np.max(np.abs(feats)) < 1e-9
    assert np.max(np.abs(m.gauss_features(x * 0 + [sc.nominal_values()[n] for n in m.x_names],
                                          np.zeros((1, 1, 0)), 0.0)[0])) > 1e-4
    with pytest.raises(KeyError, match="unknown artefact 'ball'"):
        sc.build_graph([Contact("ball", list(contacts[0].joint_names), q[0])], spheres={}, extra_artefacts=artefacts)


def test_a_cylinders_axis_and_radius_are_calibrated_from_touches():
    """Part calibration with the same relations: unknown rod axis height/offset and radius, known arm."""
    rng = np.random.default_rng(3)
    nominal = sim.nominal_arm()
    true = {"rod_y": -0.1 + 0.0007, "rod_z": 0.2 - 0.0004, "rod_r": 0.02 + 0.0003}
    pts, normals = _cylinder_points(rng, (0.55, true["rod_y"], true["rod_z"]), true["rod_r"], 10)
    pts = pts + rng.normal(0.0, sc.CONTACT_SIGMA, (10, 1)) * normals
    q = _touch_points(nominal, rng, pts, normals)
    arm = sc.calibration_arm(zero_names=(None,) * 6, a2=0.45, d4=0.45, tool=(0, 0, 0.1, 0, 0, 0))

    def artefacts(g):
        for n, mu in (("rod_y", -0.1), ("rod_z", 0.2), ("rod_r", 0.02)):
            g.add_unknown(n, Gaussian(mu, 0.002))
        return {"rod": sc.add_cylinder(g, "rod", {"tx": 0.55, "ty": "rod_y", "tz": "rod_z", "ry": math.pi / 2},
                                       radius=Expr.of("rod_r"), length=0.3)}
    g = sc.build_graph(sc.contacts_from_readings([("rod", qq) for qq in q]), arm=arm, spheres={},
                       extra_artefacts=artefacts)
    res = solve(g, SolverOptions(seed=0))
    xt = np.array([true[n] for n in res.names])
    assert np.all(np.abs(res.x - xt) <= 4 * res.std) and np.all(res.std < 2e-4), ((res.x - xt) * 1e3, res.std * 1e3)


def test_yaml_scene_states_the_python_problem(repo_root):
    """The shipped scene has the issue's exact geometry (test_selfcal_scene.py: it loads to the same objective)."""
    import yaml
    from bayes_cad_ros.core.robots import RX90_DH
    from bayes_cad_ros.scene.exprs import parse_expr
    with open(os.path.join(repo_root, "config", "scenes", "rx90_self_calibration.yaml")) as f:
        d = yaml.safe_load(f)
    for n in sc.NAMES:
        prior = d["unknowns"][n]["prior"]
        assert prior["type"] == "gaussian" and d["unknowns"][n]["unit"] == sc.UNITS[n]
        assert (prior["mu"], prior["sigma"]) == (sc.PRIORS[n].mu, sc.PRIORS[n].sigma)
    assert set(d["unknowns"]) == set(sc.NAMES)
    for name, centre in sc.SPHERES.items():
        assert d["entities"][name] == {"type": "sphere", "radius": sc.SPHERE_RADIUS}
        for axis, c in zip("xyz", centre):
            assert d["free"][f"{name}_{axis}"]["prior"] == {"type": "gaussian", "mu": c, "sigma": sc.CENTRE_SIGMA}
        assert d["links"][f"{name}/place"] == {"parent": "world", "child": name,
                                               "pose": {f"t{a}": f"{name}_{a}" for a in "xyz"}}
    arm = sc.calibration_arm()
    for row, joint, (dd, a, alpha, off) in zip(d["robots"]["arm"]["dh"]["joints"], arm.joints, RX90_DH):
        assert row["name"] == joint.name
        assert parse_expr(str(row["offset"])) == joint.offset_expr
        for key, nominal in (("d", dd), ("a", a), ("alpha", alpha)):
            assert parse_expr(str(row[key])).evaluate(sc.nominal_values()) == pytest.approx(nominal, abs=1e-15)
    assert d["robots"]["arm"]["tool"] == {"tx": "tool_tx", "ty": "tool_ty", "tz": "tool_tz"}
    law = d["measurements"]["contacts"]["distribution"]["distance"]
    assert (law["mu"], law["sigma"]) == (0.0, sc.CONTACT_SIGMA)
    assert d["measurements"]["contacts"]["artefacts"] == list(sc.SPHERES)
    assert d["problem"]["tcp_error_map"]["volume"] == [list(v) for v in sc.VOLUME]
    assert SolverOptions.from_dict(d["solver"]) == sc.default_options(seed=d["solver"]["seed"])
