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
