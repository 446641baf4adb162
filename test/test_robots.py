"""Serial chains: the DH product, expression-valued DH fields and tool, graph links against numeric FK."""

import math
import os

import numpy as np
import pytest

from bayes_cad_ros.core.distributions import Gaussian
from bayes_cad_ros.core.expressions import Expr
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.robots import FIXED, RX90_DH, ChainJoint, SerialChain, rx90
from bayes_cad_ros.scene.urdf import chain_from_urdf


def textbook_dh(q, rows, tool):
    """Standard DH written out: prod Rz(theta) Tz(d) Tx(a) Rx(alpha), then the tool point."""
    T = np.eye(4)
    for qi, (d, a, al, off) in zip(q, rows):
        th = qi + off
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(al), math.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])
    return T[:3, :3] @ tool + T[:3, 3]


def symbolic_rx90(tool=("tx", "ty", "tz", 0, 0, 0), alpha_last=0.0):
    rows = []
    for i, (d, a, al, off) in enumerate(RX90_DH):
        rows.append(dict(name=f"j{i + 1}", d="d4" if i == 3 else d, a=Expr.of("a2") if i == 1 else a,
                         alpha=alpha_last if i == 5 else al, offset=Expr.of(off) + f"z{i + 1}"))
    return SerialChain.from_dh("arm", rows, tool=tool)


VALUES = {"a2": 0.4512, "d4": 0.4489, "tx": 0.0013, "ty": -0.0007, "tz": 0.1011,
          **{f"z{i}": 0.01 * (-1) ** i * i for i in range(1, 7)}}


def test_numeric_rx90_is_the_textbook_dh_product():
    arm = rx90(tool=(0.001, -0.002, 0.1, 0, 0, 0))
    assert not arm.symbolic and arm.variables() == set()
    rng = np.random.default_rng(0)
    for q in rng.uniform(-3, 3, (20, 6)):
        np.testing.assert_allclose(arm.fk(q)[:3, 3], textbook_dh(q, RX90_DH, np.array([0.001, -0.002, 0.1])), atol=1e-12)


def test_expression_valued_dh_fields_and_tool():
    arm = symbolic_rx90()
    assert arm.symbolic and arm.variables() == set(VALUES)
    rows = [(VALUES["d4"] if i == 3 else d, VALUES["a2"] if i == 1 else a, al, off + VALUES[f"z{i + 1}"])
            for i, (d, a, al, off) in enumerate(RX90_DH)]
    tool = np.array([VALUES["tx"], VALUES["ty"], VALUES["tz"]])
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, (50, 6))
    fk = arm.fk(q, values=VALUES)
    bound = arm.bind(VALUES)
    assert not bound.symbolic
    np.testing.assert_allclose(bound.fk(q), fk, atol=1e-13)
    for k in range(5):
        np.testing.assert_allclose(fk[k, :3, 3], textbook_dh(q[k], rows, tool), atol=1e-12)
    # the last DH step was folded into the (affine) tool: one frame per joint, as for numeric arms
    assert [j.kind for j in arm.all_joints] == ["revolute"] * 6
    with pytest.raises(ValueError, match=r"robot 'arm' depends on \['a2', 'd4', 'tx'"):
        arm.fk(q)
    with pytest.raises(ValueError, match="tool depends on"):
        arm.tool


def test_batched_values_are_posterior_samples():
    arm = symbolic_rx90()
    rng = np.random.default_rng(2)
    S = {k: v + rng.normal(0, 1e-3, 30) for k, v in VALUES.items()}
    q = rng.uniform(-2, 2, 6)
    batch = arm.fk(q, values=S)
    assert batch.shape == (30, 4, 4)
    for s in range(0, 30, 7):
        np.testing.assert_allclose(batch[s], arm.bind({k: v[s] for k, v in S.items()}).fk(q), atol=1e-13)
    grid = arm.fk(rng.uniform(-2, 2, (4, 6))[None], values={k: v[:, None] for k, v in S.items()})
    assert grid.shape == (30, 4, 4, 4)


def test_a_tool_rotation_expression_keeps_a_flange_joint():
    arm = symbolic_rx90(tool=("tx", 0, "tz", "rx", 0, 0))
    assert [j.kind for j in arm.all_joints][-1] == FIXED and arm.all_joints[-1].name == "j6_flange"
    v = dict(VALUES, rx=0.02)
    q = np.random.default_rng(3).uniform(-2, 2, 6)
    rows = [dict(name=f"j{i + 1}", d=v["d4"] if i == 3 else d, a=v["a2"] if i == 1 else a, alpha=al,
                 offset=off + v[f"z{i + 1}"]) for i, (d, a, al, off) in enumerate(RX90_DH)]
    ref = SerialChain.from_dh("n", rows, tool=(v["tx"], 0, v["tz"], v["rx"], 0, 0))
    np.testing.assert_allclose(arm.fk(q, values=v), ref.fk(q), atol=1e-13)


@pytest.mark.parametrize("tool", [("tx", "ty", "tz", 0, 0, 0), ("tx", 0, "tz", "rx", 0, 0)])
def test_graph_links_of_a_symbolic_chain_match_its_fk(tool):
    """The chain's graph links (X-dependent joint links) give the same tool pose as fk(values)."""
    arm = symbolic_rx90(tool=tool)
    g = KinematicGraph("world")
    names = sorted(arm.variables())
    for n in names:
        g.add_unknown(n, Gaussian(VALUES.get(n, 0.0), 0.01))
    g.attach("world", "arm/base", Link("arm/base"))
    q = np.random.default_rng(4).uniform(-2, 2, 6)
    tip = arm.add_to_graph(g, "c0", list(q), base_frame="arm/base")
    m = Model(g, extra_frames=[tip])
    rng = np.random.default_rng(5)
    X = np.array([[VALUES.get(n, 0.0) for n in m.x_names]]) + rng.normal(0, 1e-3, (7, len(names)))
    T = m.frame_poses([tip], X, np.zeros((1, 1, 0)))[0][:, 0]
    for p in range(len(X)):
        np.testing.assert_allclose(T[p], arm.fk(q, values=dict(zip(m.x_names, X[p]))), atol=1e-12)


def test_joint_origin_and_offset_accessors():
    j = ChainJoint("j", origin=(Expr.of("a") + 0.1, 0, 0, 0, 0, 0), offset=Expr.of("z"))
    assert j.symbolic and j.variables() == {"a", "z"}
    with pytest.raises(ValueError, match="origin depends on"):
        j.origin
    with pytest.raises(ValueError, match="offset depends on"):
        j.offset
    np.testing.assert_allclose(j.origin_at({"a": np.array([0.0, 1.0])})[:, 0], [0.1, 1.1])
    with pytest.raises(ValueError, match="prismatic joint's origin rotation must be numeric"):
        ChainJoint("p", kind="prismatic", origin=(0, 0, 0, "r", 0, 0))
    with pytest.raises(ValueError, match="a pose has 6 entries"):
        ChainJoint("p", origin=(0, 0, 0))


def test_shipped_urdf_and_dh_rx90_agree(repo_root):
    # the claim of config/urdf/rx90.urdf's header
    with open(os.path.join(repo_root, "config", "urdf", "rx90.urdf")) as f:
        urdf = chain_from_urdf(f.read(), "rx90", base_link="base_link", tip_link="flange")
    q = np.random.default_rng(6).uniform(-2.9, 2.9, (200, 6))
    assert np.max(np.abs(urdf.fk(q) - rx90().fk(q))) < 1e-9
