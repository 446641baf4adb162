"""URDF import on real robot descriptions, against an independent forward kinematics.

The descriptions come from PyPI's ``example-robot-data`` and the reference FK from
``yourdfpy`` (its own URDF parser and kinematic tree): both are test-only dependencies,
pinned in ``requirements-test.lock`` and installed by ``./dev.sh test``.  Every chain is
compared at 100 random configurations within its limits, to 1e-9 (metres, and unitless
rotation-matrix entries).  The PR2 is the description urdf_parser_py refuses (a wrist
``<transmission>``); PR2, Panda and Baxter gripper chains hold mimic joints, which must move
with the joint they mimic rather than be inputs of their own.
"""

import copy
import importlib.metadata
import os

import numpy as np
import pytest
import yaml

from bayes_cad_ros.core.model import Model
from bayes_cad_ros.problems.contacts import Contact
from bayes_cad_ros.scene.loader import load_scene
from bayes_cad_ros.scene.urdf import CoupledChain, chain_from_urdf, parse_urdf, read_urdf

HINT = "test-only dependencies missing: `./dev.sh test` installs requirements-test.lock"

# (file under the robots directory, base link, tip link, mimic joints expected on the chain)
CHAINS = [
    ("ur_description/urdf/ur3_robot.urdf", "base_link", "tool0", 0),
    ("ur_description/urdf/ur5_robot.urdf", "base_link", "tool0", 0),
    ("ur_description/urdf/ur10_robot.urdf", "base_link", "tool0", 0),
    ("panda_description/urdf/panda.urdf", "panda_link0", "panda_hand", 0),
    ("panda_description/urdf/panda.urdf", "panda_link0", "panda_rightfinger", 1),
    ("pr2_description/urdf/pr2.urdf", "base_footprint", "l_gripper_tool_frame", 0),
    ("pr2_description/urdf/pr2.urdf", "base_footprint", "r_gripper_r_finger_tip_link", 2),
    ("baxter_description/urdf/baxter.urdf", "base", "right_gripper", 0),
    ("baxter_description/urdf/baxter.urdf", "base", "l_gripper_r_finger_tip", 1),
    ("xarm_description/urdf/xarm7.urdf", None, None, 0),
    ("kinova_description/robots/kinova.urdf", None, "j2s6s200_end_effector", 0),
    ("tiago_description/robots/tiago.urdf", "base_footprint", "arm_tool_link", 0),
]


@pytest.fixture(scope="module")
def robots_dir():
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.fail(HINT)
    path = str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))
    assert os.path.isdir(path), f"{path}: not found ({HINT})"
    return path


def reference(path):
    try:
        import yourdfpy
    except ImportError:
        pytest.fail(HINT)
    return yourdfpy.URDF.load(path, load_meshes=False, build_scene_graph=True, load_collision_meshes=False,
                              build_collision_scene_graph=False)


def reference_fk(ref, base, tip, names, q):
    cfg = {n: 0.0 for n in ref.actuated_joint_names}
    cfg.update(zip(names, q))
    ref.update_cfg(cfg)
    return ref.get_transform(frame_to=tip, frame_from=base)


@pytest.mark.parametrize("rel,base,tip,n_mimic", CHAINS, ids=[f"{c[0].split('/')[-1]}:{c[2]}" for c in CHAINS])
def test_chain_matches_an_independent_fk(robots_dir, rel, base, tip, n_mimic):
    path = os.path.join(robots_dir, rel)
    with open(path, encoding="utf-8") as f:
        xml = f.read()
    chain = chain_from_urdf(xml, "r", base_link=base, tip_link=tip)
    model = read_urdf(xml)
    base, tip = base or model.roots[0], tip or model.leaves[0]
    ref = reference(path)
    mimic = [j for j in chain.all_joints if model.joints[j.name].mimic is not None]
    assert len(mimic) == n_mimic
    assert isinstance(chain, CoupledChain) == (n_mimic > 0)
    # the inputs are independent joints only: never a mimic joint, each an actuated joint of the robot
    assert not set(chain.joint_names) & {j.name for j in mimic}
    assert set(chain.joint_names) <= set(ref.actuated_joint_names)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(100):
        q = np.array([rng.uniform(*j.limits) for j in chain.joints])
        worst = max(worst, float(np.max(np.abs(chain.fk(q) - reference_fk(ref, base, tip, chain.joint_names, q)))))
    assert worst < 1e-9, worst


