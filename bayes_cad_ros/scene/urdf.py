"""URDF -> :class:`~bayes_cad_ros.core.robots.SerialChain`, parsed with urdf_parser_py.

The chain runs from ``base_link`` to ``tip_link``.  URDF joints move about (along) an
arbitrary ``axis`` (default x); our link parameterisation moves about (along) the local
z axis, so each moving joint's origin is followed by a fixed rotation ``A`` taking z to
the axis, and the next origin is preceded by ``A^T``: the frames between joints differ
from the URDF link frames, but the tip frame (and every pose along the chain) is the
same.  Revolute, continuous, prismatic and fixed joints are supported.
"""

import contextlib
import io
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.distributions import Distribution, Gaussian
from ..core.poses import mat, vect
from ..core.robots import FIXED, PRISMATIC, REVOLUTE, ChainJoint, SerialChain


URDF_KINDS = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC, "fixed": FIXED}


class UrdfError(ValueError):
    """A URDF that does not parse or has no usable chain."""


def _origin(joint: Any) -> np.ndarray:
    o = joint.origin
    T = np.eye(4)
    if o is not None:
        if o.rpy is not None:
            T[:3, :3] = Rotation.from_euler("xyz", o.rpy).as_matrix()     # URDF rpy: fixed axes x, y, z
        if o.xyz is not None:
            T[:3, 3] = o.xyz
    return T


def _align(axis: Sequence[float]) -> np.ndarray:
    """Rotation matrix taking e_z to the unit vector ``axis``."""
    a = np.asarray(axis, dtype=float)
    n = np.linalg.norm(a)
    if n < 1e-12:
        raise UrdfError("joint axis has zero length")
    a = a / n
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, a)
    s, c = np.linalg.norm(v), float(z @ a)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return Rotation.from_rotvec(v / s * math.atan2(s, c)).as_matrix()


def parse_urdf(xml: str | bytes) -> Any:
    """Parse URDF XML text into urdf_parser_py's ``URDF``; raises UrdfError with the parser's complaint."""
    try:
        from urdf_parser_py.urdf import URDF
    except ImportError as exc:            # pragma: no cover - a dependency of the package
        raise UrdfError(f"urdf_parser_py is not installed ({exc})") from None
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            robot = URDF.from_xml_string(xml.encode("utf-8") if isinstance(xml, str) else xml)
    except Exception as exc:  # the parser raises many kinds (lxml, AssertionError, ...)
        raise UrdfError(f"URDF does not parse: {exc}") from None
    if robot is None or not robot.links:
        raise UrdfError("URDF does not parse: no links")
    return robot


def _joint_path(robot: Any, base_link: str | None, tip_link: str | None) -> list[Any]:
    """URDF joints from ``base_link`` (default: the root) to ``tip_link`` (default: the one leaf)."""
    by_child = {j.child: j for j in robot.joints}
    base_link = base_link or robot.get_root()
    if tip_link is None:
        leaves = [lk.name for lk in robot.links if lk.name not in {j.parent for j in robot.joints}]
        if len(leaves) != 1:
            raise UrdfError(f"URDF has several leaf links {sorted(leaves)}: give tip_link")
        tip_link = leaves[0]
    names = {lk.name for lk in robot.links}
    for label, link in (("base_link", base_link), ("tip_link", tip_link)):
        if link not in names:
            raise UrdfError(f"{label} {link!r} is not a link of the URDF (links: {sorted(names)})")
    path, cur = [], tip_link
    while cur != base_link:
        if cur not in by_child:
            raise UrdfError(f"no chain from {base_link!r} to {tip_link!r}")
        path.append(by_child[cur])
        cur = by_child[cur].parent
    return path[::-1]


def _limits(j: Any, kind: str, limits: dict[str, tuple[float, float]]) -> tuple[float, float]:
    if j.name in limits:
        return limits[j.name]
    if j.type == "continuous" or j.limit is None:
        return (-math.pi, math.pi) if kind == REVOLUTE else (-1.0, 1.0)
    return (float(j.limit.lower), float(j.limit.upper))


