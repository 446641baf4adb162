"""Untrusted input is bounded and validated before any work starts (issue 15).

Each case here once hung, filled memory or ended in a traceback: special files, alias bombs,
duplicate keys, non-finite or absurd numbers, deep nesting, a URDF with inf in an origin or
no root, a million contacts, and ``save_contacts_yaml``'s ``1e-05`` that its own loader read
back as a string.  Now each is one error naming the file and the key.
"""

import math
import os
import time

import numpy as np
import pytest
import yaml

from bayes_cad_ros.problems.contacts import (MAX_YAML_CONTACTS, Contact, ContactError, ContactFileError, Rejection,
                                             load_contacts_yaml, save_contacts_yaml, screen_contacts, yaml_float)
from bayes_cad_ros.safe_input import InputError, YamlLimits, parse_yaml, read_file
from bayes_cad_ros.scene.exprs import ExprSyntaxError, parse_expr
from bayes_cad_ros.scene.loader import load_scene
from bayes_cad_ros.scene.schema import SceneError
from bayes_cad_ros.scene.urdf import UrdfError, chain_from_urdf, read_urdf

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml")
POSE_GOAL = os.path.join(ROOT, "config", "scenes", "pose_goal.yaml")


@pytest.fixture(scope="module")
def scene_dict():
    with open(SCENE) as f:
        return yaml.safe_load(f)


class Raw(str):
    """YAML text put in as it is (``'1e999'``, quoted, as a user writes it)."""


def edited(d, path, value):
    d = yaml.safe_load(yaml.safe_dump(d))
    node = d
    for k in path[:-1]:
        node = node.setdefault(k, {})
    node[path[-1]] = "__RAW__" if isinstance(value, Raw) else value
    return yaml.safe_dump(d).replace("__RAW__", str(value))


def fails(text, match, label="bad.yaml"):
    t0 = time.perf_counter()
    with pytest.raises(SceneError, match=match) as err:
        load_scene(text=text, label=label)
    assert time.perf_counter() - t0 < 10.0
    assert str(err.value).startswith(f"{label}: ") and "\n" not in str(err.value)
    return str(err.value)


# ---------------------------------------------------------------------- files
@pytest.mark.timeout(60)
def test_special_files_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)                           # no writer: a plain open() blocks for ever
    for path, kind in ((str(fifo), "FIFO"), ("/dev/zero", "character device"), (str(tmp_path), "directory")):
        t0 = time.perf_counter()
        with pytest.raises(InputError, match=f"not a regular file.*{kind}"):
            read_file(path, 1000)
        assert time.perf_counter() - t0 < 2.0
    big = tmp_path / "big"
    big.write_bytes(b"x" * 2001)
    with pytest.raises(InputError, match="too large"):
        read_file(str(big), 2000)
    with pytest.raises(InputError, match="cannot read"):
        read_file(str(tmp_path / "missing"), 10)
    with pytest.raises(SceneError, match="not a regular file.*FIFO"):
        load_scene(str(fifo))
    with pytest.raises(ContactFileError, match="not a regular file.*character device"):
        load_contacts_yaml("/dev/zero")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("special", ["/dev/zero", "fifo"])
def test_a_urdf_path_naming_a_device_or_a_fifo_is_refused(tmp_path, special):
    if special == "fifo":
        special = str(tmp_path / "robot.urdf")
        os.mkfifo(special)
    with open(POSE_GOAL) as f:
        d = yaml.safe_load(f)
    d["robots"]["arm"]["urdf"]["path"] = special
    fails(yaml.safe_dump(d), r"robots\.arm\.urdf\.path: expected a readable URDF file.*not a regular file")


# ---------------------------------------------------------------------- YAML
def test_yaml_duplicate_keys_aliases_tags_and_bombs_are_refused(scene_dict):
    base = yaml.safe_dump(scene_dict)
    fails(base + "solver: {seed: 1}\n", r"bad\.yaml: solver \(line \d+\): duplicate key 'solver'")
    fails(base.replace("  name: paper_calibration", "  name: a\n  name: b"), r"scene\.name.*duplicate key 'name'")
    # a billion laughs under solver: (9^8 leaves once expanded), its last level the seed
    bomb = "".join(f"    {n}: &{n} [{', '.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefg", "bcdefgh"))
    fails(base.replace("solver:\n  seed: 0\n", "solver:\n  ga:\n    a: &a [x, x, x]\n" + bomb + "  seed: *h\n"),
          r"solver\.ga\.b\.0 \(line \d+\): aliases \(\*a\) are not allowed")
    fails("links: !!python/object/apply:os.system ['true']\n", r"links \(line 1\): not valid YAML here: tag")
    fails("links: " + "[" * 500 + "]" * 500 + "\n", r"links(\.0)+ \(line 1\): nested deeper than 64 levels")
    fails("links: {}\n---\nlinks: {}\n", r"more than one YAML document")
    fails("links: [" + "0, " * 300_000 + "]\n", r"too large: more than 200000 YAML nodes")
    fails("? [a, b]\n: 1\n", r"a mapping key must be a plain value")


