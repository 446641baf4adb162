"""Scene files: the paper's examples as YAML, URDF and DH robots, and bad input."""

import os
import pickle
from dataclasses import fields

import numpy as np
import pytest
import yaml

from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective
from bayes_cad_ros.core.robots import rx90
from bayes_cad_ros.errors import BayesCadError
from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.problems.contacts import ContactError, Rejected, Rejection, screen_contacts
from bayes_cad_ros.scene.exprs import ExprSyntaxError, parse_expr
from bayes_cad_ros.scene.loader import load_scene
from bayes_cad_ros.scene.schema import SceneError
from bayes_cad_ros.scene.urdf import chain_from_urdf


@pytest.fixture(scope="module")
def scene_path(repo_root):
    return os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml")


@pytest.fixture(scope="module")
def scene_dict(scene_path):
    with open(scene_path) as f:
        return yaml.safe_load(f)


def test_yaml_scene_builds_the_same_graph_as_python(scene_path, paper_contacts, truth):
    sc = load_scene(scene_path)
    g_yaml = sc.graph(paper_contacts)
    g_py = cal.build_graph(paper_contacts)
    assert g_yaml.complexity() == g_py.complexity()
    m_yaml, m_py = Model(g_yaml), Model(g_py)
    assert m_yaml.x_names == m_py.x_names and m_yaml.l_names == m_py.l_names
    X = truth + np.random.default_rng(0).normal(0, [0.002, 0.002, 0.005, 0.002, 0.001, 0.001], (30, 6))
    for mode in ("prior", "laplace"):
        a = Objective(m_yaml, np.random.default_rng(4), n_samples=64, sampler=mode)(X).log_value
        b = Objective(m_py, np.random.default_rng(4), n_samples=64, sampler=mode)(X).log_value
        assert np.array_equal(np.isfinite(a), np.isfinite(b))
        np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(b)], rtol=1e-9, atol=1e-9)


def test_urdf_and_dh_arms_agree(repo_root):
    with open(os.path.join(repo_root, "config", "urdf", "rx90.urdf")) as f:
        xml = f.read()
    dh = rx90(tool=(0, 0, 0.1, 0, 0, 0))
    urdf = chain_from_urdf(xml, "rx90", base_link="base_link", tip_link="flange", tool=(0, 0, 0.1, 0, 0, 0))
    rng = np.random.default_rng(0)
    q = rng.uniform(-2.9, 2.9, (500, 6))
    d = rng.normal(0, 0.01, (500, 6))
    assert np.max(np.abs(dh.fk(q, d)[:, :3, 3] - urdf.fk(q, d)[:, :3, 3])) < 1e-9
    assert np.max(np.abs(dh.fk(q, d) - urdf.fk(q, d))) < 1e-9
    np.testing.assert_allclose([j.limits for j in urdf.joints], [j.limits for j in dh.joints])


URDF_MIXED = """<robot name="m">
  <link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <joint name="r" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.1 0 0.2" rpy="0.1 0.2 0.3"/><axis xyz="1 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="p" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0 0.3 0" rpy="0 0 0.5"/><axis xyz="0 1 0"/><limit lower="0" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="f" type="fixed"><parent link="c"/><child link="d"/><origin xyz="0 0 0.1" rpy="0 0.3 0"/></joint>
</robot>"""


def test_urdf_revolute_prismatic_fixed_with_any_axis():
    from scipy.spatial.transform import Rotation
    chain = chain_from_urdf(URDF_MIXED, "m", base_link="a", tip_link="d")
    assert [j.kind for j in chain.all_joints] == ["revolute", "prismatic", "fixed"]
    q = np.array([0.4, 0.2])

    def T(xyz, rpy):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
        M[:3, 3] = xyz
        return M
    ax = np.array([1, 1, 0]) / np.sqrt(2)
    R = np.eye(4)
    R[:3, :3] = Rotation.from_rotvec(ax * q[0]).as_matrix()
    P = np.eye(4)
    P[:3, 3] = [0, q[1], 0]
    ref = T([0.1, 0, 0.2], [0.1, 0.2, 0.3]) @ R @ T([0, 0.3, 0], [0, 0, 0.5]) @ P @ T([0, 0, 0.1], [0, 0.3, 0])
    np.testing.assert_allclose(chain.fk(q), ref, atol=1e-12)


