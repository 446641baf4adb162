"""URDF -> :class:`~bayes_cad_ros.core.robots.SerialChain`, from the kinematic elements only.

A URDF is read for what kinematics needs and nothing else (:func:`read_urdf`): the
``<link>`` names and each ``<joint>``'s type, parent, child, origin, axis, limits and
mimic.  Transmissions, Gazebo and ros2_control blocks, sensors, meshes, materials and any
unknown element are ignored, as a robot_state_publisher ignores them, so a description
that urdf_parser_py refuses for an irrelevant block (PR2's wrist ``<transmission>``)
still imports.  The XML is parsed by expat, without DTDs or entities; every number
must be finite; the joints must form a tree with one root; a xacro file is recognised and
refused with the command that expands it.

The chain runs from ``base_link`` to ``tip_link``.  URDF joints move about (along) an
arbitrary ``axis`` (default x); our link parameterisation moves about (along) the local
z axis, so each moving joint's origin is followed by a fixed rotation ``A`` taking z to
the axis, and the next origin is preceded by ``A^T``: the frames between joints differ
from the URDF link frames, but the tip frame (and every pose along the chain) is the
same.  Revolute, continuous, prismatic and fixed joints are supported on the chain.

A ``<mimic joint="m" multiplier="k" offset="o"/>`` joint moves by ``k q_m + o``: it is not
an input of its own.  A chain with mimic joints is a :class:`CoupledChain` whose inputs
(readings, IK unknowns, joint zeros) are its independent joints, plus the mimicked
joints that lie off the chain (a gripper finger mimicking its sibling).
"""

import contextlib
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.distributions import Distribution, Gaussian
from ..core.expressions import Expr
from ..core.poses import mat, vect
from ..core.robots import FIXED, PRISMATIC, REVOLUTE, ChainJoint, SerialChain
from ..errors import BayesCadError


URDF_KINDS = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC, "fixed": FIXED}
URDF_TYPES = set(URDF_KINDS) | {"floating", "planar"}
MAX_URDF_BYTES = 16 * 2 ** 20
MAX_URDF_NUMBER = 1e6             # |xyz|, |rpy|, |limit| of a URDF (m, rad)
XACRO_NAMESPACES = ("http://www.ros.org/wiki/xacro", "http://ros.org/wiki/xacro")
XACRO_HINT = ("a xacro file, not a URDF: expand it first (`xacro FILE > robot.urdf`, or `ros2 run xacro xacro FILE`) "
              "and give the result (or the robot_description parameter's text)")


class UrdfError(BayesCadError, ValueError):
    """A URDF that does not parse or has no usable chain."""


@dataclass(frozen=True)
class UrdfJoint:
    """The kinematic content of one ``<joint>``.

    ``origin`` is the (4, 4) transform of ``<origin xyz rpy>``; ``axis`` the (3,) axis;
    ``limit`` ``(lower, upper)`` when a ``<limit>`` is given; ``mimic``
    ``(joint, multiplier, offset)``; ``line`` the line in the XML text.
    """

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    limit: tuple[float, float] | None
    mimic: tuple[str, float, float] | None
    line: int


@dataclass(frozen=True)
class UrdfModel:
    """The links and joints of a URDF (kinematics only)."""

    name: str
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]

    @property
    def roots(self) -> list[str]:
        """Links that are no joint's child."""
        children = {j.child for j in self.joints.values()}
        return [lk for lk in self.links if lk not in children]

    @property
    def leaves(self) -> list[str]:
        """Links that are no joint's parent."""
        parents = {j.parent for j in self.joints.values()}
        return [lk for lk in self.links if lk not in parents]


