"""Most-precise inverse kinematics (paper section 6) and pose goals."""

import os
from dataclasses import replace

import numpy as np
import pytest

from bayes_cad_ros.api import solve_scene
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective
from bayes_cad_ros.problems import ik
from bayes_cad_ros.scene.loader import load_scene


@pytest.fixture(scope="module")
def two_arm(repo_root):
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "paper_two_arm_ik.yaml"))
    return scene, solve_scene(scene, options=seeded(scene, 0))


def seeded(scene, seed):
    return replace(scene.solver, seed=seed)


def test_yaml_two_arm_scene_is_the_python_graph(repo_root):
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "paper_two_arm_ik.yaml"))
    m_yaml, m_py = Model(scene.graph()), Model(ik.two_arm_graph())
    assert m_yaml.x_names == m_py.x_names and m_yaml.l_names == m_py.l_names
    assert scene.graph().complexity() == ik.two_arm_graph().complexity()
    rng = np.random.default_rng(0)
    X = rng.uniform(-2.5, 2.5, (40, 12))
    for mode in ("prior", "laplace"):
        a = Objective(m_yaml, np.random.default_rng(2), n_samples=32, sampler=mode)(X, 50.0).log_value
        b = Objective(m_py, np.random.default_rng(2), n_samples=32, sampler=mode)(X, 50.0).log_value
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_two_arm_solution_meets_the_task_nominally(two_arm):
    scene, out = two_arm
    res, graph = out.result, out.graph
    c = res.complexity
    assert (c["optimization_dim"], c["cycles"], c["inequality_constraints"]) == (12, 1, 16)
    nom = out.extra["nominal_task"]
    assert abs(nom["tz"]) < 0.5e-3 and abs(nom["rx"]) < 0.01 and abs(nom["ry"]) < 0.01
    model = Model(graph, extra_frames=["left_cube/+z", "right_cube/+z"])
    T = model.frame_poses(["left_cube/+z", "right_cube/+z"], res.x[None], model.l_moments()[0][None, None, :])
    from bayes_cad_ros.core.poses import relative
    O = relative(T[0], T[1]).reshape(4, 4)
    assert abs(O[0, 3]) < 0.05 and abs(O[1, 3]) < 0.05                  # the faces overlap
    assert out.extra["precision_draws"] >= 10000
    assert set(out.precision) == {"tz", "rx", "ry"}
    assert res.names == [f"{a}_j{i}" for a in ("left", "right") for i in range(1, 7)]
    d = out.as_dict()
    assert set(d["precision"]["tz"]) == {"mean", "std"}


def test_two_arm_map_beats_nominal_ik(two_arm):
    scene, out0 = two_arm
    results = [out0] + [solve_scene(scene, options=seeded(scene, s)) for s in (1, 2)]
    model = Model(out0.graph)
    nominal = ik.nominal_ik_solutions(model, "task", n=20, rng=np.random.default_rng(0))
    assert len(nominal) >= 20
    judge = Objective(model, np.random.default_rng(99), n_samples=4096, sampler="laplace")
    v = judge(np.concatenate([np.stack([r.x for r in results]), nominal])).log_value
    tz = [ik.predicted_precision(model, "task", x, np.random.default_rng(7), 10000)["tz"]["std"] for x in nominal]
    coiled = 0
    for i, res in enumerate(results):
        assert v[i] > np.max(v[len(results):])                 # higher than every nominal solution
        assert res.precision["tz"]["std"] <= 0.5 * np.median(tz)
        arms = res.extra["arms"]
        coiled += (arms["right"]["shoulder_to_task_m"] < arms["left"]["shoulder_to_task_m"]
                   and arms["right"]["shoulder_to_wrist_m"] < arms["left"]["shoulder_to_wrist_m"]
                   and arms["right"]["tz_variance_share"] < 0.9)   # 25/26 = 0.96 in a symmetric posture
    # the paper's qualitative result: the less accurate right arm is the more coiled.  The posterior
    # has a second, nearly as probable mode (the left arm coiled), so ask it of most seeds, not all
    assert coiled >= 2