def chain_from_urdf(xml: str | bytes, name: str, base_link: str | None = None, tip_link: str | None = None,
                    zero_priors: dict[str, Distribution] | None = None,
                    limits: dict[str, tuple[float, float]] | None = None, base: Sequence[float] = (0, 0, 0, 0, 0, 0),
                    tool: Sequence[float] = (0, 0, 0, 0, 0, 0), default_zero: Distribution | None = None) -> SerialChain:
    """Return the serial chain from ``base_link`` to ``tip_link`` of a URDF.

    Parameters
    ----------
    xml : str or bytes
        The URDF (a ``robot_description``).
    name : str
        The chain's name.
    base_link, tip_link : str, optional
        Default: the root link, and the only leaf link.
    zero_priors : dict, optional
        Per-joint laws of the joint zeros (default ``default_zero``, else N(0, 0.01 rad) or
        N(0, 0.1 mm) for prismatic joints).
    limits : dict, optional
        Per-joint ``(low, high)``; otherwise the URDF's (continuous joints: +-pi).
    base, tool : sequence of 6 floats
        Base pose in its parent frame and tool pose after the tip link.
    default_zero : Distribution, optional

    Returns
    -------
    SerialChain

    Raises
    ------
    UrdfError
    """
    zero_priors, limits = zero_priors or {}, limits or {}
    joints = []
    pre = np.eye(4)                     # A^T of the previous moving joint
    for j in _joint_path(parse_urdf(xml), base_link, tip_link):
        kind = URDF_KINDS.get(j.type)
        if kind is None:
            raise UrdfError(f"joint {j.name!r}: type {j.type!r} is not supported (revolute, continuous, prismatic, fixed)")
        T = pre @ _origin(j)
        if kind == FIXED:
            joints.append(ChainJoint(j.name, FIXED, origin=vect(T)))
            pre = np.eye(4)
            continue
        A = np.eye(4)
        A[:3, :3] = _align(j.axis if j.axis is not None else (1.0, 0.0, 0.0))
        prior = zero_priors.get(j.name, default_zero)
        if prior is None:
            prior = Gaussian(0.0, 0.01 if kind == REVOLUTE else 1e-4)
        joints.append(ChainJoint(j.name, kind, origin=vect(T @ A), zero_prior=prior, limits=_limits(j, kind, limits)))
        pre = A.T
    return SerialChain(name, joints, base=base, tool=vect(pre @ mat(tool)))


def _xyz_rpy(T: np.ndarray) -> tuple[str, str]:
    """URDF origin strings for a transform (rpy exact even at gimbal lock)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)      # gimbal lock: scipy still returns exact angles
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    assert np.allclose(Rotation.from_euler("xyz", rpy).as_matrix(), T[:3, :3], atol=1e-12)
    fmt = " ".join(["{:.17g}"] * 3)
    return fmt.format(*T[:3, 3]), fmt.format(*rpy)


def dh_to_urdf(chain_name: str, dh_rows: Sequence[Sequence[float]], tip_offset: Sequence[float] | None = None) -> str:
    """Return URDF text realising a standard DH table, no meshes.

    ``dh_rows`` are ``(d, a, alpha, offset, low, high)``; ``tip_offset`` an optional pose
    after the last frame.

    Joint i's origin is ``D_{i-1} Rz(offset_i)`` (the offset folded into the origin),
    its axis z; an optional fixed joint carries the last ``D_n`` (and ``tip_offset``).
    """
    lines = ['<?xml version="1.0"?>', f'<robot name="{chain_name}">', '  <link name="base_link"/>']
    prev = np.zeros(6)
    parent = "base_link"
    for i, (d, a, alpha, offset, lo, hi) in enumerate(dh_rows, start=1):
        xyz, rpy = _xyz_rpy(mat(prev) @ mat([0, 0, 0, 0, 0, offset]))
        child = f"link{i}"
        lines += [f'  <link name="{child}"/>',
                  f'  <joint name="j{i}" type="revolute">',
                  f'    <parent link="{parent}"/>', f'    <child link="{child}"/>',
                  f'    <origin xyz="{xyz}" rpy="{rpy}"/>',
                  '    <axis xyz="0 0 1"/>',
                  f'    <limit lower="{float(lo):.17g}" upper="{float(hi):.17g}" effort="100" velocity="2"/>',
                  '  </joint>']
        parent = child
        prev = np.array([a, 0.0, d, alpha, 0.0, 0.0])
    xyz, rpy = _xyz_rpy(mat(prev) @ (mat(tip_offset) if tip_offset is not None else np.eye(4)))
    lines += ['  <link name="flange"/>', '  <joint name="flange_joint" type="fixed">',
              f'    <parent link="{parent}"/>', '    <child link="flange"/>',
              f'    <origin xyz="{xyz}" rpy="{rpy}"/>',
              '  </joint>', '</robot>']
    return "\n".join(lines) + "\n"
