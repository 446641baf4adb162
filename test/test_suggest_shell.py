"""Where to touch next, the shell: `bayes-cad suggest`, the scene's suggest: section, the stop rule, the node service."""

import json
import math
import os
from dataclasses import replace

import numpy as np
import pytest

from bayes_cad_ros.api import solve_scene, suggest_scene
from bayes_cad_ros.benchmarks import sim_touch as sim
from bayes_cad_ros.cli import stop_rule_state
from bayes_cad_ros.core.poses import mat
from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.scene.loader import load_scene
from bayes_cad_ros.scene.schema import SceneError
from cli_helpers import run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml")
CONTACTS = os.path.join(ROOT, "msg_examples", "paper_contacts.yaml")
LIMIT = 2.9670597283903604


run = run_cli


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


@pytest.fixture(scope="module")
def solved(scene, paper_contacts):
    return solve_scene(scene, paper_contacts)


def face_frames(scene, x):
    """Root-frame poses of the box faces at the unknowns x (independent of the suggest code: the YAML's links)."""
    v = dict(zip(cal.NAMES, x))
    box = mat([v["x"], v["y"], 0, 0, 0, v["alpha"]])
    hx, hy, hz = 0.5 * v["sx"], 0.5 * v["sy"], 0.5 * v["sz"]
    local = {"+x": [hx, 0, hz, 0, math.pi / 2, 0], "-x": [-hx, 0, hz, math.pi, -math.pi / 2, -math.pi],
             "+y": [0, hy, hz, -math.pi / 2, 0, -math.pi], "-y": [0, -hy, hz, math.pi / 2, 0, 0],
             "top": [0, 0, 2 * hz, 0, 0, 0]}
    half = {"+x": (hy, hz), "-x": (hy, hz), "+y": (hx, hz), "-y": (hx, hz), "top": (hx, hy)}
    return {f: (box @ mat(p), half[f]) for f, p in local.items()}


