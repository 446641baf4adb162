"""Calibrated robot descriptions: a URDF of the calibrated arm and its ``calibration.yaml``.

* A DH robot (or any :class:`~bayes_cad_ros.core.robots.SerialChain`) gets a generated
  URDF: joint ``k``'s origin is the chain's origin ``O_k`` with the joint offset (nominal
  offset plus calibrated zero) folded in, ``O_k Rz(offset_k)``, axis z; fixed joints
  keep their origins; a fixed joint carries the last DH step to a ``flange`` link when
  the chain kept it apart, and another the probe tip to the tool link.
* A URDF robot gets its original file back with the joint origins along the calibrated
  chain corrected and the tool link added; everything else (meshes, inertias, other
  branches, comments) is kept.  The importer (:mod:`.urdf`) turns URDF joint ``k`` into
  ``O_k = P_k U_k A_k`` (``U_k`` the URDF origin, ``A_k`` the rotation taking z to the
  joint axis, ``P_k = A_{k-1}^T`` after a moving joint, else identity).  The nominal
  import gives ``A_k = U_k^-1 P_k^-1 O_k``, so the corrected origin is
  ``U_k' = P_k^-1 O_k' M(offset_k') A_k^-1`` (``M`` the joint's motion): importing the
  written file reproduces the calibrated chain exactly.

The base pose (the robot's placement in the cell) is not part of the URDF; it is
written to ``calibration.yaml`` with every calibrated value, its standard deviation and
95 % interval.
"""

import math
import os
import re
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from typing import Any, Optional, Tuple, Union

import numpy as np
import yaml

from ..core.poses import invert, mat
from ..core.robots import FIXED, PRISMATIC, REVOLUTE, SerialChain
from ..errors import BayesCadError
from .urdf import chain_from_urdf


_PROLOG = re.compile(r"\A(?:\s+|<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^>]*>)*", re.DOTALL)


class ExportError(BayesCadError, ValueError):
    """A robot or result that cannot be exported, with the reason."""


# a result: a SolveResult (or anything with as_dict), its JSON document, or {name: value}
Result = Union[Any, Mapping[str, Any]]


