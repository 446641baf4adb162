"""Self-calibration from a scene file (issue 11's shell): loader, command line, URDF export, render, node.

The contacts are msg_examples/rx90_selfcal_contacts_small.yaml (12 contacts of one arm simulated by
bayes_cad_ros/benchmarks/sim_selfcal.py, independent of the solver; tools/make_selfcal_contacts.py),
the truth beside them in rx90_selfcal_truth.yaml.  One command-line solve is shared by the export,
render and node tests (the node must give the same MAP with the same seed).
"""

import json
import math
import os

import numpy as np
import pytest
import yaml

from bayes_cad_ros.benchmarks import sim_selfcal as sim
from bayes_cad_ros.core.distributions import Gaussian
from bayes_cad_ros.core.expressions import Expr
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import self_calibration as sc
from bayes_cad_ros.problems.contacts import load_contacts_yaml
from bayes_cad_ros.scene.loader import load_scene
from bayes_cad_ros.scene.schema import SceneError
from bayes_cad_ros.scene.urdf import chain_from_urdf
from cli_helpers import run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "config", "scenes", "rx90_self_calibration.yaml")
CONTACTS = os.path.join(ROOT, "msg_examples", "rx90_selfcal_contacts_small.yaml")


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


@pytest.fixture(scope="module")
def contacts():
    return load_contacts_yaml(CONTACTS)


@pytest.fixture(scope="module")
def truth():
    with open(os.path.join(ROOT, "msg_examples", "rx90_selfcal_truth.yaml")) as f:
        return yaml.safe_load(f)["parameters"]


def test_yaml_scene_gives_the_objective_of_the_python_graph(scene, contacts, truth):
    g_yaml, g_py = scene.graph(contacts), sc.build_graph(contacts)
    assert g_yaml.complexity() == g_py.complexity()
    assert g_yaml.complexity()["integration_dim"] == 12            # sphere centres only: no joint-zero variables
    m_yaml, m_py = Model(g_yaml), Model(g_py)
    assert m_yaml.x_names == m_py.x_names == list(sc.NAMES) and m_yaml.l_names == m_py.l_names
    x0 = np.array([truth[n] for n in sc.NAMES])
    X = x0 + np.random.default_rng(0).normal(0.0, [2e-4] * 6 + [1e-4] * 5, (20, 11))
    for mode in ("prior", "laplace"):
        a = Objective(m_yaml, np.random.default_rng(4), n_samples=64, sampler=mode)(X).log_value
        b = Objective(m_py, np.random.default_rng(4), n_samples=64, sampler=mode)(X).log_value
        assert np.all(np.isfinite(a)) and np.array_equal(a, b)
    assert scene.problem.kind == "self_calibration" and scene.problem.robot == "arm"
    assert scene.problem.tcp_error_map.shape == (4, 4, 3) and not scene.robots["arm"].zeros


def _mutate(path, value):
    with open(SCENE) as f:
        d = yaml.safe_load(f)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is None:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return yaml.safe_dump(d)


