"""The ``robots:`` section: serial arms from a DH table or a URDF, and how their joints enter.

A robot block gives its chain (``dh:`` rows or ``urdf:``), its base (parent frame and
pose), a tool pose, the laws of its joint zeros and its joint limits, and whether its
joints are ``measured`` (readings come with each contact) or ``unknown`` (IK: the angles
are unknowns with priors over the limits, and the limits are inequality constraints).

DH fields and the tool pose are numbers today: they are read in :func:`_dh_row` and
:func:`_constant_pose`, the two places to change when they may be expressions of unknowns.
"""

import math
import os
from dataclasses import replace
from typing import Any

from ..core import distributions as D
from ..core.robots import SerialChain
from ..safe_input import InputError, read_text
from .schema import Node, ParseContext
from .specs import ConstraintSpec, RobotSpec, UnknownSpec
from .urdf import MAX_URDF_BYTES, UrdfError, chain_from_urdf

ROBOT_KEYS = {"dh", "urdf", "base", "tool", "joint_zero", "joint_zeros", "limits", "joints", "joint_prior", "tool_frame"}
DH_DEFAULT_LIMITS = (-math.radians(170), math.radians(170))


def _limits(n: Node) -> dict[str, tuple[float, float]]:
    out = {}
    for k, v in n.get("limits", {}).items():
        lv = v.list(length=2)
        lo, hi = lv[0].number(), lv[1].number()
        if not lo < hi:
            raise lv[1].error(f"a number > {lo} (limits are [low, high])")
        out[k] = (lo, hi)
    return out


def _constant_pose(n: Node, key: str) -> list[float]:
    """Read a constant pose (the tool, the base), zero when missing."""
    return n.get(key).number_pose() if n.has(key) else [0.0] * 6


def _dh_row(jn: Node, zeros: dict[str, D.Distribution], default_zero: D.Distribution,
            limits: dict[str, tuple[float, float]]) -> dict[str, Any]:
    jn.mapping(allowed={"name", "d", "a", "alpha", "offset"}, required=("name",))
    name = jn.get("name").string()
    return dict(name=name, d=jn.get("d", 0.0).number(), a=jn.get("a", 0.0).number(),
                alpha=jn.get("alpha", 0.0).number(), offset=jn.get("offset", 0.0).number(),
                zero_prior=zeros.get(name, default_zero), limits=limits.get(name, limits.get("default", DH_DEFAULT_LIMITS)))


def _dh_chain(name: str, dh: Node, zeros: dict[str, D.Distribution], default_zero: D.Distribution,
              limits: dict[str, tuple[float, float]], base: list[float], tool: list[float]) -> SerialChain:
    dh.mapping(allowed={"joints"}, required=("joints",))
    rows = [_dh_row(jn, zeros, default_zero, limits) for jn in dh.get("joints").list(min_length=1)]
    names = [r["name"] for r in rows]
    if len(set(names)) != len(names):
        raise dh.get("joints").error("unique joint names", got=f"names {names}")
    return SerialChain.from_dh(name, rows, base=base, tool=tool)


def _urdf_xml(un: Node, base_dir: str) -> str:
    un.mapping(allowed={"path", "xml", "base_link", "tip_link"})
    if un.has("path") == un.has("xml"):
        raise un.error("exactly one of 'path' or 'xml' (the robot_description string)",
                       got="both" if un.has("path") else "neither")
    if un.has("xml"):
        return un.get("xml").string()
    p = un.get("path").string()
    full = p if os.path.isabs(p) else os.path.join(base_dir, p)
    try:        # a regular file, size capped: never a device or a FIFO (safe_input)
        return read_text(full, MAX_URDF_BYTES, InputError, label=repr(p))
    except InputError as exc:
        raise un.get("path").error("a readable URDF file", got=str(exc)) from None


def _urdf_chain(name: str, un: Node, base_dir: str, zeros: dict[str, D.Distribution], default_zero: D.Distribution,
                limits: dict[str, tuple[float, float]], base: list[float], tool: list[float]) -> SerialChain:
    xml = _urdf_xml(un, base_dir)
    links = {k: un.get(k).string() if un.has(k) else None for k in ("base_link", "tip_link")}
    try:
        return chain_from_urdf(xml, name, base_link=links["base_link"], tip_link=links["tip_link"], zero_priors=zeros,
                               limits=limits, base=base, tool=tool,
                               default_zero=default_zero)
    except UrdfError as exc:
        raise un.error("a URDF with a serial chain", got=str(exc)) from None