def origin_attributes(T: np.ndarray) -> Tuple[str, str]:
    """URDF ``xyz`` and ``rpy`` strings of a transform (4, 4), exact to double precision."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)          # gimbal lock: the angles are still exact
        from scipy.spatial.transform import Rotation     # lazy: `bayes-cad check` never needs it
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    fmt = " ".join(["{:.17g}"] * 3)

    def clean(v: np.ndarray) -> list[float]:    # products of cos(pi/2) leave 1e-64 debris; -0.0 reads badly
        return [0.0 if abs(x) < 1e-20 else float(x) for x in v]
    return fmt.format(*clean(T[:3, 3])), fmt.format(*clean(rpy))


def _values_from(result: Result) -> dict[str, float]:
    """{name: MAP value} from a SolveResult, its JSON dict or a plain mapping of numbers."""
    if hasattr(result, "as_dict"):
        result = result.as_dict(samples=0)
    if isinstance(result, dict) and "parameters" in result:
        return {p["name"]: float(p["map"]) for p in result["parameters"]}
    return {k: float(v) for k, v in dict(result).items()}


def _check(chain: SerialChain, values: Mapping[str, float]) -> None:
    missing = sorted(chain.variables() - set(values))
    if missing:
        raise ExportError(f"robot {chain.name!r} depends on {missing}, which the result does not give")


def _motion(kind: str, value: float) -> np.ndarray:
    """Return the joint motion by ``value``: Rz (revolute), Tz (prismatic), identity (fixed)."""
    if kind == REVOLUTE:
        return mat([0, 0, 0, 0, 0, value])
    if kind == PRISMATIC:
        return mat([0, 0, value, 0, 0, 0])
    return np.eye(4)


def _joint_xml(name: str, kind: str, parent: str, child: str, T: np.ndarray,
               limits: Optional[Tuple[float, float]] = None) -> list[str]:
    xyz, rpy = origin_attributes(T)
    lines = [f'  <joint name="{name}" type="{kind}">', f'    <parent link="{parent}"/>', f'    <child link="{child}"/>',
             f'    <origin xyz="{xyz}" rpy="{rpy}"/>']
    if kind != FIXED:
        assert limits is not None
        lo, hi = limits
        lines += ['    <axis xyz="0 0 1"/>',
                  f'    <limit lower="{lo:.17g}" upper="{hi:.17g}" effort="100" velocity="2"/>']
    return lines + ["  </joint>"]


def chain_urdf(chain: SerialChain, values: Mapping[str, float], robot_name: Optional[str] = None,
               tool_link: str = "tool") -> str:
    """Return a generated URDF text of a chain (e.g. a DH robot) at calibrated ``values`` (no meshes)."""
    _check(chain, values)
    name = robot_name or chain.name
    lines = ['<?xml version="1.0"?>',
             f'<!-- {name}: calibrated kinematics written by bayes_cad_ros (scene/urdf_export.py); '
             'values and standard deviations in calibration.yaml beside this file -->',
             f'<robot name="{name}">', '  <link name="base_link"/>']
    parent = "base_link"
    for i, j in enumerate(chain.all_joints, start=1):
        child = f"link{i}"
        T = mat(j.origin_at(values)) @ _motion(j.kind, float(j.offset_at(values)) if j.kind != FIXED else 0.0)
        lines += [f'  <link name="{child}"/>'] + _joint_xml(j.name, j.kind, parent, child, T, j.limits)
        parent = child
    split = getattr(chain, "flange_split", None)
    if split is not None:
        flange, tool = (mat(np.array([e.evaluate(values) for e in part], dtype=float)) for part in split)
        lines += ['  <link name="flange"/>'] + _joint_xml("flange_joint", FIXED, parent, "flange", flange)
        parent = "flange"
    else:
        tool = _tool_matrix(chain, values)
    lines += [f'  <link name="{tool_link}"/>'] + _joint_xml(f"{tool_link}_joint", FIXED, parent, tool_link, tool)
    return "\n".join(lines + ["</robot>"]) + "\n"


def _tool_matrix(chain: SerialChain, values: Mapping[str, float]) -> np.ndarray:
    return mat(np.array([e.evaluate(values) for e in chain.tool_exprs], dtype=float))


def _path(root: ET.Element, base_link: str, tip_link: str) -> list[ET.Element]:
    """URDF joint elements from ``base_link`` to ``tip_link``, in chain order."""
    by_child: dict[Optional[str], ET.Element] = {}
    for j in root.findall("joint"):
        c = j.find("child")
        if c is not None:
            by_child[c.get("link")] = j
    path, cur = [], tip_link
    while cur != base_link:
        if cur not in by_child:
            raise ExportError(f"the URDF has no chain from {base_link!r} to {tip_link!r}")
        path.append(by_child[cur])
        parent = by_child[cur].find("parent")
        link = parent.get("link") if parent is not None else None
        if link is None:
            raise ExportError(f"URDF joint {by_child[cur].get('name')!r} has no parent link")
        cur = link
    return path[::-1]


def _urdf_origin(joint_el: ET.Element) -> np.ndarray:
    T = np.eye(4)
    o = joint_el.find("origin")
    if o is not None:
        from scipy.spatial.transform import Rotation     # lazy: `bayes-cad check` never needs it
        T[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in o.get("rpy", "0 0 0").split()]).as_matrix()
        T[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
    return T


def corrected_origins(source_xml: str, chain: SerialChain, values: Mapping[str, float], base_link: str,
                      tip_link: str) -> Tuple[dict[str, np.ndarray], np.ndarray]:
    """Return the corrected URDF origins {joint: (4, 4)} and the tool in the tip link's frame (4, 4)."""
    _check(chain, values)
    root = ET.fromstring(source_xml)
    path = _path(root, base_link, tip_link)
    nominal = chain_from_urdf(source_xml, chain.name, base_link=base_link, tip_link=tip_link)
    if [j.name for j in nominal.all_joints] != [j.name for j in chain.all_joints]:
        raise ExportError(f"robot {chain.name!r}: its joints {[j.name for j in chain.all_joints]} are not the URDF "
                          f"chain {[j.name for j in nominal.all_joints]} from {base_link!r} to {tip_link!r}")
    out, P = {}, np.eye(4)
    for el, jn, jc in zip(path, nominal.all_joints, chain.all_joints):
        U = _urdf_origin(el)
        A = invert(U) @ invert(P) @ mat(jn.origin)            # A_k = U_k^-1 P_k^-1 O_k (identity if fixed)
        A[:3, 3] = 0.0
        motion = _motion(jc.kind, float(jc.offset_at(values)) if jc.kind != FIXED else 0.0)
        out[jc.name] = invert(P) @ mat(jc.origin_at(values)) @ motion @ invert(A)
        P = A.T.copy() if jc.kind != FIXED else np.eye(4)
        P[3, :3] = 0.0
    return out, invert(P) @ _tool_matrix(chain, values)