@pytest.mark.parametrize("path,value,message", [
    (("robots", "arm", "joint_zeros"), {"j1": {"type": "gaussian", "sigma": 0.01}},
     "robots.arm.joint_zeros: expected no per-joint zero laws with 'joint_zero: none'"),
    (("robots", "arm", "tool"), {"tz": "tool_len"}, "robots.arm.tool.tz: expected variables declared"),
    (("robots", "arm", "dh", "joints", 1, "a"), "a2*d4", "joints.1.a: expected an affine expression"),
    (("robots", "arm", "joints"), "unknown", "robots.arm.joints: expected 'joints: measured' for a robot whose"),
    (("robots", "arm", "offsets"), {"j1": "zero_j1"}, "robots.arm.offsets: expected the offsets in the dh rows"),
    (("measurements", "contacts", "artefacts"), ["sphere_a", "sphere_q"],
     "artefacts.1: expected a face, sphere or cylinder entity"),
    (("measurements", "contacts", "faces"), ["sphere_a"], "expected exactly one of 'artefacts'"),
    (("measurements", "contacts", "distribution"), {"tz": {"type": "gaussian", "sigma": 1e-4}},
     "distribution.tz: expected the law 'distance' (radial distance to a sphere or cylinder)"),
    (("problem", "robot"), "other", "problem.robot: expected the measuring robot 'arm'"),
    (("problem", "tcp_error_map", "volume", 0), [0.7, 0.4], "tcp_error_map.volume.0: expected [low, high] with low < high"),
    (("problem", "tcp_error_map", "level"), 1.5, "problem.tcp_error_map.level: expected a quantile level in (0, 1)"),
    (("problem", "kind"), "calibration", "problem.robot: expected no key 'robot' for a calibration problem"),
])
def test_bad_self_calibration_keys_name_the_key_path(path, value, message):
    with pytest.raises(SceneError) as err:
        load_scene(text=_mutate(path, value), label="bad.yaml")
    assert str(err.value).startswith("bad.yaml: ") and message in str(err.value), str(err.value)


def test_a_self_calibration_needs_kinematics_of_unknowns():
    d = yaml.safe_load(_mutate(("robots", "arm", "tool"), {"tz": 0.1}))
    d["robots"]["arm"]["dh"]["joints"] = [{"name": f"j{i + 1}", "d": dd, "a": a, "alpha": al, "offset": o}
                                          for i, (dd, a, al, o) in enumerate(sc.RX90_DH)]
    with pytest.raises(SceneError, match="problem.robot: expected a robot whose kinematics depend on unknowns"):
        load_scene(text=yaml.safe_dump(d), label="bad.yaml")


# ---------------------------------------------------------------------- part calibration: planes and cylinders
PART_SCENE = """
scene: {name: rod_calibration, root: world}
unknowns:                        # a rod's axis height/offset and radius from touches (and one table touch)
  rod_y: {prior: {type: gaussian, mu: -0.1, sigma: 0.002}, unit: m}
  rod_z: {prior: {type: gaussian, mu: 0.2, sigma: 0.002}, unit: m}
  rod_r: {prior: {type: gaussian, mu: 0.02, sigma: 0.002}, unit: m}
robots:
  arm:
    dh:
      joints:
        - {name: j1, d: 0.42, alpha: -pi/2}
        - {name: j2, a: 0.45, offset: -pi/2}
        - {name: j3, alpha: pi/2, offset: pi/2}
        - {name: j4, d: 0.45, alpha: -pi/2}
        - {name: j5, alpha: pi/2}
        - {name: j6, d: 0.085}
    tool: {tz: 0.1}
    joint_zero: none             # a calibrated arm, taken as exact
entities:
  rod: {type: cylinder, radius: rod_r, length: 0.3}
  table: {type: face, rectangle: [1.0, 1.0]}
links:
  rod/place: {parent: world, child: rod, pose: {tx: 0.55, ty: rod_y, tz: rod_z, ry: pi/2}}
  table/place: {parent: world, child: table, pose: {tz: 0.02}}
measurements:
  contacts:
    kind: touch_probe
    robot: arm
    artefacts: [rod, table]
    distribution:
      distance: {type: gaussian, mu: 0.0, sigma: 0.00005}
      tz: {type: gaussian, mu: 0.0, sigma: 0.00005}
problem: {kind: calibration}
"""


