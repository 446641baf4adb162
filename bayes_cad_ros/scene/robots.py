"""The ``robots:`` section: serial arms from a DH table or a URDF, and how their joints enter.

A robot block gives its chain (``dh:`` rows or ``urdf:``), its base (parent frame and
pose), a tool pose, the laws of its joint zeros and its joint limits, and whether its
joints are ``measured`` (readings come with each contact) or ``unknown`` (IK: the angles
are unknowns with priors over the limits, and the limits are inequality constraints).

For self-calibration the kinematic parameters themselves may be unknowns: the DH fields
``d, a, alpha, offset``, a URDF robot's joint ``offsets`` and the tool pose are affine
expressions of the declared variables (``a: a2``, ``offset: -pi/2 + zero_j2``, ``tz:
tool_tz``), and ``joint_zero: none`` declares no joint-zero free variables (the zeros are
unknowns inside the offsets).  The base pose stays numeric (the robot's placement is a
link of the scene).
"""

import math
import os
from collections.abc import Collection
from dataclasses import replace
from typing import Any, cast

from ..core import distributions as D
from ..core.expressions import Expr
from ..core.poses import PARAMS
from ..core.robots import ChainJoint, SerialChain, fold_tool
from ..safe_input import InputError, read_text
from .schema import Node, ParseContext
from .specs import ConstraintSpec, RobotSpec, UnknownSpec, UrdfSourceSpec

ROBOT_KEYS = {"dh", "urdf", "offsets", "base", "tool", "joint_zero", "joint_zeros", "limits", "joints", "joint_prior",
              "tool_frame"}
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
    """Read a constant pose (the base), zero when missing."""
    return n.get(key).number_pose() if n.has(key) else [0.0] * 6


def _tool_pose(n: Node, variables: Collection[str]) -> list[Expr]:
    """Read the tool pose: numbers or affine expressions of the variables (``tz: tool_tz``), zero when missing."""
    pose = n.get("tool").pose(variables) if n.has("tool") else {}
    return [pose.get(p, Expr(0.0)) for p in PARAMS]


def _joint_zero(n: Node) -> tuple[D.Distribution | None, dict[str, D.Distribution]]:
    """Return the default law of the joint zeros (None for ``joint_zero: none``) and the per-joint laws."""
    if n.has("joint_zero") and n.get("joint_zero").value == "none":
        if n.has("joint_zeros"):
            raise n.get("joint_zeros").error("no per-joint zero laws with 'joint_zero: none' (the robot then has no "
                                             "joint-zero variables)", got="joint_zeros")
        return None, {}
    default_zero = n.get("joint_zero").distribution() if n.has("joint_zero") else D.Gaussian(0.0, 0.01)
    return default_zero, {k: v.distribution() for k, v in n.get("joint_zeros", {}).items()}


def _dh_row(jn: Node, zeros: dict[str, D.Distribution], default_zero: D.Distribution | None,
            limits: dict[str, tuple[float, float]], variables: Collection[str]) -> dict[str, Any]:
    jn.mapping(allowed={"name", "d", "a", "alpha", "offset"}, required=("name",))
    name = jn.get("name").string()
    # affine expressions of the declared variables: a2, -pi/2 + zero_j2 (self-calibration)
    fields = {k: jn.get(k, 0.0).expr(variables) for k in ("d", "a", "alpha", "offset")}
    return dict(name=name, **fields, zero_prior=zeros.get(name, default_zero),
                limits=limits.get(name, limits.get("default", DH_DEFAULT_LIMITS)))


def _dh_chain(name: str, dh: Node, zeros: dict[str, D.Distribution], default_zero: D.Distribution | None,
              limits: dict[str, tuple[float, float]], base: list[float], tool: list[Expr],
              variables: Collection[str]) -> SerialChain:
    dh.mapping(allowed={"joints"}, required=("joints",))
    rows = [_dh_row(jn, zeros, default_zero, limits, variables) for jn in dh.get("joints").list(min_length=1)]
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
    from .urdf import MAX_URDF_BYTES           # lazy, as below: a DH-only scene (`bayes-cad check`) needs no URDF importer
    p = un.get("path").string()
    full = p if os.path.isabs(p) else os.path.join(base_dir, p)
    try:        # a regular file, size capped: never a device or a FIFO (safe_input)
        return read_text(full, MAX_URDF_BYTES, InputError, label=repr(p))
    except InputError as exc:
        raise un.get("path").error("a readable URDF file", got=str(exc)) from None