def source_urdf(source_xml: str, chain: SerialChain, values: Mapping[str, float], base_link: str, tip_link: str,
                tool_link: str = "tool") -> str:
    """Return the original URDF text with corrected joint origins along the chain and the tool link added."""
    origins, tool = corrected_origins(source_xml, chain, values, base_link, tip_link)
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(source_xml, parser=parser)
    if any(lk.get("name") == tool_link for lk in root.findall("link")):
        raise ExportError(f"the URDF already has a link {tool_link!r}; choose another tool link name")
    for el in _path(root, base_link, tip_link):
        o = el.find("origin")
        if o is None:
            o = ET.SubElement(el, "origin")
        o.set("xyz", origin_attributes(origins[el.get("name", "")])[0])
        o.set("rpy", origin_attributes(origins[el.get("name", "")])[1])
    root.append(ET.Comment(" calibrated by bayes_cad_ros: joint origins along the chain corrected, "
                           "tool link added; values and std in calibration.yaml "))
    ET.SubElement(root, "link", name=tool_link)
    j = ET.SubElement(root, "joint", name=f"{tool_link}_joint", type="fixed")
    ET.SubElement(j, "parent", link=tip_link)
    ET.SubElement(j, "child", link=tool_link)
    xyz, rpy = origin_attributes(tool)
    ET.SubElement(j, "origin", xyz=xyz, rpy=rpy)
    ET.indent(root, "  ")
    # ElementTree drops what precedes the root element (declaration, header comments): keep it
    head = _PROLOG.match(source_xml)               # matches at least the empty string
    prolog = head.group(0).rstrip() if head else ""
    if not prolog.startswith("<?xml"):
        prolog = '<?xml version="1.0"?>\n' + prolog
    return prolog.rstrip() + "\n" + ET.tostring(root, encoding="unicode") + "\n"


def calibration_yaml(result: Result, chain: SerialChain, urdf_file: Optional[str] = None,
                     tool_link: str = "tool") -> str:
    """Return the ``calibration.yaml`` text: every calibrated value with its std and 95 % interval."""
    doc = result.as_dict(samples=0) if hasattr(result, "as_dict") else dict(result)
    used = chain.variables()
    params = {}
    for p in doc.get("parameters", []):
        params[p["name"]] = {"unit": p.get("unit"), "value": p["map"], "std": p.get("std"),
                             "ci95": list(p["ci95"]) if p.get("ci95") is not None else None,
                             "in_robot": p["name"] in used}
    out = {"robot": chain.name, "urdf": urdf_file, "tool_link": tool_link, "problem": doc.get("problem"),
           "seed": doc.get("seed"), "success": doc.get("success"), "message": doc.get("message"),
           "base_pose": [float(v) for v in chain.base], "parameters": params}
    ident = doc.get("identifiability")
    if ident:
        out["identifiability"] = {"condition_number": _finite(ident.get("condition_number")),
                                  "observability_index_o1": ident.get("observability_index_o1"),
                                  "weak_directions": [w["message"] for w in ident.get("weak_directions", [])]}
    head = ("# Calibrated kinematic parameters (SI units: m, rad) with their posterior standard deviations and\n"
            "# 95 % intervals, written by bayes_cad_ros beside the calibrated URDF.  base_pose: tx ty tz rx ry rz\n"
            "# of the robot's base in the scene (not part of the URDF).\n")
    return head + yaml.safe_dump(out, sort_keys=False, default_flow_style=None, width=120)


def _finite(v: Optional[float]) -> Optional[float]:
    return None if v is None or not math.isfinite(v) else float(v)


def export_calibration(chain: SerialChain, result: Result, urdf_path: str, source_xml: Optional[str] = None,
                       base_link: Optional[str] = None, tip_link: Optional[str] = None,
                       tool_link: str = "tool") -> Tuple[str, str]:
    """Write the calibrated URDF and ``calibration.yaml`` beside it; returns both paths.

    ``source_xml``: the robot's original URDF (then ``base_link``/``tip_link`` name the
    calibrated chain); without it a URDF is generated from the chain.
    """
    values = _values_from(result)
    if source_xml is not None:
        if base_link is None or tip_link is None:
            raise ExportError("a URDF robot needs base_link and tip_link to export its calibrated chain")
        text = source_urdf(source_xml, chain, values, base_link, tip_link, tool_link)
    else:
        text = chain_urdf(chain, values, tool_link=tool_link)
    directory = os.path.dirname(os.path.abspath(urdf_path))
    yaml_path = os.path.join(directory, "calibration.yaml")
    with open(urdf_path, "w", encoding="utf-8") as f:
        f.write(text)
    with open(yaml_path, "w", encoding="utf-8") as f:
        f.write(calibration_yaml(result, chain, os.path.basename(urdf_path), tool_link))
    return urdf_path, yaml_path
