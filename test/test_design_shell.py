"""The design shell (issue 12): the scene file loads to the problem, ``bayes-cad design`` end to end, render."""

import json
import math
import os
import time

import numpy as np
import pytest

from bayes_cad_ros import cli
from bayes_cad_ros.api import DesignInputError, design_scene, load_design
from bayes_cad_ros.distributed import CandidatePool, ClusterError, check_address
from bayes_cad_ros.problems import design as D
from bayes_cad_ros.scene.design import load_design_scene
from bayes_cad_ros.scene.schema import SceneError

SMALL = {"  heat_map: ": "  heat_map: {grid: 4, draws: 300}",
         "  draws: ": "  draws: 1000",
         "  options: ": "  options: {n_samples: 32, n_final: 128, population: 8, generations: 2, elites: 3, "
                        "finalists: 2, polish: 1}",
         "    manipulability: ": "    manipulability: {grid: 11}"}


@pytest.fixture(scope="module")
def scene_text(repo_root):
    with open(os.path.join(repo_root, "config", "scenes", "wheel_mounting_design.yaml"), encoding="utf-8") as f:
        return f.read()


def read(path, mode="r"):
    with open(path, mode) as f:
        return f.read()


def edit(text, changes):
    """Replace every line that starts with a key of ``changes`` by its value."""
    out = []
    for line in text.splitlines():
        hit = [v for k, v in changes.items() if line.startswith(k)]
        out.append(hit[0] if hit else line)
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def small_scene(scene_text, tmp_path_factory):
    path = tmp_path_factory.mktemp("design") / "small.yaml"
    path.write_text(edit(scene_text, SMALL))
    return str(path)


def test_shipped_scene_loads_to_the_python_problem(repo_root):
    sc = load_design(os.path.join(repo_root, "config", "scenes", "wheel_mounting_design.yaml"))
    wheel = D.wheel_mounting_problem()
    p = sc.problem
    assert (sc.name, sc.grid, sc.seed) == ("wheel_mounting_design", 15, 0)
    assert sc.options == D.DesignOptions()
    assert p.target_names == wheel.target_names and p.bounds == wheel.bounds
    np.testing.assert_allclose(p.target_matrices(), wheel.target_matrices(), atol=1e-12)
    assert p.task_laws == wheel.task_laws and p.base_z == 0.0
    q = np.random.default_rng(0).uniform(-2.9, 2.9, (20, 6))
    np.testing.assert_allclose(p.arm.fk(q), wheel.arm.fk(q), atol=1e-12)
    np.testing.assert_allclose([j.limits for j in p.arm.joints], [j.limits for j in wheel.arm.joints], rtol=1e-15)
    assert p.model().x_names == wheel.model().x_names and p.model().l_names == wheel.model().l_names
    for k in ("centre", "normal", "radius", "pitch_radius"):
        assert p.hub[k] == pytest.approx(wheel.hub[k], abs=1e-12)
    assert D.person_placement(p) == pytest.approx(D.person_placement(wheel))
    # the same evaluator gives the same numbers on both
    a, b = (D.score_placement(x, (0.6, 0.2), np.random.default_rng(2), n_samples=64, draws=500) for x in (p, wheel))
    assert a["log_g"] == pytest.approx(b["log_g"], rel=1e-12) and np.allclose(a["q95"], b["q95"], rtol=1e-12)


@pytest.mark.parametrize("changes, where", [
    ({"  heat_map: ": "  heat_map: {grid: 4, draw: 300}"}, "design.heat_map.draw"),
    ({"  options: ": "  options: {n_sample: 32}"}, "design.options.n_sample"),
    ({"  options: ": "  options: {population: 4, elites: 10}"}, "design.options"),
    ({"  targets: ": "  targets: [bolt0, bolt9]"}, "design.targets.1"),
    ({"  placement: ": "  placement: [base_x, base_z, base_yaw]"}, "design.placement.1"),
    ({"    rz: {type: uniform": "    # no rz"}, "design.task_distribution.rz"),
    ({"    base: ": "    base: {parent: world, pose: {tx: base_y, ty: base_y, rz: base_yaw}}"},
     "robots.robot.base.pose.tx"),
    ({"    joints: per_target": "    joints: unknown"}, "robots.robot.joints"),
    ({"  kind: design": "  kind: designs"}, "problem.kind"),
    ({"  hub: {frame": "  hub: {frame: nowhere, radius: 0.2}"}, "design.hub.frame"),
    ({"design:": "designs:"}, "designs"),
])
def test_bad_keys_name_the_key(scene_text, changes, where):
    with pytest.raises(SceneError) as err:
        load_design_scene(text=edit(scene_text, changes), label="scene.yaml")
    assert f"scene.yaml: {where}" in str(err.value)


def test_another_robot_is_refused_by_name(scene_text):
    text = scene_text.replace("robots:\n  robot:\n", "robots:\n  other: {dh: {joints: [{name: a}]}}\n  robot:\n")
    with pytest.raises(SceneError, match="robots.other: expected one robot"):
        load_design_scene(text=text, label="scene.yaml")