def test_robot_from_urdf_string_in_a_scene(repo_root, scene_dict, tmp_path):
    with open(os.path.join(repo_root, "config", "urdf", "rx90.urdf")) as f:
        xml = f.read()
    d = dict(scene_dict)
    arm = dict(d["robots"]["arm"])
    arm.pop("dh")
    arm["urdf"] = {"xml": xml, "base_link": "base_link", "tip_link": "flange"}
    d["robots"] = {"arm": arm}
    sc = load_scene(text=yaml.safe_dump(d), label="urdf_scene.yaml")
    assert sc.robots["arm"].chain.joint_names == ["j1", "j2", "j3", "j4", "j5", "j6"]
    assert sc.check()["integration_dim"] == 6


def test_expression_parser_is_affine_and_safe():
    assert parse_expr("0.5*sx") == parse_expr("sx/2")
    e = parse_expr("-(x - 2*y)/4 + pi")
    assert e.coefs == {"x": -0.25, "y": 0.5} and e.const == pytest.approx(np.pi)
    for bad in ("x*y", "__import__('os')", "1/x", "2**3", "x +", ""):
        with pytest.raises(ExprSyntaxError):
            parse_expr(bad)


def mutate(d, path, value):
    d = yaml.safe_load(yaml.safe_dump(d))
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


DELETE = object()
BAD = [
    (("unknowns", "x", "colour"), "red", r"unknowns\.x\.colour: expected no key 'colour'"),
    (("links", "box_on_table", "parent"), DELETE, r"links\.box_on_table\.parent: expected a required key 'parent'"),
    (("unknowns", "x", "prior", "low"), "low", r"unknowns\.x\.prior\.low: expected a number"),
    (("links", "box_on_table", "pose"), [1, 2, 3], r"links\.box_on_table\.pose: expected a list of 6"),
    (("links", "box/top", "parent"), "boxx", r"links\.box/top\.parent: expected a known frame.*unknown frame 'boxx'"),
    (("measurements", "contacts", "faces"), ["+x", "bottom"], r"measurements\.contacts\.faces\.1: expected a face entity"),
    (("measurements", "contacts", "distribution", "tz", "sigma"), -0.0005,
     r"measurements\.contacts\.distribution\.tz\.sigma: expected a positive number"),
    (("links", "box_on_table", "pose", "tx"), "x*y", r"links\.box_on_table\.pose\.tx: expected an affine expression"),
    (("links", "box_on_table", "pose", "tx"), "q9", r"links\.box_on_table\.pose\.tx:.*unknown variable 'q9'"),
    (("robots", "arm", "urdf"), {"xml": "<robot><link"}, r"robots\.arm: expected exactly one of 'dh' or 'urdf'"),
    (("solver", "ga"), {"popsize": 3}, r"solver\.ga: unknown option"),
]


@pytest.mark.parametrize("path,value,message", BAD, ids=[".".join(b[0]) for b in BAD])
def test_bad_scenes_name_the_file_and_key_path(scene_dict, path, value, message):
    d = mutate(scene_dict, path, value)
    with pytest.raises(SceneError, match=r"^bad\.yaml: " + message):
        load_scene(text=yaml.safe_dump(d), label="bad.yaml")


def test_bad_links_status_and_cycles(scene_dict):
    d = mutate(scene_dict, ("links", "box_on_table"),
               {"parent": "world", "child": "box", "status": "XXF", "values": [0, 0, 0]})
    with pytest.raises(SceneError, match=r"links\.box_on_table\.status: expected six letters .*3 entries"):
        load_scene(text=yaml.safe_dump(d), label="bad.yaml")
    d = mutate(scene_dict, ("links", "loop"), {"parent": "box", "child": "world", "pose": {"tx": "x"}})
    with pytest.raises(SceneError, match=r"bad\.yaml: links\.(loop|box_on_table): .*cannot be closed"):
        load_scene(text=yaml.safe_dump(d), label="bad.yaml")


def test_bad_urdf_and_unreadable_files(scene_dict, tmp_path):
    d = mutate(scene_dict, ("robots", "arm"), {"urdf": {"xml": "<robot name='x'><link name='a'"}})
    with pytest.raises(SceneError, match=r"robots\.arm\.urdf: expected a URDF with a serial chain.*does not parse"):
        load_scene(text=yaml.safe_dump(d), label="bad.yaml")
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(str(tmp_path / "missing.yaml"))
    with pytest.raises(SceneError, match=r"not valid YAML at line \d+, column \d+"):
        load_scene(text="links:\n  a: [1, 2\n", label="bad.yaml")
    with pytest.raises(SceneError, match=r"\(top level\): expected a mapping"):
        load_scene(text="- 1\n- 2\n", label="bad.yaml")


def test_yaml_is_loaded_safely(tmp_path):
    evil = "links: !!python/object/apply:os.system ['echo pwned > %s']\n" % (tmp_path / "x")
    with pytest.raises(SceneError, match="not valid YAML"):
        load_scene(text=evil, label="evil.yaml")
    assert not (tmp_path / "x").exists()