def _rod_contacts(true, n=10):
    """Touches of the nominal arm on the rod's upper side (axis world x) and two on the table."""
    rng = np.random.default_rng(3)
    arm = sim.nominal_arm()
    phi = rng.uniform(-1.0, 1.0, n)
    normals = np.stack([np.zeros(n), np.sin(phi), np.cos(phi)], axis=1)
    along = np.stack([rng.uniform(-0.1, 0.1, n), np.zeros(n), np.zeros(n)], axis=1)
    pts = np.array([0.55, true["rod_y"], true["rod_z"]]) + along + (true["rod_r"] + rng.normal(0, 5e-5, (n, 1))) * normals
    pts = np.concatenate([pts, [[0.5, 0.2, 0.02], [0.6, -0.3, 0.02]]])
    normals = np.concatenate([normals, [[0.0, 0.0, 1.0]] * 2])
    readings = []
    for k, (p, u) in enumerate(zip(pts, normals)):
        q = sim.ik(arm, p, sim.frame_from_axis(-u, rng.uniform(-np.pi, np.pi)), rng)
        assert q is not None
        readings.append(("rod" if k < n else "table", q))
    return sc.contacts_from_readings(readings)


def test_part_calibration_scene_touches_a_cylinder_and_a_plane():
    """The same relations serve part calibration: a rod's axis and radius from a scene file."""
    true = {"rod_y": -0.1 + 0.0007, "rod_z": 0.2 - 0.0004, "rod_r": 0.02 + 0.0003}
    contacts = _rod_contacts(true)
    scene = load_scene(text=PART_SCENE, label="rod.yaml")
    g = scene.graph(contacts)
    kinds = sorted(lk.relation.kind for lk in g.compile().closing)
    assert kinds == ["point_on_cylinder"] * 10 + ["point_on_face"] * 2

    def artefacts(graph):
        for n in ("rod_y", "rod_z", "rod_r"):
            graph.add_unknown(n, scene.unknowns[[u.name for u in scene.unknowns].index(n)].prior)
        return {"rod": sc.add_cylinder(graph, "rod", {"tx": 0.55, "ty": "rod_y", "tz": "rod_z", "ry": math.pi / 2},
                                       radius=Expr.of("rod_r"), length=0.3),
                "table": sc.add_plane(graph, "table", {"tz": 0.02})}
    arm = sc.calibration_arm(zero_names=(None,) * 6, a2=0.45, d4=0.45, tool=(0, 0, 0.1, 0, 0, 0))
    laws = {"rod": Gaussian(0.0, 5e-5), "table": Gaussian(0.0, 5e-5)}
    g_py = sc.build_graph(contacts, arm=arm, spheres={}, extra_artefacts=artefacts, laws=laws)
    m, m_py = Model(g), Model(g_py)
    X = np.array([[true[n] for n in m.x_names]]) + np.random.default_rng(1).normal(0, 2e-4, (10, 3))
    a = Objective(m, np.random.default_rng(0), n_samples=8)(X).log_value
    b = Objective(m_py, np.random.default_rng(0), n_samples=8)(X).log_value
    np.testing.assert_allclose(a, b, rtol=1e-12)
    res = solve(g, SolverOptions(seed=0))
    xt = np.array([true[n] for n in res.names])
    assert np.all(np.abs(res.x - xt) <= 4 * res.std) and np.all(res.std < 2e-4), ((res.x - xt) * 1e3, res.std * 1e3)


# ---------------------------------------------------------------------- a URDF robot with unknowns
def urdf_scene_text():
    with open(os.path.join(ROOT, "config", "urdf", "rx90.urdf")) as f:
        xml = f.read()
    with open(SCENE) as f:
        d = yaml.safe_load(f)
    arm = d["robots"]["arm"]
    arm.pop("dh")
    arm["urdf"] = {"xml": xml, "base_link": "base_link", "tip_link": "flange"}
    arm["offsets"] = {f"j{i}": f"zero_j{i}" for i in range(1, 7)}
    for n in ("a2", "d4"):                 # a URDF robot's link lengths are not unknowns here
        d["unknowns"].pop(n)
    d["problem"]["export"] = {"tool_link": "probe_tip"}
    return yaml.safe_dump(d), xml