def _floats(text: str | None, n: int, default: str, what: str) -> list[float]:
    words = (default if text is None else text).split()
    try:
        vals = [float(w) for w in words]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) and abs(v) <= MAX_URDF_NUMBER for v in vals):
        shown = text if text is None or len(text) <= 60 else text[:60] + "..."
        count = "a finite number" if n == 1 else f"{n} finite numbers"
        raise UrdfError(f"{what}: expected {count} within +-{MAX_URDF_NUMBER:g}, got {shown!r}")
    return vals


class _Element:
    """An XML element: tag, attributes, children and the line it starts on (a tiny tree, from expat)."""

    __slots__ = ("tag", "attrib", "children", "sourceline")

    def __init__(self, tag: str, attrib: dict[str, str], line: int) -> None:
        self.tag, self.attrib, self.children, self.sourceline = tag, attrib, list[_Element](), line

    def __iter__(self) -> Any:
        return iter(self.children)

    def get(self, key: str, default: str | None = None) -> str | None:
        return self.attrib.get(key, default)

    def iter(self) -> Any:
        stack = [self]
        while stack:
            el = stack.pop()
            yield el
            stack.extend(reversed(el.children))


def _number(el: _Element, attr: str, default: float, what: str) -> float:
    return _floats(el.get(attr), 1, str(default), f"{what} {attr}")[0]


def _local(el: _Element) -> str:
    return el.tag.rsplit(":", 1)[-1]


def _child(el: _Element, tag: str) -> _Element | None:
    return next((c for c in el if _local(c) == tag), None)


def _link_of(el: _Element, tag: str, what: str) -> str:
    c = _child(el, tag)
    name = c.get("link") if c is not None else None
    if not name:
        raise UrdfError(f"{what}: expected <{tag} link=\"...\"/>")
    return str(name)


def _joint(el: _Element) -> UrdfJoint:
    """One ``<joint>`` element -> UrdfJoint (only its kinematic children are read)."""
    name = el.get("name")
    if not name:
        raise UrdfError(f"a <joint> without a name (line {el.sourceline})")
    what = f"joint {name!r} (line {el.sourceline})"
    kind = el.get("type")
    if kind not in URDF_TYPES:
        raise UrdfError(f"{what}: type {kind!r} is not a URDF joint type ({', '.join(sorted(URDF_TYPES))})")
    o = _child(el, "origin")
    from scipy.spatial.transform import Rotation      # lazy: scipy.spatial costs ~0.1 s to import
    T = np.eye(4)
    rpy = _floats(o.get("rpy") if o is not None else None, 3, "0 0 0", f"{what} origin rpy")
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()     # URDF rpy: fixed axes x, y, z
    T[:3, 3] = _floats(o.get("xyz") if o is not None else None, 3, "0 0 0", f"{what} origin xyz")
    a = _child(el, "axis")
    axis = np.array(_floats(a.get("xyz") if a is not None else None, 3, "1 0 0", f"{what} axis xyz"))
    lim = _child(el, "limit")
    limit = None
    if lim is not None:
        limit = (_number(lim, "lower", 0.0, f"{what} limit"), _number(lim, "upper", 0.0, f"{what} limit"))
    m = _child(el, "mimic")
    mimic = None
    if m is not None:
        if not m.get("joint"):
            raise UrdfError(f"{what}: <mimic> needs the joint it mimics (joint=\"...\")")
        mimic = (str(m.get("joint")), _number(m, "multiplier", 1.0, f"{what} mimic"),
                 _number(m, "offset", 0.0, f"{what} mimic"))
    return UrdfJoint(str(name), str(kind), _link_of(el, "parent", what), _link_of(el, "child", what), T, axis, limit,
                     mimic, int(el.sourceline or 0))