def _urdf_ends(xml: str, base_link: str | None, tip_link: str | None) -> tuple[str, str]:
    """Return the chain's end links, defaults resolved as the importer resolves them (root; the one leaf)."""
    from .urdf import read_urdf
    model = read_urdf(xml)
    roots, leaves = model.roots, model.leaves
    return base_link or (roots[0] if len(roots) == 1 else ""), tip_link or (leaves[0] if len(leaves) == 1 else "")


def _with_unknowns(chain: SerialChain, offsets: dict[str, Expr], tool: list[Expr], n: Node) -> SerialChain:
    """Return the imported chain with joint offsets and a tool that may be expressions of unknowns.

    The importer folds the tool numerically into the last link's axis alignment; an
    expression tool is folded with :func:`~bayes_cad_ros.core.robots.fold_tool`, affine
    when the tool's rotation is numbers.
    """
    joints = [ChainJoint(j.name, j.kind, origin=j.origin_exprs, offset=offsets.get(j.name, j.offset_expr),
                         zero_prior=j.zero_prior, limits=j.limits) for j in chain.all_joints]
    folded = fold_tool(chain.tool_exprs, tuple(tool))
    if folded is None:
        raise n.get("tool").error("a tool whose rotation (rx, ry, rz) is numbers when a URDF robot's tool holds "
                                  "unknowns (it is folded into the last link)")
    return SerialChain(chain.name, joints, base=chain.base, tool=folded)


def _offsets(n: Node, variables: Collection[str]) -> dict[str, Expr]:
    """``offsets: {JOINT: expr}`` of a URDF robot (joint zeros as unknowns: ``j2: zero_j2``)."""
    return {k: v.expr(variables) for k, v in n.get("offsets", {}).items()}


def _urdf_chain(name: str, n: Node, base_dir: str, zeros: dict[str, D.Distribution],
                default_zero: D.Distribution | None, limits: dict[str, tuple[float, float]], base: list[float],
                tool: list[Expr], variables: Collection[str]) -> tuple[SerialChain, UrdfSourceSpec]:
    from .urdf import UrdfError, chain_from_urdf
    un = n.get("urdf")
    xml = _urdf_xml(un, base_dir)
    links = {k: un.get(k).string() if un.has(k) else None for k in ("base_link", "tip_link")}
    offsets = _offsets(n, variables)
    symbolic = bool(offsets) or any(not e.is_const for e in tool)
    numeric_tool = [0.0] * 6 if symbolic else [cast(float, e.evaluate({})) for e in tool]     # constant expressions
    try:
        chain = chain_from_urdf(xml, name, base_link=links["base_link"], tip_link=links["tip_link"], zero_priors=zeros,
                                limits=limits, base=base, tool=numeric_tool, default_zero=default_zero)
    except UrdfError as exc:
        raise un.error("a URDF with a serial chain", got=str(exc)) from None
    moving = set(chain.joint_names)
    for k in offsets:
        if k not in moving:
            raise n.get("offsets").child(k, None).error(f"a moving joint of the chain (one of {sorted(moving)})",
                                                        got=f"{k!r}")
    if symbolic:
        chain = _with_unknowns(chain, offsets, tool, n)
    return chain, UrdfSourceSpec(xml, *_urdf_ends(xml, links["base_link"], links["tip_link"]))