def test_plain_scalars_resolve_like_yaml_with_1_2_floats():
    doc = parse_yaml("a: 1e-05\nb: 1_000\nc: 0x1F\nd: .inf\ne: -.5\nf: 1.\ng: +x\nh: -pi/2\ni: ~\nj: yes\n"
                     "k: '1e-05'\nl: !!str 3\nm: !!float 2\nn: 1e999\n", "t.yaml")
    assert doc == {"a": 1e-05, "b": 1000, "c": 31, "d": math.inf, "e": -0.5, "f": 1.0, "g": "+x", "h": "-pi/2",
                   "i": None, "j": True, "k": "1e-05", "l": "3", "m": 2.0, "n": math.inf}
    with pytest.raises(InputError, match=r"a \(line 1\): a number with too many digits"):
        parse_yaml("a: " + "9" * 5000, "t.yaml")
    with pytest.raises(InputError, match=r"more than 3 contacts"):
        parse_yaml("[1, 2, 3, 4]", "t.yaml", limits=YamlLimits(max_root_items=3, root_items="contacts"))
    for f in ("config/solver.yaml", "config/scenes/paper_two_arm_ik.yaml", "msg_examples/paper_contacts.yaml"):
        with open(os.path.join(ROOT, f)) as fh:
            text = fh.read()
        assert parse_yaml(text, f) == yaml.safe_load(text)          # the shipped files read as before


# ---------------------------------------------------------------------- numbers
@pytest.mark.parametrize("path,value,message", [
    (("links", "box_on_table", "pose", "tx"), Raw("'1e999'"), r"links\.box_on_table\.pose\.tx: .*1e999 is not finite"),
    (("links", "box_on_table", "pose", "tx"), Raw("1e999"), r"links\.box_on_table\.pose\.tx: expected a finite number"),
    (("links", "box_on_table", "pose", "tx"), Raw(".nan"), r"links\.box_on_table\.pose\.tx: expected a finite number"),
    (("links", "box_on_table", "pose", "tx"), "1e308*10*x", r"links\.box_on_table\.pose\.tx: .*not a finite number"),
    (("links", "box_on_table", "pose", "tx"), 1e300, r"links\.box_on_table\.pose\.tx: expected a number within"),
    (("links", "box_on_table", "pose", "tx"), "(" * 500 + "x" + ")" * 500,
     r"links\.box_on_table\.pose\.tx: expected an affine expression \(nested deeper than 50"),
    (("links", "box_on_table", "pose", "tx"), "x" + "+x" * 6000, r"pose\.tx: .*longer than 10000 characters"),
    (("measurements", "contacts", "distribution", "tz", "sigma"), 5e-324,
     r"distribution\.tz\.sigma: expected a positive number of at least 1e-12"),
    (("measurements", "contacts", "distribution", "tz", "sigma"), 1e300,
     r"distribution\.tz\.sigma: expected a number within \+-1e\+06"),
    (("unknowns", "x", "prior", "high"), 0.8 + 1e-15, r"unknowns\.x\.prior\.high: expected high > low"),
    (("unknowns", "x"), {"prior": {"type": "uniform", "low": -1e5, "high": 1e5}, "resolution": 1e-12},
     r"unknowns\.x: expected a search box of at most 2\^52 steps"),
    (("solver", "ga", "population"), 100.5, r"solver\.ga\.population: expected an integer, got float 100\.5"),
    (("solver", "ga", "population"), 10 ** 9, r"solver\.ga\.population: expected an integer <= 10000"),
    (("solver", "ga", "alpha"), float("nan"), r"solver\.ga\.alpha: expected a finite number"),
    (("solver", "ga", "dT"), 1e-300, r"solver\.ga\.dT: expected a number in \[1e-06, 1e\+09\]"),
    (("solver", "n_final"), True, r"solver\.n_final: expected an integer"),
    (("solver", "sampler"), "fast", r"solver\.sampler: expected one of"),
    (("constraints", "far"), {"expr": "x + y", "low": 5.0, "high": 6.0},
     r"constraints\.far: expected a constraint some point of the unknowns' search boxes satisfies"),
])
def test_bad_numbers_are_one_message_naming_the_key(scene_dict, path, value, message):
    fails(edited(scene_dict, path, value), message)