def _xml_root(xml: str | bytes) -> _Element:
    """Parse XML with expat into :class:`_Element` s; no DTD, no entities, nothing fetched."""
    from xml.parsers import expat
    data = xml.encode("utf-8") if isinstance(xml, str) else bytes(xml)
    if len(data) > MAX_URDF_BYTES:
        raise UrdfError(f"URDF too large ({len(data)} bytes; the limit is {MAX_URDF_BYTES})")
    p = expat.ParserCreate()
    stack: list[_Element] = []
    roots: list[_Element] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        el = _Element(tag, attrib, p.CurrentLineNumber)
        (stack[-1].children if stack else roots).append(el)
        stack.append(el)

    def refuse(*_: Any) -> None:
        raise UrdfError("URDF with a <!DOCTYPE> declaration: DTDs and entities are not supported")

    p.StartElementHandler = start
    p.EndElementHandler = lambda tag: stack.pop()
    p.StartDoctypeDeclHandler = refuse
    p.EntityDeclHandler = refuse
    try:
        p.Parse(data, True)
    except expat.ExpatError as exc:
        hint = f" ({XACRO_HINT})" if b"xacro" in data else ""
        raise UrdfError(f"URDF does not parse: {expat.ErrorString(exc.code)} at line {exc.lineno}{hint}") from None
    return roots[0]


def _is_xacro(root: _Element) -> bool:
    """Unexpanded xacro: an element in the xacro namespace or a ``${...}`` (expanded files keep the xmlns)."""
    prefixes = {"xacro"}
    for el in root.iter():
        prefixes |= {k[6:] for k, v in el.attrib.items() if k.startswith("xmlns:") and v in XACRO_NAMESPACES}
    for el in root.iter():
        if ":" in el.tag and el.tag.split(":", 1)[0] in prefixes:
            return True
        if any("${" in v for v in el.attrib.values()):
            return True
    return False


def read_urdf(xml: str | bytes) -> UrdfModel:
    """Read the kinematic elements of a URDF.

    Parameters
    ----------
    xml : str or bytes
        The URDF text (a ``robot_description``).

    Returns
    -------
    UrdfModel

    Raises
    ------
    UrdfError
        Not XML, not a ``<robot>``, a xacro file, a joint with a bad type or a non-finite
        number, duplicate names, a link with two parents, an undeclared link, no root link.
    """
    root = _xml_root(xml)
    if _is_xacro(root):
        raise UrdfError(XACRO_HINT)
    if _local(root) != "robot":
        raise UrdfError(f"URDF does not parse: the root element is <{root.tag}>, not <robot>")
    links: list[str] = []
    joints: dict[str, UrdfJoint] = {}
    for el in root:
        tag = _local(el)
        if tag == "link":
            name = el.get("name")
            if not name or name in links:
                raise UrdfError(f"link (line {el.sourceline}): " + (f"{name!r} declared twice" if name else "no name"))
            links.append(str(name))
        elif tag == "joint":
            j = _joint(el)
            if j.name in joints:
                raise UrdfError(f"joint {j.name!r} (line {j.line}): declared twice")
            joints[j.name] = j
    _check_tree(links, joints)
    return UrdfModel(str(root.get("name", "")), tuple(links), joints)


def _check_tree(links: list[str], joints: dict[str, UrdfJoint]) -> None:
    if not links:
        raise UrdfError("URDF does not parse: no links")
    known, parent_of = set(links), dict[str, str]()
    for j in joints.values():
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in known:
                raise UrdfError(f"joint {j.name!r} (line {j.line}): its {role} link {link!r} is not declared")
        if j.child in parent_of:
            raise UrdfError(f"link {j.child!r} is the child of two joints ({parent_of[j.child]!r} and {j.name!r})")
        parent_of[j.child] = j.name
    if all(lk in parent_of for lk in links):
        raise UrdfError("URDF has no root link (every link is some joint's child: the joints form a cycle)")
    children: dict[str, list[str]] = {}
    for j in joints.values():
        children.setdefault(j.parent, []).append(j.child)
    reached = [lk for lk in links if lk not in parent_of]
    seen = set(reached)
    while reached:                        # every link must hang below a root
        for c in children.get(reached.pop(), ()):
            if c not in seen:
                seen.add(c)
                reached.append(c)
    if len(seen) < len(links):
        cyc = next(lk for lk in links if lk not in seen)
        raise UrdfError(f"the joints form a cycle through link {cyc!r} (it hangs below no root link)")