def _joint_unknowns(n: Node, chain: SerialChain) -> tuple[tuple[UnknownSpec, ...], tuple[ConstraintSpec, ...]]:
    """Unknowns (uniform over the limits, or ``joint_prior``) and limit constraints of IK joints."""
    unknowns, limits = [], []
    for j in chain.joints:
        lo, hi = j.limits
        prior = n.get("joint_prior").distribution() if n.has("joint_prior") else D.Uniform(lo, hi)
        unknowns.append(UnknownSpec(j.name, prior, "rad" if j.kind == "revolute" else "m", (lo, hi), None, n.path))
        limits.append(ConstraintSpec(f"{j.name}_limits", j.name, lo, hi, n.path))
    return tuple(unknowns), tuple(limits)


def parse_robot(name: str, n: Node, base_dir: str) -> RobotSpec:
    """Parse one robot block.

    Parameters
    ----------
    name : str
        The robot's name: its frames are ``<name>/base``, ``<name>/<joint>``, ``<name>/tool``.
    n : Node
        The block (``robots.<name>``).
    base_dir : str
        Directory a URDF ``path`` is relative to.

    Returns
    -------
    RobotSpec
        With ``zero_prefix`` empty (:func:`parse_robots` sets it when several arms are measured).
    """
    n.mapping(allowed=ROBOT_KEYS)
    if n.has("dh") == n.has("urdf"):
        raise n.error("exactly one of 'dh' or 'urdf'", got="both" if n.has("dh") else "neither")
    default_zero = n.get("joint_zero").distribution() if n.has("joint_zero") else D.Gaussian(0.0, 0.01)
    zeros = {k: v.distribution() for k, v in n.get("joint_zeros", {}).items()}
    limits = _limits(n)
    base_node = n.get("base", {})
    base_node.mapping(allowed={"parent", "pose"})
    base, tool = _constant_pose(base_node, "pose"), _constant_pose(n, "tool")
    if n.has("dh"):
        chain = _dh_chain(name, n.get("dh"), zeros, default_zero, limits, base, tool)
    else:
        chain = _urdf_chain(name, n.get("urdf"), base_dir, zeros, default_zero, limits, base, tool)
    known = {j.name for j in chain.joints}
    for k in list(zeros) + [k for k in limits if k != "default"]:
        if k not in known:
            raise n.error(f"joint names of the robot ({sorted(known)}) in joint_zeros/limits", got=f"{k!r}")
    mode = n.get("joints", "measured").string(choices={"measured", "unknown"})
    unknowns, joint_limits = _joint_unknowns(n, chain) if mode == "unknown" else ((), ())
    return RobotSpec(name, chain, mode, base_node.get("parent", "world").string(),
                     n.get("tool_frame", f"{name}/tool").string(), "", unknowns, joint_limits, n.path)


def parse_robots(node: Node, ctx: ParseContext) -> dict[str, RobotSpec]:
    """Parse ``robots: {NAME: {dh | urdf, base, tool, joint_zero(s), limits, joints, joint_prior, tool_frame}}``.

    Returns
    -------
    dict of str to RobotSpec
        In file order; their frames and (IK) joint unknowns are declared in ``ctx``.
    """
    robots = {name: parse_robot(name, n, ctx.base_dir) for name, n in node.items()}
    for r in robots.values():
        # one arm's joint zeros are named after its joints; several measured arms get their name as prefix
        if r.mode == "measured" and len(robots) > 1:
            robots[r.name] = replace(r, zero_prefix=f"{r.name}/")
        ctx.frames.update(r.frames)
        ctx.variables.update(u.name for u in r.joint_unknowns)
    for r in robots.values():
        if r.base_parent not in ctx.frames | ctx.ahead:
            raise node.child(r.name, None).child("base", None).child("parent", r.base_parent).error(
                "a frame of the scene (the root, a robot frame, an entity or a link's child)",
                got=f"unknown frame {r.base_parent!r}")
    return robots