def test_urdf_robot_with_unknown_zeros_and_tool_and_its_export(tmp_path):
    from bayes_cad_ros.api import export_urdf
    text, xml = urdf_scene_text()
    scene = load_scene(text=text, label="urdf_selfcal.yaml")
    chain = scene.robots["arm"].chain
    names = [n for n in sc.NAMES if n not in ("a2", "d4")]
    assert chain.variables() == set(names) and scene.robots["arm"].urdf.tip_link == "flange"
    dh = sc.calibration_arm(a2=0.45, d4=0.45)
    rng = np.random.default_rng(5)
    q = rng.uniform(-2.9, 2.9, (300, 6))
    values = {n: float(sc.PRIORS[n].moments()[0] + 3 * np.sqrt(sc.PRIORS[n].moments()[1]) * rng.standard_normal())
              for n in names}
    assert np.max(np.abs(chain.fk(q, values=values) - dh.fk(q, values=values))) < 1e-9
    doc = {"problem": "rx90_self_calibration", "success": True, "message": "ok",
           "parameters": [{"name": n, "unit": sc.UNITS[n], "map": v, "std": 1e-5, "ci95": [v - 2e-5, v + 2e-5]}
                          for n, v in values.items()]}
    urdf, cal = export_urdf(scene, doc, str(tmp_path / "rx90_calibrated.urdf"))
    with open(urdf) as f:
        out = f.read()
    assert "Staubli RX90 kinematics" in out                      # the source file, corrected
    back = chain_from_urdf(out, "back", base_link="base_link", tip_link="probe_tip")
    assert np.max(np.abs(back.fk(q) - chain.fk(q, values=values))) < 1e-9
    assert os.path.basename(cal) == "calibration.yaml"


# ---------------------------------------------------------------------- command line, export, render
def run(*args):
    return run_cli(*args, timeout=600)


@pytest.fixture(scope="module")
def cli_solve(tmp_path_factory):
    out_json = tmp_path_factory.mktemp("selfcal") / "r.json"
    out = run("solve", SCENE, "--contacts", CONTACTS, "--json", str(out_json), "--quiet")
    assert out.returncode == 0, out.stderr
    with open(out_json) as f:
        return out.stdout, json.load(f), str(out_json)


def test_command_line_solves_the_scene_end_to_end(cli_solve, truth):
    stdout, doc, _ = cli_solve
    assert doc["success"] and doc["problem"] == "rx90_self_calibration" and doc["contacts"] == 12
    p = {q["name"]: q for q in doc["parameters"]}
    for n in sc.NAMES:                    # every unknown within 4 reported std of the simulated truth
        assert abs(p[n]["map"] - truth[n]) <= 4 * p[n]["std"], (n, p[n], truth[n])
    assert p["zero_j6"]["std"] >= 0.5 * sc.ZERO_SIGMA
    ident = doc["identifiability"]
    assert ident["condition_number"] is None and ident["rank"] == 10            # infinite: written as null
    (weak,) = ident["weak_directions"]
    assert weak["parameters"][0]["name"] == "zero_j6" and weak["posterior_to_prior_std"] > 0.7
    assert any("zero_j6" in n for n in doc["diagnostics"]["notes"])
    tcp = doc["tcp_error_map"]
    assert len(tcp["points"]) == 48 and tcp["level"] == 0.95 and 0.0 < tcp["median_m"] <= tcp["max_m"] < 2e-3
    assert "identifiability: rank 10 of 11, condition number inf" in stdout and "weak: direction 10 [zero_j6" in stdout
    assert "predicted 95 % tip error over the working volume (48 points" in stdout