def test_design_cli_end_to_end(small_scene, tmp_path, capsys):
    out, png, cell = (str(tmp_path / n) for n in ("d.json", "map.png", "cell.png"))
    assert cli.main(["design", small_scene, "--workers", "0", "--json", out, "--png", png, "--seed", "2"]) == 0
    text, err = capsys.readouterr()
    assert "placement: base_x" in text and "ratio" in text and "heat map (4 x 4 cells" in text
    assert "judge" in err and "heat map" in err                                   # progress on stderr
    doc = json.loads(read(out))
    assert doc["success"] is True and doc["seed"] == 2 and doc["scene"] == small_scene
    assert set(doc["placement"]) == {"base_x", "base_y", "base_yaw", "yaw_interval"}
    c = doc["chosen"]
    assert len(c["joints"]) == 5 and all(len(q) == 6 for q in c["joints"].values())
    assert [t["target"] for t in c["per_target"]] == [f"bolt{k}" for k in range(5)]
    assert all(t["error_95_se_m"] > 0 and t["nominal_position_m"] < 0.5e-3 for t in c["per_target"])
    assert c["worst"]["error_95_m"] == max(t["error_95_m"] for t in c["per_target"])
    assert doc["options"]["draws"] == 1000 and doc["heat_map"]["draws"] == 300
    assert len(doc["heat_map"]["worst_error_95"]) == 4
    for name in ("manipulability", "person"):
        r = doc["ratios"][f"chosen/{name}"]
        assert r == pytest.approx(c["worst"]["error_95_m"] / doc[name]["worst"]["error_95_m"])
        assert f"{r:8.3f}" in text
    assert doc["acceptance"]["nominal_and_within_limits"] and "agreement" in doc
    assert read(png, "rb")[:8] == b"\x89PNG\r\n\x1a\n"
    # render --compare: the chosen cell beside the manipulability placement
    assert cli.main(["render", small_scene, "--result", out, "--compare", "-o", cell]) == 0
    assert read(cell, "rb")[:8] == b"\x89PNG\r\n\x1a\n" and os.path.getsize(cell) > 20_000
    assert cli.main(["render", small_scene, "--result", out, "--compare", "elsewhere", "-o", cell]) == 2


def test_an_unreachable_task_is_not_good_and_exits_3(scene_text, tmp_path, capsys):
    hub = "  hub: {parent: world, child: hub, pose: {tx: 5.0, tz: 0.5, ry: pi/2}}"
    far = edit(scene_text, dict(SMALL, **{"  hub: {parent: world": hub}))
    path = tmp_path / "far.yaml"
    path.write_text(far)
    out = str(tmp_path / "far.json")
    assert cli.main(["design", str(path), "--workers", "0", "--quiet", "--json", out, "--draws", "700"]) == 3
    doc = json.loads(read(out))
    assert doc["success"] is False and "reaches every target" in doc["message"]
    assert doc["options"]["draws"] == 700                                        # --draws overrides the scene's
    assert "NOT GOOD" in capsys.readouterr().out


def test_bad_scheduler_and_arguments_are_one_clear_error(small_scene, capsys):
    t = time.perf_counter()
    assert cli.main(["design", small_scene, "--scheduler", "tcp://127.0.0.1:1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot reach the Dask scheduler at tcp://127.0.0.1:1" in err
    assert "Traceback" not in err and time.perf_counter() - t < 20
    assert cli.main(["design", small_scene, "--scheduler", "localhost"]) == 2
    assert "tcp://HOST:8786" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main(["design", small_scene, "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"])
    assert exc.value.code == 2 and "not allowed with" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["design", small_scene, "--grid", "x"])
    with pytest.raises(DesignInputError, match="workers and scheduler"):
        design_scene(small_scene, workers=1, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(DesignInputError, match="grid"):
        design_scene(small_scene, workers=0, grid=1)
    for bad in ("tcp://:8786", "tcp://host:0", "tcp://host:x", "http://host:8786"):
        with pytest.raises(ClusterError):
            check_address(bad)
    with pytest.raises(ClusterError, match="waited at most 0.5 s"):
        CandidatePool(scheduler="tcp://127.0.0.1:1", connect_timeout=0.5)


class Spy(CandidatePool):
    """An in-process pool that counts its maps and closes."""

    def __init__(self):
        super().__init__(workers=0)
        self.maps, self.closes = 0, 0

    def map(self, *args, **kwargs):
        self.maps += 1
        return super().map(*args, **kwargs)

    def close(self):
        self.closes += 1
        super().close()


def test_design_scene_uses_the_pool_it_is_given_and_leaves_it_open(small_scene):
    sc = load_design(small_scene)
    spy = Spy()
    res = design_scene(sc, seed=5, pool=spy)
    assert spy.maps >= 5 and spy.closes == 0 and res.pool == {"kind": "inline", "workers": 1}
    assert math.isfinite(res.chosen["log_g"])


def test_a_cluster_that_cannot_start_is_one_clear_error(small_scene, monkeypatch, capsys):
    import distributed

    def broken(*args, **kwargs):
        raise RuntimeError("Nanny failed to start.")
    monkeypatch.setattr(distributed, "LocalCluster", broken)
    with pytest.raises(ClusterError, match="cannot start a LocalCluster of 2 worker processes"):
        CandidatePool(workers=2)
    assert cli.main(["design", small_scene, "--workers", "2", "--quiet"]) == 2
    assert "cannot start a LocalCluster" in capsys.readouterr().err


def test_solve_and_check_point_a_design_scene_to_design(repo_root, capsys):
    path = os.path.join(repo_root, "config", "scenes", "wheel_mounting_design.yaml")
    for cmd in ("check", "solve"):
        assert cli.main([cmd, path]) == 2
        assert "run `bayes-cad design" in capsys.readouterr().err