def parse_urdf(xml: str | bytes) -> Any:
    """Parse URDF XML text into urdf_parser_py's ``URDF``; raises UrdfError with the parser's complaint.

    The importer does not use it (see :func:`read_urdf`); it is kept as an independent
    reader for checking exported files.
    """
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


def _align(axis: Sequence[float] | np.ndarray) -> np.ndarray:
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
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(v / s * math.atan2(s, c)).as_matrix()


def _short_list(names: Sequence[str], n: int = 12) -> str:
    names = sorted(names)
    return str(names) if len(names) <= n else f"{names[:n]} and {len(names) - n} more"


def _joint_path(model: UrdfModel, base_link: str | None, tip_link: str | None) -> list[UrdfJoint]:
    """URDF joints from ``base_link`` (default: the root) to ``tip_link`` (default: the one leaf)."""
    by_child = {j.child: j for j in model.joints.values()}
    if base_link is None:
        roots = model.roots
        if len(roots) != 1:
            raise UrdfError(f"URDF has several root links {_short_list(roots)}: give base_link")
        base_link = roots[0]
    if tip_link is None:
        leaves = model.leaves
        if len(leaves) != 1:
            raise UrdfError(f"URDF has several leaf links {_short_list(leaves)}: give tip_link")
        tip_link = leaves[0]
    for label, link in (("base_link", base_link), ("tip_link", tip_link)):
        if link not in model.links:
            raise UrdfError(f"{label} {link!r} is not a link of the URDF (links: {_short_list(model.links)})")
    path, cur, seen = [], tip_link, {tip_link}
    while cur != base_link:
        if cur not in by_child:
            raise UrdfError(f"no chain from {base_link!r} to {tip_link!r} ({base_link!r} is not above {tip_link!r})")
        path.append(by_child[cur])
        cur = by_child[cur].parent
        if cur in seen:
            raise UrdfError(f"the joints above {tip_link!r} form a cycle through {cur!r}")
        seen.add(cur)
    return path[::-1]


def _limits(j: UrdfJoint, kind: str, limits: dict[str, tuple[float, float]]) -> tuple[float, float]:
    """Return the scene's limits for ``j``, else ``limits['default']`` (revolute joints), else the URDF's."""
    if j.name in limits:
        return limits[j.name]
    if kind == REVOLUTE and "default" in limits:
        return limits["default"]
    if j.type == "continuous" or j.limit is None:
        return (-math.pi, math.pi) if kind == REVOLUTE else (-1.0, 1.0)
    lo, hi = j.limit
    if not lo < hi:
        raise UrdfError(f"joint {j.name!r}: its URDF limits [{lo:g}, {hi:g}] leave it no motion; give its limits in the "
                        f"scene (limits: {{{j.name}: [low, high]}})")
    return lo, hi


def _mimicked(model: UrdfModel, j: UrdfJoint) -> tuple[UrdfJoint, float, float]:
    """Return the independent joint ``j`` follows, and ``k, o``: ``q_j = k q_m + o`` (mimics of mimics composed)."""
    k, o, cur, seen = 1.0, 0.0, j, {j.name}
    while cur.mimic is not None:
        name, km, om = cur.mimic
        if name not in model.joints:
            raise UrdfError(f"joint {cur.name!r} (line {cur.line}): mimics {name!r}, which is not a joint of the URDF")
        k, o = k * km, k * om + o
        cur = model.joints[name]
        if cur.name in seen:
            raise UrdfError(f"joint {j.name!r}: its mimic joints form a cycle through {cur.name!r}")
        seen.add(cur.name)
    if URDF_KINDS.get(cur.type, FIXED) == FIXED:
        raise UrdfError(f"joint {j.name!r}: mimics {cur.name!r}, a {cur.type} joint (a moving joint is needed)")
    return cur, k, o