def test_contacts_are_validated_against_the_scene(scene_path, paper_contacts):
    sc = load_scene(scene_path)
    v = sc.validator
    c = paper_contacts[0]
    cases = [
        (type(c)("bottom", c.joint_names, c.positions), Rejection.UNKNOWN_FACE, "unknown face 'bottom'"),
        (type(c)("+x", c.joint_names[:5], c.positions[:5]), Rejection.MISSING_JOINT, "missing joints ['j6']"),
        (type(c)("+x", c.joint_names, c.positions * np.nan), Rejection.NON_FINITE, "finite"),
        (type(c)("+x", c.joint_names + ["j1"], np.r_[c.positions, 0.0]), Rejection.DUPLICATE_JOINT, "['j1']"),
        (type(c)("+x", c.joint_names[:5] + ["grip"], c.positions), Rejection.UNKNOWN_JOINT, "'grip'"),
        (type(c)("+x", c.joint_names, c.positions[:5]), Rejection.LENGTH_MISMATCH, "6 entries"),
        (type(c)("+x", c.joint_names, c.positions, float("nan")), Rejection.NON_FINITE, "stamp"),
    ]
    for contact, category, words in cases:
        out = v.check(contact)
        assert isinstance(out, Rejected) and out.category == category and words in out.reason, (contact, out)
    # readings come back in the arm's joint order, whatever the message's order
    flipped = type(c)(c.face, c.joint_names[::-1], c.positions[::-1], c.stamp)
    ok = v.check(flipped)
    assert ok.joint_names == c.joint_names and np.array_equal(ok.positions, c.positions)
    assert v.check(c, accepted=[ok]).category == Rejection.DUPLICATE
    with pytest.raises(ContactError, match="contact 0: unknown face") as err:
        sc.graph([type(c)("bottom", c.joint_names, c.positions)])
    assert err.value.rejected.category == Rejection.UNKNOWN_FACE and isinstance(err.value, BayesCadError)
    again = pickle.loads(pickle.dumps(err.value))
    assert again.rejected == err.value.rejected and str(again) == str(err.value)
    ik = load_scene(os.path.join(os.path.dirname(scene_path), "paper_two_arm_ik.yaml"))
    assert ik.validator.check(c).category == Rejection.NO_MEASUREMENTS


def test_duplicates_are_skipped_offline_as_the_node_skips_them(scene_path, paper_contacts):
    sc = load_scene(scene_path)
    twice = list(paper_contacts[:3]) + [paper_contacts[1]] + list(paper_contacts[3:])
    accepted, skipped = screen_contacts(twice, sc.validator)
    assert [k for k, _ in skipped] == [3] and skipped[0][1].category == Rejection.DUPLICATE
    assert len(accepted) == len(paper_contacts)
    assert sc.graph(twice).complexity() == sc.graph(paper_contacts).complexity()


def test_config_solver_yaml_is_the_built_in_defaults(repo_root):
    from dataclasses import asdict, fields

    from bayes_cad_ros.core.genetic import GAOptions
    from bayes_cad_ros.core.solver import SolverOptions
    with open(os.path.join(repo_root, "config", "solver.yaml")) as f:
        doc = yaml.safe_load(f)["solver"]
    # every option is written out, none is extra, and each value is the built-in default
    assert set(doc) == {f.name for f in fields(SolverOptions)}
    assert set(doc["ga"]) == {f.name for f in fields(GAOptions)}
    defaults = asdict(SolverOptions())
    for key, value in doc.items():
        if key == "ga":
            for k, v in value.items():
                assert v == defaults["ga"][k] and type(v) is type(defaults["ga"][k]), ("ga", k, v)
        else:
            assert value == defaults[key] and type(value) is type(defaults[key]), (key, value)
    assert SolverOptions.from_dict(doc) == SolverOptions()


def test_every_section_has_a_scene_field_and_the_shipped_scenes_load(repo_root):
    from bayes_cad_ros.scene.scene import Scene
    from bayes_cad_ros.scene.sections import SECTIONS
    assert {s.field for s in SECTIONS} == {f.name for f in fields(Scene)} - {"file"}
    assert len({s.key for s in SECTIONS}) == len(SECTIONS)
    for name in ("paper_calibration", "paper_two_arm_ik", "pose_goal"):
        sc = load_scene(os.path.join(repo_root, "config", "scenes", f"{name}.yaml"))
        assert sc.name == name and sc.check()["frames"] > 0
    with pytest.raises(SceneError, match=r"parts: expected no key 'parts' here"):     # the unused key is gone
        load_scene(text="links: {}\nparts: {box: {frame: box}}\n", label="old.yaml")