def test_pose_goal_returns_the_most_probable_solution_and_its_spread(repo_root):
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "pose_goal.yaml"))
    out = solve_scene(scene, options=seeded(scene, 0))
    nom = out.extra["nominal_task"]
    assert max(abs(nom[k]) for k in ("tx", "ty", "tz")) < 1e-3 and max(abs(nom["rx"]), abs(nom["ry"])) < 0.01
    assert set(out.precision) == {"tx", "ty", "tz", "rx", "ry"}
    assert all(0 < v["std"] < 0.05 for v in out.precision.values())
    assert np.all(out.result.std[:5] < 0.1)                         # joints 1-5 determined; j6 spins the tool


def fake_result(scene, x, std, ci95, ess=500.0):
    from bayes_cad_ros.core.result import SolveResult
    names = [u.name for u in scene.all_unknowns]
    return SolveResult(x=np.asarray(x, float), names=names, units=["rad"] * len(names), std=np.asarray(std, float),
                       mean=np.asarray(x, float), nfev=1, draws=1, solve_seconds=0.0, complexity=scene.check(),
                       ci95=np.asarray(ci95, float), success=True, message="ok", log_posterior=0.0,
                       log_posterior_se=0.0, diagnostics={"warnings": [], "notes": [], "ess_at_map": ess})


def test_review_warns_of_maps_on_limits_or_outside_their_interval_and_marks_prior_spread(repo_root):
    from bayes_cad_ros.api import SceneResult, review
    from bayes_cad_ros.cli import result_text
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "pose_goal.yaml"))
    lim = np.radians(170.0)
    x = [0.4, 2.3, -1.6, 0.0, 2.5, -lim]                 # j6 on its lower limit
    ci = [[0.3, 0.5], [2.2, 2.4], [-1.5, -1.4], [-0.1, 0.1], [2.4, 2.6], [-2.7, 2.9]]   # j3 and j6 outside
    std = [0.01, 0.01, 0.01, 0.02, 0.01, 2 * lim / np.sqrt(12.0)]                       # j6: the prior's
    out = SceneResult(fake_result(scene, x, std, ci), graph=scene.graph())
    review(out, scene, out.graph)
    w = out.result.diagnostics["warnings"]
    assert out.result.success and len(w) == 3
    assert any(m.startswith("j3: the MAP -1.6 rad lies outside its own 95 % interval") for m in w)
    assert any(m.startswith("j6: the MAP") and "outside its own 95 % interval" in m for m in w)
    assert any(m.startswith("j6: the MAP -2.96706 rad is on the lower bound of its joint limit") for m in w)
    assert out.result.diagnostics["prior_spread"] == ["j6"]
    text = result_text(out, "pose_goal", "ik")
    rows = {ln.split()[0]: ln for ln in text.splitlines() if ln.split()}
    assert "prior spread" in rows["j6"] and not any("prior spread" in rows[f"j{i}"] for i in range(1, 6))
    assert "not the error of the MAP" in text and "note: 1 of 6 unknowns keep their prior's spread (j6)" in text
    # a MAP that rests on one Monte Carlo draw is not a success, whatever its value
    bad = SceneResult(fake_result(scene, x, std, ci, ess=1.05), graph=out.graph)
    review(bad, scene, bad.graph)
    assert not bad.result.success and "ESS at the MAP is 1.05" in bad.result.message


def test_the_two_arm_table_marks_the_joints_that_keep_their_prior_spread(two_arm):
    """The printed table says what std means; a row whose std is the prior's (1.713 rad) says so."""
    from bayes_cad_ros.cli import result_text
    scene, out = two_arm
    res = out.result
    text = result_text(out, scene.name, scene.problem.kind)
    rows = {ln.split()[0]: ln for ln in text.splitlines() if ln.split() and ln.split()[0] in res.names}
    prior_sd = 2 * ik.LIMIT / np.sqrt(12.0)                          # uniform over +-170 deg: 1.713 rad
    for j, n in enumerate(res.names):
        keeps = res.std[j] >= 0.98 * prior_sd
        assert ("prior spread: not determined" in rows[n]) == keeps, rows[n]
    assert "spread of the joint angles over the equally probable solutions" in text
    assert out.extra["infeasible"] is None and res.success                  # the paper's task is met
    assert max(out.extra["task_miss"].values()) < ik.INFEASIBLE_MISS