class CoupledChain(SerialChain):
    """A serial chain whose mimic joints follow other joints: ``theta_j = k_j v_m + o_j``.

    ``joints`` (and so ``joint_names``, ``n``, the joint zeros and the IK unknowns) are the
    chain's *inputs*: its independent moving joints, and the mimicked joints off the chain.
    ``all_joints`` are the physical joints (their frames are the graph's).  Forward
    kinematics and the graph expand the inputs ``v = q + delta`` to every physical joint and
    hand them to the plain chain, so a mimic joint moves with its input's zero error too.

    Parameters
    ----------
    plain : SerialChain
        The chain with every physical joint as an input.
    inputs : list of ChainJoint
        The inputs (kind, joint-zero prior, limits).
    coupling : dict of str to (str, float, float)
        Per moving physical joint: ``(input name, multiplier, offset)``.
    """

    def __init__(self, plain: SerialChain, inputs: list[ChainJoint], coupling: dict[str, tuple[str, float, float]]
                 ) -> None:
        super().__init__(plain.name, plain.all_joints, base=plain.base, tool=plain.tool_exprs)
        self.plain = plain
        self.joints = list(inputs)
        self.coupling = dict(coupling)
        index = {j.name: i for i, j in enumerate(self.joints)}
        rows = [coupling[j.name] for j in plain.joints]
        self._input = np.array([index[m] for m, _, _ in rows], dtype=int)
        self._k = np.array([k for _, k, _ in rows], dtype=float)
        self._o = np.array([o for _, _, o in rows], dtype=float)

    def expand(self, v: np.ndarray) -> np.ndarray:
        """Physical joint values from input values: (..., n) -> (..., moving joints)."""
        v = np.asarray(v, dtype=float)
        return v[..., self._input] * self._k + self._o

    def fk(self, q: Any, delta: Any = None, upto: int | None = None, values: Any = None) -> np.ndarray:
        """Tool pose for input values ``q`` (and input zero errors ``delta``); ``upto`` counts physical joints."""
        v = np.asarray(q, dtype=float) if delta is None else np.asarray(q, dtype=float) + delta
        return np.asarray(self.plain.fk(self.expand(v), None, upto, values))

    def add_to_graph(self, graph: Any, prefix: str, joint_values: Sequence[Any], base_frame: str | None = None,
                     zero_vars: Sequence[str] | None = None, tool_frame: str | None = None) -> str:
        """Add the physical chain as links, its joints driven by the inputs (see :meth:`SerialChain.add_to_graph`)."""
        if len(joint_values) != self.n:
            raise ValueError(f"robot {self.name!r}: {self.n} joint values expected, got {len(joint_values)}")
        v = [Expr.of(x) + (Expr.of(zero_vars[i]) if zero_vars is not None else 0.0) for i, x in enumerate(joint_values)]
        full = [v[m] * float(k) + float(o) for m, k, o in zip(self._input, self._k, self._o)]
        return str(self.plain.add_to_graph(graph, prefix, full, base_frame=base_frame, zero_vars=None,
                                           tool_frame=tool_frame))

    def bind(self, values: Any) -> "CoupledChain":
        """Numeric copy (see :meth:`SerialChain.bind`)."""
        return CoupledChain(self.plain.bind(values), self.joints, self.coupling)


def _zero_prior(name: str, kind: str, zero_priors: dict[str, Distribution], default_zero: Distribution | None
                ) -> Distribution:
    """Return the joint-zero law: its own, else ``default_zero`` (revolute: it is in rad), else N(0, 0.01 rad | 0.1 mm)."""
    if name in zero_priors:
        return zero_priors[name]
    if kind == REVOLUTE and default_zero is not None:
        return default_zero
    return Gaussian(0.0, 0.01 if kind == REVOLUTE else 1e-4)