def test_integral_floats_are_integers_and_expressions_stay_affine(scene_dict):
    sc = load_scene(text=edited(scene_dict, ("solver", "ga", "population"), 1e2), label="ok.yaml")
    assert sc.solver.ga.population == 100 and isinstance(sc.solver.ga.population, int)
    assert parse_expr("-(-(x))").coefs == {"x": 1.0}
    with pytest.raises(ExprSyntaxError, match="a product is not a finite number"):
        parse_expr("1e200*1e200")


# ---------------------------------------------------------------------- URDF
def robot(*joints, links="abcd"):
    return "<robot name='t'>" + "".join(f"<link name='{k}'/>" for k in links) + "".join(joints) + "</robot>"


def joint(name, kind, parent, child, xyz="0 0 0.1", rpy="0 0 0", axis="0 0 1", limit="-1 1", extra=""):
    lo, hi = limit.split()
    return (f"<joint name='{name}' type='{kind}'><parent link='{parent}'/><child link='{child}'/>"
            f"<origin xyz='{xyz}' rpy='{rpy}'/><axis xyz='{axis}'/><limit lower='{lo}' upper='{hi}' effort='1' "
            f"velocity='1'/>{extra}</joint>")


@pytest.mark.parametrize("xml,message", [
    (robot(joint("j", "revolute", "a", "b", xyz="inf 0 0")), r"joint 'j' \(line 1\) origin xyz: expected 3 finite"),
    (robot(joint("j", "revolute", "a", "b", rpy="0 nan 0")), r"joint 'j' .*origin rpy: expected 3 finite"),
    (robot(joint("j", "revolute", "a", "b", limit="-1 1e999")), r"joint 'j' .*limit upper: expected a finite"),
    (robot(joint("j", "revolute", "a", "b"), joint("k", "revolute", "b", "a"), links="ab"), "no root link"),
    (robot(joint("j", "revolute", "a", "b"), joint("k", "revolute", "b", "a")), "the joints form a cycle through"),
    (robot(joint("j", "revolute", "a", "b"), joint("k", "revolute", "c", "b")), "link 'b' is the child of two joints"),
    (robot(joint("j", "revolute", "a", "b"), joint("j", "revolute", "b", "c")), "joint 'j' .*declared twice"),
    (robot(joint("j", "revolute", "a", "z")), "its child link 'z' is not declared"),
    (robot(joint("j", "ball", "a", "b")), "type 'ball' is not a URDF joint type"),
    (robot(joint("j", "revolute", "a", "b", axis="0 0 0")), "axis has zero length"),
    (robot(joint("j", "revolute", "a", "b", limit="0 0")), r"URDF limits \[0, 0\] leave it no motion"),
    (robot(joint("j", "revolute", "a", "b", extra="<mimic joint='k'/>")), "mimics 'k', which is not a joint"),
    (robot(joint("j", "revolute", "a", "b", extra="<mimic joint='k'/>"),
           joint("k", "revolute", "b", "c", extra="<mimic joint='j'/>")), "mimic joints form a cycle"),
    ("<robot xmlns:xacro='http://www.ros.org/wiki/xacro'><xacro:macro name='m'/><link name='a'/></robot>",
     "a xacro file, not a URDF: expand it first"),
    ("<robot><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='${p}'/><child link='b'/>"
     "</joint></robot>", "a xacro file"),
    ("<!DOCTYPE r [<!ENTITY x 'y'>]><robot><link name='a'/></robot>", "DTDs and entities are not supported"),
    ("<sdf><model/></sdf>", "the root element is <sdf>, not <robot>"),
    ("<robot><link name='a'", "URDF does not parse"),
])
def test_bad_urdfs_are_one_clear_message(xml, message):
    with pytest.raises(UrdfError, match=message):
        chain_from_urdf(xml, "r", base_link="a", tip_link="b")