def test_export_urdf_fk_equals_the_calibrated_model(cli_solve, scene, tmp_path, capsys):
    from bayes_cad_ros import cli
    _, doc, path = cli_solve
    urdf = tmp_path / "calibrated.urdf"
    assert cli.main(["export-urdf", SCENE, "--result", path, "-o", str(urdf)]) == 0
    assert "calibration.yaml" in capsys.readouterr().out
    values = {p["name"]: p["map"] for p in doc["parameters"]}
    back = chain_from_urdf(urdf.read_text(), "back", base_link="base_link", tip_link="tool")
    q = np.random.default_rng(7).uniform(-2.9, 2.9, (500, 6))
    assert np.max(np.abs(back.fk(q) - scene.robots["arm"].chain.fk(q, values=values))) < 1e-9
    cal = yaml.safe_load((tmp_path / "calibration.yaml").read_text())
    assert cal["parameters"]["a2"]["value"] == values["a2"] and cal["success"] is True
    assert "zero_j6" in cal["identifiability"]["weak_directions"][0]
    bad = dict(doc, success=False, message="posterior ESS collapsed")
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    assert cli.main(["export-urdf", SCENE, "--result", str(tmp_path / "bad.json"), "-o", str(urdf)]) == 2
    assert "cannot be trusted" in capsys.readouterr().err
    other = os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml")
    assert cli.main(["export-urdf", other, "--result", path, "-o", str(urdf)]) == 2
    assert "only a self_calibration scene" in capsys.readouterr().err


def test_render_draws_the_tcp_error_map(cli_solve, scene, contacts, tmp_path):
    import matplotlib.image
    from bayes_cad_ros.render import render
    _, doc, _ = cli_solve
    out = render(scene, scene.graph(contacts), [doc], str(tmp_path / "r.png"), n_ghosts=5, contacts=contacts)
    img = matplotlib.image.imread(out)
    assert img.shape[1] == 2 * img.shape[0] * 8 // 6              # two panels: the scene and the TCP map
    right = img[:, img.shape[1] // 2:, :3]
    # the TCP panel holds coloured (viridis) points, not only the grey axes
    assert np.sum(np.ptp(right, axis=-1) > 0.3) > 500


# ---------------------------------------------------------------------- the node
@pytest.mark.ros
def test_the_node_runs_a_self_calibration_like_any_scene(cli_solve, contacts, tmp_path):
    """Contacts in, ~/solve, latched ~/result with the identifiability report; the calibrated URDF written."""
    from ros_helpers import Client, NodeProcess, contact_msg, isolated_env, pick_domain, ros_context
    from std_msgs.msg import String
    _, cli_doc, _ = cli_solve
    env = isolated_env(pick_domain())
    with ros_context(env):
        proc = NodeProcess(env, str(tmp_path), {"scene_file": SCENE, "recording_path": str(tmp_path / "s.mcap"),
                                                "calibration_output": str(tmp_path / "cal")})
        client = Client()
        try:
            assert client.wait_for_services(30), proc.log()
            assert client.wait_for_subscribers(client.pub_contacts, timeout=20)
            for c in contacts:
                client.pub_contacts.publish(contact_msg(c))
            assert client.wait_for(lambda: json.loads(client.call("status").message)["contacts_accepted"] == 12,
                                   20), proc.log()
            r = client.call("solve", timeout=300)
            assert r.success, r.message
            doc = json.loads(r.message)
            # same seed, same contacts: the command line's answer
            assert [p["map"] for p in doc["parameters"]] == [p["map"] for p in cli_doc["parameters"]]
            assert doc["identifiability"] == cli_doc["identifiability"]
            assert doc["tcp_error_map"]["error_m"] == cli_doc["tcp_error_map"]["error_m"]
            latched = client.subscribe(String, "/bayes_cad_node/result")
            assert client.wait_for(lambda: len(latched) > 0, 20)
            assert json.loads(latched[-1].data)["identifiability"]["weak_directions"][0]["parameters"][0]["name"] == \
                "zero_j6"
            urdf = tmp_path / "cal" / "rx90_self_calibration_calibrated.urdf"
            assert client.wait_for(lambda: (tmp_path / "cal" / "calibration.yaml").exists(), 20), proc.log()
            cal = yaml.safe_load((tmp_path / "cal" / "calibration.yaml").read_text())
            assert cal["parameters"]["d4"]["value"] == doc["parameters"][sc.NAMES.index("d4")]["map"]
            assert urdf.exists() and "calibrated URDF written" in proc.log()
            assert "markers:" not in proc.log()                      # the display of a symbolic probe works
        finally:
            client.close()
            assert proc.stop() == 0, proc.log()