def test_pr2_imports_where_urdf_parser_py_refuses_it(robots_dir):
    with open(os.path.join(robots_dir, "pr2_description/urdf/pr2.urdf"), encoding="utf-8") as f:
        xml = f.read()
    assert "<transmission" in xml and "<gazebo" in xml
    with pytest.raises(ValueError, match="transmission"):
        parse_urdf(xml)                                    # urdf_parser_py: the wrist transmission
    chain = chain_from_urdf(xml, "pr2", base_link="base_footprint", tip_link="r_gripper_r_finger_tip_link")
    kinds = {j.name: j.kind for j in chain.joints}
    assert kinds["torso_lift_joint"] == "prismatic" and "r_gripper_l_finger_joint" in kinds   # off-chain master
    assert chain.joints[list(kinds).index("torso_lift_joint")].zero_sigma == pytest.approx(1e-4)


def test_a_mimic_chain_in_a_scene_builds_the_graph_the_reference_predicts(robots_dir, tmp_path):
    """Unknown joints (IK) and measured joints (a contact) both go through the mimic expansion."""
    path = os.path.join(robots_dir, "pr2_description/urdf/pr2.urdf")
    tip = "r_gripper_r_finger_tip_link"
    base = {"urdf": {"path": path, "base_link": "base_footprint", "tip_link": tip},
            "joint_zero": {"type": "gaussian", "mu": 0.0, "sigma": 0.01}, "limits": {"default": [-2.0, 2.0]}}
    scene = {"scene": {"name": "pr2"},
             "robots": {"ik": dict(copy.deepcopy(base), joints="unknown"),
                        "probe": dict(copy.deepcopy(base), joints="measured")},
             "entities": {"plate": {"type": "face", "rectangle": [1.0, 1.0]}},
             "links": {"plate": {"parent": "world", "child": "plate", "pose": {"tz": 0.5}}},
             "measurements": {"touch": {"kind": "touch_probe", "robot": "probe", "faces": ["plate"],
                                        "distribution": {"tz": {"type": "half_gaussian", "sigma": 0.001}}}}}
    file = tmp_path / "pr2.yaml"
    file.write_text(yaml.safe_dump(scene))
    sc = load_scene(str(file))
    chain = sc.robots["ik"].chain
    names = chain.joint_names
    assert [u.name for u in sc.robots["ik"].joint_unknowns] == names and len(names) == 9
    for j in chain.joints:                                # limits.default: revolute joints only
        assert j.limits == ((-2.0, 2.0) if j.kind == "revolute" else (0.0, 0.31))     # the URDF's torso lift
    q = np.array([0.2, -0.5, 0.3, -1.0, 0.4, -0.3, 0.7, 0.35, 0.1])
    q[names.index("torso_lift_joint")] = 0.15
    builder = sc.builder()
    builder.add_contact(sc.validator.check(Contact("plate", names, q)))
    m = Model(builder.graph, extra_frames=["ik/tool", "c0/tip"])
    X = np.zeros((1, m.dx))
    for n, v in zip(names, q):
        X[0, m.x_index[n]] = v
    T = m.frame_poses(["ik/tool", "c0/tip"], X, m.l_moments()[0][None, None, :]).reshape(2, 4, 4)
    ref = reference_fk(reference(path), "base_footprint", tip, names, q)
    assert np.max(np.abs(T - ref)) < 1e-9