def test_urdf_ignores_what_kinematics_does_not_need_and_couples_mimic_joints():
    extras = ("<transmission name='t'><actuator/></transmission><gazebo reference='b'><junk/></gazebo>"
              "<ros2_control name='x'/><sensor/>")
    mimic = joint("m", "revolute", "b", "c", axis="1 0 0", extra="<mimic joint='j' multiplier='-2' offset='0.1'/>")
    xml = robot(joint("j", "revolute", "a", "b"), mimic,
                joint("p", "prismatic", "c", "d", limit="0 0.5")).replace("</robot>", extras + "</robot>")
    model = read_urdf(xml)
    assert model.roots == ["a"] and model.joints["m"].mimic == ("j", -2.0, 0.1)
    from bayes_cad_ros.core.distributions import Gaussian
    chain = chain_from_urdf(xml, "r", base_link="a", tip_link="d", default_zero=Gaussian(0.0, 0.02),
                            limits={"default": (-0.5, 0.5)})
    assert chain.joint_names == ["j", "p"] and [j.name for j in chain.all_joints] == ["j", "m", "p"]
    j, p = chain.joints
    assert j.zero_sigma == pytest.approx(0.02) and p.zero_sigma == pytest.approx(1e-4)   # rad law not put on metres
    assert j.limits == (-0.5, 0.5) and p.limits == (0.0, 0.5)                            # default: revolute joints
    plain = chain_from_urdf(xml.replace("<mimic joint='j' multiplier='-2' offset='0.1'/>", ""), "r", "a", "d")
    rng = np.random.default_rng(0)
    for q in rng.uniform(-0.5, 0.5, (20, 2)):
        np.testing.assert_allclose(chain.fk(q), plain.fk([q[0], -2 * q[0] + 0.1, q[1]]), atol=1e-12)
        d = rng.normal(0, 0.01, 2)                        # a mimic joint moves with its input's zero error
        np.testing.assert_allclose(chain.fk(q, d), plain.fk([q[0] + d[0], -2 * (q[0] + d[0]) + 0.1, q[1] + d[1]]),
                                   atol=1e-12)


# ---------------------------------------------------------------------- contacts
def test_contact_yaml_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    contacts = [Contact("+x", ["j1", "a b", "c: d", "e,f", 'q"'], np.array([1e-05, -0.0, 1e-300, 5e-324, 2.5])),
                Contact('we"ird: [face]', ["j1"], np.array([3.0]), 2147483647.999999999),
                Contact("f", ["j"], rng.uniform(-3, 3, 1), 1_700_000_000.123456789)]
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    save_contacts_yaml(str(a), contacts)
    assert yaml.safe_load(a.read_text())[0]["position"][0] == 1e-05       # any YAML 1.1 reader: a float
    back = load_contacts_yaml(str(a))
    save_contacts_yaml(str(b), back)
    assert a.read_text() == b.read_text()
    for c, r in zip(contacts, back):
        assert (c.face, c.joint_names) == (r.face, r.joint_names) and np.array_equal(c.positions, r.positions)
    assert back[1].to_msg_dict()["header"]["stamp"] == {"sec": 2 ** 31 - 1, "nanosec": 999999999}
    assert yaml_float(float("inf")) == ".inf" and yaml_float(1e16) == "1.0e+16"


def test_contact_files_are_capped_and_stamps_checked(tmp_path):
    many = tmp_path / "many.yaml"
    many.write_text("- {header: {frame_id: a}}\n" * (MAX_YAML_CONTACTS + 1))
    t0 = time.perf_counter()
    with pytest.raises(ContactFileError, match=rf"more than {MAX_YAML_CONTACTS} contacts.*use|more than "
                                               rf"{MAX_YAML_CONTACTS} contacts"):
        load_contacts_yaml(str(many))
    million = tmp_path / "million.yaml"
    with open(million, "w") as f:
        f.write("- {header: {frame_id: a}, name: [j], position: [0]}\n" * 1_000_000)
    with pytest.raises(ContactFileError, match="too large"):
        load_contacts_yaml(str(million))
    assert time.perf_counter() - t0 < 10.0
    for stamp, message in (("{sec: 1.5}", r"stamp\.sec: expected an integer"), ("{sec: 3000000000}", "int32"),
                           ("{nanosec: 1000000000}", r"nanosec: expected an integer in \[0, 1e9\)"),
                           ("{sec: 1, when: 2}", r"stamp: expected \{sec: int, nanosec: int\}")):
        bad = tmp_path / "s.yaml"
        bad.write_text(f"- {{header: {{stamp: {stamp}, frame_id: a}}, name: [j], position: [0]}}\n")
        with pytest.raises(ContactFileError, match=message):
            load_contacts_yaml(str(bad))
    bad.write_text("- {header: {frame_id: a}, name: [j], position: [1.0e+300]}\n")
    with pytest.raises(ContactFileError, match=r"position: values must be within"):
        load_contacts_yaml(str(bad))


def test_validation_bounds_readings_and_counts(monkeypatch):
    from bayes_cad_ros.problems import contacts as C
    sc = load_scene(SCENE)
    c = Contact("+x", sc.joint_names, np.full(6, 1e7))
    assert sc.validator.check(c).category == Rejection.OUT_OF_RANGE
    monkeypatch.setattr(C, "MAX_CONTACTS", 3)
    ok = [Contact("+x", sc.joint_names, np.full(6, 0.1 * k), float(k)) for k in range(4)]
    with pytest.raises(ContactError, match="more than 3 contacts"):
        screen_contacts(ok, sc.validator)
