"""Seeing the uncertainty: marker messages and headless pictures."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from bayes_cad_ros.api import solve_scene
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.problems import ik
from bayes_cad_ros.scene.loader import load_scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def calib(paper_contacts):
    scene = load_scene(os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml"))
    out = solve_scene(scene, paper_contacts)
    return scene, out, out.graph


def test_markers_are_valid_and_stable(calib, paper_contacts):
    from builtin_interfaces.msg import Time
    from bayes_cad_ros.ros.markers import MarkerBuilder
    scene, out, graph = calib
    res = out.result
    b = MarkerBuilder(scene, graph, res.x, res.samples, paper_contacts, n_ghosts=20)
    a1 = b.all_markers(Time(sec=1)).markers
    a2 = MarkerBuilder(scene, graph, res.x, res.samples, paper_contacts, n_ghosts=20).all_markers(Time(sec=2)).markers
    keys = [(m.ns, m.id) for m in a1]
    assert len(keys) == len(set(keys))                              # ids unique within each namespace
    assert keys == [(m.ns, m.id) for m in a2]                       # and stable between updates
    assert {"geometry", "ghosts", "contacts"} <= {m.ns for m in a1}
    for m in a1:
        assert m.header.frame_id == "world"
        assert all(0.0 <= v <= 1.0 for v in (m.color.r, m.color.g, m.color.b, m.color.a))
        assert m.scale.x > 0
    ghosts = [m for m in a1 if m.ns == "ghosts"]
    assert len(ghosts) == 20 * 5 and all(m.color.a < 0.5 for m in ghosts)  # translucent copies of 5 faces
    cyc = [b.ghost_markers(i, Time()).markers for i in range(3)]
    assert [[(m.ns, m.id) for m in c] for c in cyc] == [[(m.ns, m.id) for m in cyc[0]]] * 3
    pts = [m for m in a1 if m.ns == "contacts"][0]
    assert len(pts.points) == 10


def png(path):
    import matplotlib.image as mpimg
    return mpimg.imread(path)


def test_render_calibration_and_ik_comparison(calib, paper_contacts, tmp_path):
    scene, out, _ = calib
    rj = tmp_path / "cal.json"
    rj.write_text(json.dumps(out.as_dict()))
    env = os.environ.copy()
    env["MPLBACKEND"] = "Agg"
    env.pop("DISPLAY", None)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    out = tmp_path / "cal.png"
    r = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "render",
                        os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml"), "--result", str(rj),
                        "--contacts", os.path.join(ROOT, "msg_examples", "paper_contacts.yaml"), "-o", str(out)],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    img = png(out)
    assert img.shape[:2] == (600, 800)
    assert img[..., :3].std() > 0.05                                # not blank

    # the most precise IK solution beside a nominal one, on one scale
    s2 = load_scene(os.path.join(ROOT, "config", "scenes", "paper_two_arm_ik.yaml"))
    out2 = solve_scene(s2)
    model = Model(out2.graph)
    nominal = ik.nominal_ik_solutions(model, "task", n=1, rng=np.random.default_rng(0))[0]
    a, b = tmp_path / "map.json", tmp_path / "nominal.json"
    a.write_text(json.dumps(out2.as_dict()))
    b.write_text(json.dumps({"problem": "nominal IK", "parameters": [{"name": n, "map": float(v)}
                                                                     for n, v in zip(model.x_names, nominal)]}))
    outs = {}
    runs = (("cmp", ["--result", str(a), "--compare", str(b)]), ("map", ["--result", str(a)]),
            ("map2", ["--result", str(a)]), ("nominal", ["--result", str(b)]))
    for name, args in runs:
        outs[name] = tmp_path / f"{name}.png"
        r = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "render",
                            os.path.join(ROOT, "config", "scenes", "paper_two_arm_ik.yaml"), *args, "-o", str(outs[name])],
                           env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
    assert png(outs["cmp"]).shape[:2] == (600, 1600)
    m1, m2, nom = png(outs["map"]), png(outs["map2"]), png(outs["nominal"])
    assert np.abs(m1 - m2).max() == 0.0                              # deterministic pictures
    assert np.abs(m1[..., :3] - nom[..., :3]).mean() > 0.01          # two solutions look different


def test_render_rejects_a_foreign_result(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"parameters": [{"name": "q", "map": 0.0}]}))
    r = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "render",
                        os.path.join(ROOT, "config", "scenes", "paper_two_arm_ik.yaml"), "--result", str(bad),
                        "-o", str(tmp_path / "x.png")],
                       env={**os.environ, "PYTHONPATH": ROOT, "MPLBACKEND": "Agg"}, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "not a result of this scene" in r.stderr


def test_render_draws_a_scene_without_faces(tmp_path):
    """The pose goal has no entity: its arm and the arm's spread are drawn (it used to be refused or crash)."""
    scene = load_scene(os.path.join(ROOT, "config", "scenes", "pose_goal.yaml"))
    out = solve_scene(scene)
    rj = tmp_path / "pg.json"
    rj.write_text(json.dumps(out.as_dict()))
    from bayes_cad_ros.api import scene_geometry
    geo = scene_geometry(scene, out.graph)
    prims = geo.primitives(out.x)
    assert [p["kind"] for p in prims] == ["chain"]
    tip = prims[0]["points"][-1]
    goal = np.array([0.55, 0.25, 0.30])                               # pose_goal.yaml's goal
    assert np.linalg.norm(tip - goal) < 0.005                          # the chain ends at the tool, on the goal
    ghosts = geo.ghosts(out.x, rng=np.random.default_rng(0), n=10, kind="free")
    spread = np.std([g[0]["points"][-1] for g in ghosts], axis=0)
    assert 1e-4 < spread.max() < 0.05                                  # drawn at sampled joint zeros
    r = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "render",
                        os.path.join(ROOT, "config", "scenes", "pose_goal.yaml"), "--result", str(rj),
                        "-o", str(tmp_path / "pg.png")],
                       env={**os.environ, "PYTHONPATH": ROOT, "MPLBACKEND": "Agg"}, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert png(tmp_path / "pg.png")[..., :3].std() > 0.02


def test_render_of_a_scene_with_nothing_to_draw_is_one_message(tmp_path):
    bare = tmp_path / "bare.yaml"
    bare.write_text("unknowns: {x: {prior: {type: uniform, low: 0, high: 1}}}\n"
                    "links: {a: {parent: world, child: a, pose: {tx: x}}}\n")
    rj = tmp_path / "r.json"
    rj.write_text(json.dumps({"parameters": [{"name": "x", "map": 0.5}]}))
    r = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "render", str(bare), "--result", str(rj),
                        "-o", str(tmp_path / "x.png")],
                       env={**os.environ, "PYTHONPATH": ROOT, "MPLBACKEND": "Agg"}, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "nothing to draw" in r.stderr and "Traceback" not in r.stderr