def _chain_joints(model: UrdfModel, path: list[UrdfJoint], zero_priors: dict[str, Distribution],
                  default_zero: Distribution | None, limits: dict[str, tuple[float, float]]
                  ) -> tuple[list[ChainJoint], np.ndarray]:
    """Return the chain's joints (origins ``P_k U_k A_k``) and the last ``A^T`` (to precede the tool)."""
    joints = []
    pre = np.eye(4)                     # A^T of the previous moving joint
    for j in path:
        kind = URDF_KINDS.get(j.type)
        if kind is None:
            raise UrdfError(f"joint {j.name!r}: type {j.type!r} is not supported on the chain (revolute, continuous, "
                            "prismatic, fixed)")
        T = pre @ j.origin
        if kind == FIXED:
            joints.append(ChainJoint(j.name, FIXED, origin=vect(T)))
            pre = np.eye(4)
            continue
        A = np.eye(4)
        try:
            A[:3, :3] = _align(j.axis)
        except UrdfError:
            raise UrdfError(f"joint {j.name!r} (line {j.line}): its axis has zero length") from None
        prior = _zero_prior(j.name, kind, zero_priors, default_zero)
        joints.append(ChainJoint(j.name, kind, origin=vect(T @ A), zero_prior=prior, limits=_limits(j, kind, limits)))
        pre = A.T
    return joints, pre


def _couple(model: UrdfModel, plain: SerialChain, path: list[UrdfJoint], zero_priors: dict[str, Distribution],
            default_zero: Distribution | None, limits: dict[str, tuple[float, float]]) -> SerialChain:
    """``plain`` itself, or a :class:`CoupledChain` when mimic joints lie on the path."""
    by_name = {j.name: j for j in path}
    if not any(by_name[j.name].mimic is not None for j in plain.joints):
        return plain
    inputs: dict[str, ChainJoint] = {}
    coupling = {}
    for cj in plain.joints:
        master, k, o = _mimicked(model, by_name[cj.name])
        if master.name not in inputs:
            kind = URDF_KINDS[master.type]
            own = next((x for x in plain.joints if x.name == master.name), None)
            inputs[master.name] = own or ChainJoint(master.name, kind, limits=_limits(master, kind, limits),
                                                    zero_prior=_zero_prior(master.name, kind, zero_priors, default_zero))
        coupling[cj.name] = (master.name, k, o)
    return CoupledChain(plain, list(inputs.values()), coupling)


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
        Per-joint laws of the joint zeros.  Otherwise revolute joints take ``default_zero``
        (else N(0, 0.01 rad)) and prismatic joints N(0, 0.1 mm): ``default_zero`` is a law in
        radians and is never applied to a joint that moves in metres.
    limits : dict, optional
        Per-joint ``(low, high)``; ``"default"`` for every revolute joint not named;
        otherwise the URDF's (continuous joints: +-pi).
    base, tool : sequence of 6 floats
        Base pose in its parent frame and tool pose after the tip link.
    default_zero : Distribution, optional

    Returns
    -------
    SerialChain
        A :class:`CoupledChain` when mimic joints lie on the chain.

    Raises
    ------
    UrdfError
    """
    zero_priors, limits = zero_priors or {}, limits or {}
    model = read_urdf(xml)
    path = _joint_path(model, base_link, tip_link)
    joints, pre = _chain_joints(model, path, zero_priors, default_zero, limits)
    try:
        plain = SerialChain(name, joints, base=base, tool=vect(pre @ mat(tool)))
    except ValueError as exc:
        raise UrdfError(str(exc)) from None
    return _couple(model, plain, path, zero_priors, default_zero, limits)


def _xyz_rpy(T: np.ndarray) -> tuple[str, str]:
    """URDF origin strings for a transform (rpy exact even at gimbal lock)."""
    from scipy.spatial.transform import Rotation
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