def test_cli_suggest_ranks_reachable_touches_on_the_artefact(scene, solved, tmp_path):
    out_json = tmp_path / "s.json"
    r = run("suggest", SCENE, "--contacts", CONTACTS, "-n", "3", "--json", str(out_json), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "stop rule: cannot be reached: x floor ~3." in r.stdout and "calibrate the robot first" in r.stdout
    doc = json.loads(out_json.read_text())
    assert doc["success"] and doc["problem"] == "paper_calibration" and doc["contacts"] == 10
    assert [s["rank"] for s in doc["suggestions"]] == [1, 2, 3] and doc["candidates"]["on_artefact"] >= 500
    # the command line solves with the scene's seed: the same MAP as the library's solve
    frames = face_frames(scene, solved.x)
    nominal = sim.Arm()                          # the simulator's own RX90 (standard DH), joint zeros 0
    for s in doc["suggestions"]:
        assert s["artefact"] in scene.measurements.artefacts
        T, half = frames[s["artefact"]]
        loc = np.linalg.solve(T, [*s["point"], 1.0])[:3]
        assert abs(loc[2]) < 1e-9                                  # on the face plane at the MAP
        assert np.all(np.abs(loc[:2]) <= np.array(half) - 0.03 + 1e-9)   # inside the margins
        for key in ("contact", "standoff"):                        # nominal IK within the joint limits
            q = np.array(s["joints"][key])
            assert np.all(np.abs(q) <= LIMIT)
            pose = s[f"{key}_pose"]
            np.testing.assert_allclose(nominal.fk(q)[:3, 3], pose["position"], atol=1e-7)
        np.testing.assert_allclose(doc["suggestions"][0]["contact_pose"]["position"], doc["suggestions"][0]["point"],
                                   atol=1e-7)
        axis = np.array(s["approach_axis"])
        back = np.array(s["standoff_pose"]["position"]) - np.array(s["point"])
        assert back @ -axis == pytest.approx(s["stand_off"], abs=1e-7)
        assert s["expected_std_reduction"]["sx"] >= 0 and s["information_gain_nats"] > 0


def test_stop_rule_reached_and_floor_message(scene, solved, paper_contacts):
    loose = replace(scene.suggest, target_std=0.05, n=1)
    out = suggest_scene(scene, paper_contacts, posterior=solved, spec=loose)
    doc = out.as_dict()
    assert doc["success"] and stop_rule_state(doc) == "reached" and doc["stop"]["stop"]
    assert all(e["reached"] for e in doc["stop"]["quantities"])
    tight = replace(scene.suggest, target_std={"x": 0.002, "sx": 0.5 * solved.result.std[3]}, n=1)
    doc = suggest_scene(scene, paper_contacts, posterior=solved, spec=tight).as_dict()
    q = {e["name"]: e for e in doc["stop"]["quantities"]}
    # x: the floor is the arm's joint-one zero (10 mrad at ~0.35 m): no touch of the box gets below it
    assert q["x"]["reachable"] is False and not q["x"]["reached"]
    assert q["x"]["floor"] == pytest.approx(3.5e-3, rel=0.05) and "joint-zero" in q["x"]["floor_cause"]
    assert q["x"]["message"].startswith("x cannot go below ~3.5 mm") and "calibrate the robot first" in q["x"]["message"]
    assert q["sx"]["reachable"] is True and q["sx"]["touches_to_target"] >= 1
    assert stop_rule_state(doc).startswith("cannot be reached: x floor ~3.") and not doc["stop"]["stop"]
    assert q["y"]["target_std"] is None                    # no target: not part of the rule


SUGGEST_BAD = [
    ("{bogus: 1}", "suggest.bogus: expected no key 'bogus'"),
    ("{target: [sx, nope]}", "suggest.target.1: expected 'all', 'tcp_error' or unknown names"),
    ("{target: tcp_error}", "suggest.target: expected 'all' or a list of unknowns ('tcp_error' is for"),
    ("{target: [sx], target_std: {sy: 0.001}}", "suggest.target_std.sy: expected a target std per target unknown"),
    ("{target_std: {sx: -0.001}}", "suggest.target_std.sx: expected a positive number"),
    ("{n: 0}", "suggest.n: expected an integer >= 1"),
    ("{max_tilt_deg: 95}", "suggest.max_tilt_deg: expected an angle in degrees in [0, 90)"),
    ("{stand_off: 0}", "suggest.stand_off: expected a positive number"),
    ("{ik_starts: [[0, 0, 0]]}", "suggest.ik_starts.0: expected a list of 6"),
    ("{criterion: best}", "suggest.criterion: expected one of"),
]


@pytest.mark.parametrize("block,message", SUGGEST_BAD)
def test_bad_suggest_sections_name_the_key(block, message):
    with open(SCENE) as f:
        text = f.read().split("\nsuggest:")[0] + f"\nsuggest: {block}\n"
    with pytest.raises(SceneError) as exc:
        load_scene(text=text, label="s.yaml")
    assert message in str(exc.value)


def test_suggest_sections_of_the_shipped_scenes(scene):
    s = scene.suggest
    assert s.target == "all" and s.n == 5 and s.stand_off == 0.020 and s.max_tilt == pytest.approx(math.radians(45))
    assert s.target_std["x"] == 0.002 and len(s.ik_starts) == 3 and s.floor_z == 0.0
    sc = load_scene(os.path.join(ROOT, "config", "scenes", "rx90_self_calibration.yaml")).suggest
    assert sc.target == "tcp_error" and sc.target_std == 0.0002
    ik = load_scene(os.path.join(ROOT, "config", "scenes", "paper_two_arm_ik.yaml"))
    assert ik.suggest is None


def test_cli_suggest_bad_input_exits_2(tmp_path):
    r = run("suggest", SCENE, "--contacts", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "error" in r.stderr and "Traceback" not in r.stderr
    r = run("suggest", os.path.join(ROOT, "config", "scenes", "paper_two_arm_ik.yaml"), "--contacts", CONTACTS)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_self_calibration_suggestions_touch_the_spheres_with_the_model_at_the_map():
    from types import SimpleNamespace
    from bayes_cad_ros.api import load_contacts
    sc = load_scene(os.path.join(ROOT, "config", "scenes", "rx90_self_calibration.yaml"))
    contacts = load_contacts(os.path.join(ROOT, "msg_examples", "rx90_selfcal_contacts_small.yaml"))
    names = [u.name for u in sc.all_unknowns]
    x = np.array([u.prior.moments()[0] for u in sc.all_unknowns]) + 1e-4     # a MAP near the nominal model
    post = SimpleNamespace(names=names, x=x, std=np.full(len(x), 1e-4), success=True, message="", samples=None)
    doc = suggest_scene(sc, contacts, posterior=post, spec=replace(sc.suggest, n=3)).as_dict()
    assert doc["success"] and doc["target"] == ["tcp_rms"] and len(doc["suggestions"]) == 3
    chain, values = sc.robots["arm"].chain, dict(zip(names, x))
    centres = {f.name[:-2]: [] for f in sc.free}
    for f in sc.free:
        centres[f.name[:-2]].append(f.prior.moments()[0])
    for s in doc["suggestions"]:
        tip = chain.fk(np.array(s["joints"]["contact"]), values=values)[:3, 3]        # the model at the MAP
        np.testing.assert_allclose(tip, s["point"], atol=1e-7)
        assert np.linalg.norm(tip - np.array(centres[s["artefact"]])) == pytest.approx(0.0125, abs=1e-7)
        assert s["expected_std"]["tcp_rms"] < doc["current_std"]["tcp_rms"]
    q = doc["stop"]["quantities"][0]
    assert q["name"] == "tcp_rms" and q["target_std"] == 0.0002 and q["floor"] < q["std"]
