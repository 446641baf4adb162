"""Calibrated URDF export: FK of the written file (read back with urdf_parser_py) equals the calibrated model's."""

import os

import numpy as np
import pytest
import yaml

from bayes_cad_ros.core.expressions import Expr
from bayes_cad_ros.core.robots import FIXED, ChainJoint, SerialChain
from bayes_cad_ros.problems import self_calibration as sc
from bayes_cad_ros.scene.urdf import chain_from_urdf, parse_urdf
from bayes_cad_ros.scene.urdf_export import ExportError, export_calibration, source_urdf


def calibrated_values(seed=0):
    rng = np.random.default_rng(seed)
    return {n: float(sc.PRIORS[n].mu + 3.0 * sc.PRIORS[n].sigma * rng.standard_normal()) for n in sc.NAMES}


def result_doc(values):
    """A result JSON document as the solver writes it (parameters with map, std, ci95)."""
    params = [{"name": n, "unit": sc.UNITS[n], "map": v, "mean": v, "std": 1e-5 * (k + 1),
               "ci95": [v - 2e-5 * (k + 1), v + 2e-5 * (k + 1)]} for k, (n, v) in enumerate(values.items())]
    return {"problem": "rx90_self_calibration", "success": True, "message": "ok", "seed": 3, "parameters": params,
            "identifiability": {"condition_number": float("inf"), "observability_index_o1": 0.0,
                                "weak_directions": [{"message": "direction 10 [zero_j6 (1.00)] is not determined"}]}}


def joints(seed=1, n=500):
    return np.random.default_rng(seed).uniform(-2.9, 2.9, (n, 6))


def test_dh_robot_exports_a_generated_urdf_with_the_calibrated_fk(tmp_path):
    arm = sc.calibration_arm()
    values = calibrated_values()
    doc = result_doc(values)
    urdf_path, yaml_path = export_calibration(arm, doc, str(tmp_path / "calibrated.urdf"))
    assert yaml_path == str(tmp_path / "calibration.yaml")
    with open(urdf_path) as f:
        xml = f.read()
    robot = parse_urdf(xml)                                       # urdf_parser_py
    assert {j.name for j in robot.joints} >= {"j1", "j2", "j3", "j4", "j5", "j6", "flange_joint", "tool_joint"}
    back = chain_from_urdf(xml, "back", base_link="base_link", tip_link="tool")
    q = joints()
    assert np.max(np.abs(back.fk(q) - arm.fk(q, values=values))) < 1e-9
    # the flange link is the last DH step alone, without the probe
    flange = chain_from_urdf(xml, "f", base_link="base_link", tip_link="flange")
    tool = np.array([values["tool_tx"], values["tool_ty"], values["tool_tz"]])
    T = flange.fk(q)
    np.testing.assert_allclose(np.einsum("...ij,j->...i", T[..., :3, :3], tool) + T[..., :3, 3],
                               arm.fk(q, values=values)[..., :3, 3], atol=1e-12)
    with open(yaml_path) as f:
        cal = yaml.safe_load(f)
    assert cal["robot"] == "arm" and cal["urdf"] == "calibrated.urdf" and cal["tool_link"] == "tool"
    for p in doc["parameters"]:
        got = cal["parameters"][p["name"]]
        assert got["value"] == p["map"] and got["std"] == p["std"] and got["ci95"] == p["ci95"]
        assert got["in_robot"] and got["unit"] == p["unit"]
    assert cal["identifiability"]["condition_number"] is None          # infinite: written as null
    assert "zero_j6" in cal["identifiability"]["weak_directions"][0]


def urdf_robot_with_unknowns(xml):
    """The shipped RX90 URDF with unknown joint zeros, a corrected j3 origin (a2) and a probe tip."""
    nominal = chain_from_urdf(xml, "arm", base_link="base_link", tip_link="flange", tool=(0, 0, 0.1, 0, 0, 0))
    out = []
    for k, j in enumerate(nominal.all_joints):
        origin = list(j.origin)
        if j.name == "j3":
            origin[0] = Expr.of(origin[0]) + Expr.of("a2") - 0.45
        offset = Expr.of(f"zero_j{k + 1}") if j.kind != FIXED else 0.0
        out.append(ChainJoint(j.name, j.kind, origin=origin, offset=offset, limits=j.limits))
    t = nominal.tool
    tool = [Expr.of("tool_tx") + t[0], Expr.of("tool_ty") + t[1], Expr.of("tool_tz") + (t[2] - 0.1)] + list(t[3:])
    return SerialChain("arm", out, tool=tool)


def test_urdf_robot_keeps_its_file_with_corrected_origins(repo_root, tmp_path):
    with open(os.path.join(repo_root, "config", "urdf", "rx90.urdf")) as f:
        xml = f.read()
    arm = urdf_robot_with_unknowns(xml)
    values = calibrated_values(2)
    values.pop("d4")
    urdf_path, _ = export_calibration(arm, values, str(tmp_path / "rx90_calibrated.urdf"), source_xml=xml,
                                      base_link="base_link", tip_link="flange", tool_link="probe_tip")
    with open(urdf_path) as f:
        out = f.read()
    assert "Staubli RX90 kinematics" in out                       # the original header comment survives
    back = chain_from_urdf(out, "back", base_link="base_link", tip_link="probe_tip")
    q = joints(3)
    assert np.max(np.abs(back.fk(q) - arm.fk(q, values=values))) < 1e-9
    # limits, names and the untouched flange joint are as in the source
    src, new = parse_urdf(xml), parse_urdf(out)
    for a, b in zip(src.joints, new.joints):
        assert a.name == b.name and a.type == b.type
        if a.limit is not None:
            assert (a.limit.lower, a.limit.upper) == (b.limit.lower, b.limit.upper)
    # at the nominal values the corrected file is the source (to rounding)
    nominal = {n: sc.PRIORS[n].mu for n in values}
    same = chain_from_urdf(source_urdf(xml, arm, nominal, "base_link", "flange"), "s", base_link="base_link",
                           tip_link="flange")
    ref = chain_from_urdf(xml, "r", base_link="base_link", tip_link="flange")
    assert np.max(np.abs(same.fk(q) - ref.fk(q))) < 1e-12


def test_export_refuses_missing_values_and_clashing_links(repo_root, tmp_path):
    arm = sc.calibration_arm()
    values = calibrated_values()
    del values["a2"]
    with pytest.raises(ExportError, match=r"depends on \['a2'\]"):
        export_calibration(arm, values, str(tmp_path / "x.urdf"))
    with open(os.path.join(repo_root, "config", "urdf", "rx90.urdf")) as f:
        xml = f.read()
    with pytest.raises(ExportError, match="already has a link 'flange'"):
        source_urdf(xml, urdf_robot_with_unknowns(xml), calibrated_values(), "base_link", "flange", tool_link="flange")
    with pytest.raises(ExportError, match="no chain from 'base_link' to 'nowhere'"):
        source_urdf(xml, urdf_robot_with_unknowns(xml), calibrated_values(), "base_link", "nowhere")