def _joint_unknowns(n: Node, chain: SerialChain) -> tuple[tuple[UnknownSpec, ...], tuple[ConstraintSpec, ...]]:
    """Unknowns (uniform over the limits, or ``joint_prior``) and limit constraints of IK joints."""
    unknowns, limits = [], []
    for j in chain.joints:
        lo, hi = j.limits
        prior = n.get("joint_prior").distribution() if n.has("joint_prior") else D.Uniform(lo, hi)
        unknowns.append(UnknownSpec(j.name, prior, "rad" if j.kind == "revolute" else "m", (lo, hi), None, n.path))
        limits.append(ConstraintSpec(f"{j.name}_limits", j.name, lo, hi, n.path))
    return tuple(unknowns), tuple(limits)


def _chain(name: str, n: Node, base_dir: str, variables: Collection[str]
           ) -> tuple[SerialChain, UrdfSourceSpec | None, D.Distribution | None, dict[str, D.Distribution]]:
    """Return the robot's chain from its ``dh`` or ``urdf`` block, its URDF source, and its joint-zero laws."""
    if n.has("dh") == n.has("urdf"):
        raise n.error("exactly one of 'dh' or 'urdf'", got="both" if n.has("dh") else "neither")
    default_zero, zeros = _joint_zero(n)
    limits = _limits(n)
    base_node = n.get("base", {})
    base_node.mapping(allowed={"parent", "pose"})
    base, tool = _constant_pose(base_node, "pose"), _tool_pose(n, variables)
    source = None
    if n.has("dh"):
        if n.has("offsets"):
            raise n.get("offsets").error("the offsets in the dh rows ('offset: -pi/2 + zero_j2'); 'offsets' is for "
                                         "URDF robots", got="offsets")
        chain = _dh_chain(name, n.get("dh"), zeros, default_zero, limits, base, tool, variables)
    else:
        chain, source = _urdf_chain(name, n, base_dir, zeros, default_zero, limits, base, tool, variables)
    known = {j.name for j in chain.joints}
    for k in list(zeros) + [k for k in limits if k != "default"]:
        if k not in known:
            raise n.error(f"joint names of the robot ({sorted(known)}) in joint_zeros/limits", got=f"{k!r}")
    return chain, source, default_zero, zeros


def parse_robot(name: str, n: Node, base_dir: str, variables: Collection[str] = ()) -> RobotSpec:
    """Parse one robot block.

    Parameters
    ----------
    name : str
        The robot's name: its frames are ``<name>/base``, ``<name>/<joint>``, ``<name>/tool``.
    n : Node
        The block (``robots.<name>``).
    base_dir : str
        Directory a URDF ``path`` is relative to.
    variables : collection of str
        The unknowns and free variables declared so far: DH fields, URDF ``offsets`` and the
        tool may be affine expressions of them (self-calibration).

    Returns
    -------
    RobotSpec
        With ``zero_prefix`` empty (:func:`parse_robots` sets it when several arms are measured);
        ``zeros`` False for ``joint_zero: none``.
    """
    n.mapping(allowed=ROBOT_KEYS)
    chain, source, default_zero, _ = _chain(name, n, base_dir, variables)
    mode = n.get("joints", "measured").string(choices={"measured", "unknown"})
    if mode == "unknown" and chain.symbolic:
        raise n.get("joints").error("'joints: measured' for a robot whose kinematics depend on variables "
                                    f"({sorted(chain.variables())}); an IK arm's kinematics are numbers",
                                    got="joints: unknown")
    unknowns, joint_limits = _joint_unknowns(n, chain) if mode == "unknown" else ((), ())
    base_node = n.get("base", {})
    return RobotSpec(name, chain, mode, base_node.get("parent", "world").string(),
                     n.get("tool_frame", f"{name}/tool").string(), "", unknowns, joint_limits, n.path,
                     zeros=default_zero is not None, urdf=source)


def parse_robots(node: Node, ctx: ParseContext) -> dict[str, RobotSpec]:
    """Parse ``robots: {NAME: {dh | urdf, offsets, base, tool, joint_zero(s), limits, joints, joint_prior, tool_frame}}``.

    Returns
    -------
    dict of str to RobotSpec
        In file order; their frames and (IK) joint unknowns are declared in ``ctx``.
    """
    robots = {name: parse_robot(name, n, ctx.base_dir, ctx.variables) for name, n in node.items()}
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
