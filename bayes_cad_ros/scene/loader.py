"""YAML scene files -> :class:`Scene` (the paper's specification language, section 5.1).

See the README ("Scene files") for the format and a full reference of keys.  A scene is
untrusted input: it is read with ``yaml.safe_load``, expressions are parsed by a small
affine-expression parser (never ``eval``), and any error stops loading with one message
naming the file, the key path and what was expected.
"""

import math
import os

import numpy as np
import yaml

from ..core import distributions as D
from ..core.geometry import Cylinder, Edge, Face, Sphere, Vertex
from ..core.graph import GraphError, KinematicGraph, Link
from ..core.poses import PARAMS
from ..core.robots import SerialChain
from ..core.solver import SolverOptions
from .schema import Node, SceneError
from .urdf import UrdfError, chain_from_urdf

TOP = {"scene", "unknowns", "free", "constraints", "robots", "entities", "parts", "links", "measurements",
       "problem", "solver"}
RELATION_LAWS = {"tz", "rx", "ry", "distance"}


class RobotSpec:
    """A robot block: its chain and how its joints enter the problem."""

    def __init__(self, name, chain, mode, base_parent, zero_vars, tool_frame, path):
        self.name = name
        self.chain = chain
        self.mode = mode                   # 'measured' (per contact) or 'unknown' (IK unknowns)
        self.base_parent = base_parent
        self.zero_vars = zero_vars
        self.tool_frame = tool_frame
        self.path = path

    @property
    def base_frame(self):
        """Name of the robot's base frame."""
        return f"{self.name}/base"


class MeasurementSpec:
    """A measurement kind: touch-probe contacts of a robot's tool tip on named faces."""

    def __init__(self, name, kind, robot, faces, laws, prefix, path):
        self.name = name
        self.kind = kind
        self.robot = robot
        self.faces = faces
        self.laws = laws
        self.prefix = prefix
        self.path = path


class Scene:
    """A loaded scene: builds the kinematic graph, with contacts when it has measurements."""

    def __init__(self, file):
        self.file = file
        self.name = ""
        self.root = "world"
        self.unknowns = []      # (name, prior, unit, bounds, resolution)
        self.free = []          # (name, prior, unit)
        self.constraints = []   # (name, Expr, low, high)
        self.robots = {}
        self.entities = {}
        self.parts = {}
        self.links = []         # (name, parent, child, pose, laws, status, values)
        self.measurement = None
        self.problem = {"kind": "calibration", "estimate": [], "task": None}
        self.solver = SolverOptions()
        self.link_paths = {}

    # ------------------------------------------------------------------ graphs
    def graph(self, contacts=()):
        """Return the kinematic graph of the scene with ``contacts`` added (SceneError on bad ones)."""
        g = self._static_graph()
        for k, c in enumerate(contacts):
            reason = self.contact_problem(c)
            if reason:
                raise SceneError(f"{self.file}: contact {k}: {reason}")
            self.add_contact(g, c, k)
        return g

    def _static_graph(self):
        g = KinematicGraph(self.root)
        for name, prior, unit, bounds, res in self.unknowns:
            g.add_unknown(name, prior, unit=unit, bounds=bounds, resolution=res)
        for name, prior, unit in self.free:
            g.add_free(name, prior, unit=unit)
        for r in self.robots.values():
            if r.mode == "measured":
                r.zero_vars = r.chain.declare_zeros(g, prefix=f"{r.name}/" if len(self.robots) > 1 else "")
            else:
                r.zero_vars = r.chain.declare_zeros(g)
        for name, expr, lo, hi in self.constraints:
            g.add_constraint(name, expr, lo, hi)
        for r in self.robots.values():
            g.attach(r.base_parent, r.base_frame, Link(r.base_frame, pose=dict(zip(PARAMS, r.chain.base.tolist()))))
            if r.mode == "unknown":
                r.chain.add_to_graph(g, r.name, r.chain.joint_names, base_frame=r.base_frame,
                                     zero_vars=r.zero_vars, tool_frame=r.tool_frame)
        for name, parent, child, pose, laws in self.links:
            pe = self.entities.get(parent, parent)
            ce = self.entities.get(child, child)
            g.attach(pe, ce, Link(name, pose=pose, laws=laws))
        for ent in self.entities.values():
            g.add_frame(ent.frame, ent)
        return g

    def contact_problem(self, contact):
        """Why a contact cannot be used (None if it can): unknown face, missing joints, NaN."""
        m = self.measurement
        if m is None:
            return "the scene declares no measurements"
        if contact.face not in m.faces:
            return f"unknown face {contact.face!r}; the scene's faces are {m.faces}"
        names = self.robots[m.robot].chain.joint_names
        missing = [n for n in names if n not in contact.joint_names]
        if missing:
            return f"missing joints {missing} (expected {names})"
        if len(set(contact.joint_names)) != len(contact.joint_names):
            return "duplicate joint names"
        q = contact.reading(names)
        if not np.all(np.isfinite(q)):
            return "joint readings must be finite"
        return None

    def add_contact(self, graph, contact, index):
        """Add one contact's arm chain and point-on-face link to ``graph``."""
        m = self.measurement
        robot = self.robots[m.robot]
        tip = Vertex(f"{m.prefix}{index}/tip")
        robot.chain.add_to_graph(graph, f"{m.prefix}{index}", list(contact.reading(robot.chain.joint_names)),
                                 base_frame=robot.base_frame, zero_vars=robot.zero_vars, tool_frame=tip.frame)
        graph.add_frame(tip.frame, tip)
        graph.attach(self.entities[contact.face], tip, Link(f"{m.prefix}{index}/contact", laws=dict(m.laws)))

    @property
    def joint_names(self):
        """Joint names a contact must carry (the measured robot's)."""
        if self.measurement is None:
            return []
        return self.robots[self.measurement.robot].chain.joint_names

    def check(self):
        """Build and compile the static graph; returns its complexity report."""
        return self.graph().complexity()


# ---------------------------------------------------------------------- loading
def load_scene(path=None, text=None, label=None):
    """Load a scene from a file path or YAML text; raises SceneError."""
    file = label or path or "<scene>"
    if text is None:
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as exc:
            raise SceneError(f"{file}: cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise SceneError(f"{file}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    base_dir = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
    return _build(Node(data, file), base_dir)


def _build(root, base_dir):
    root.mapping(allowed=TOP, required=("links",))
    sc = Scene(root.file)
    head = root.get("scene", {})
    head.mapping(allowed={"name", "root", "description"})
    sc.name = head.get("name", "scene").string()
    sc.root = head.get("root", "world").string()
    if head.has("description"):
        head.get("description").string()

    variables = set()
    for name, n in root.get("unknowns", {}).items():
        n.mapping(allowed={"prior", "unit", "bounds", "resolution"}, required=("prior",))
        prior = n.get("prior").distribution()
        unit = n.get("unit", "m").string(choices={"m", "rad"})
        bounds = None
        if n.has("bounds"):
            b = n.get("bounds").list(length=2)
            bounds = (b[0].number(), b[1].number())
            if not bounds[0] < bounds[1]:
                raise b[1].error(f"a number > {bounds[0]} (bounds are [low, high])")
        elif not np.all(np.isfinite(prior.support())) and prior.moments()[1] <= 0:
            raise n.error("bounds for an unknown whose prior is a point")
        res = n.get("resolution").number(positive=True) if n.has("resolution") else None
        sc.unknowns.append((name, prior, unit, bounds, res))
        variables.add(name)
    for name, n in root.get("free", {}).items():
        n.mapping(allowed={"prior", "unit"}, required=("prior",))
        sc.free.append((name, n.get("prior").distribution(), n.get("unit", "rad").string(choices={"m", "rad"})))
        variables.add(name)

    frames = {sc.root}
    for name, n in root.get("robots", {}).items():
        spec = _robot(name, n, base_dir)
        sc.robots[name] = spec
        frames.add(spec.base_frame)
        if spec.mode == "unknown":
            for j in spec.chain.all_joints:
                frames.add(f"{name}/{j.name}")
            frames.add(spec.tool_frame)
            for j in spec.chain.joints:
                lo, hi = j.limits
                prior_node = n.get("joint_prior") if n.has("joint_prior") else None
                prior = prior_node.distribution() if prior_node is not None else D.Uniform(lo, hi)
                sc.unknowns.append((j.name, prior, "rad" if j.kind == "revolute" else "m", (lo, hi), None))
                sc.constraints.append((f"{j.name}_limits", j.name, lo, hi))
                variables.add(j.name)
    for r in sc.robots.values():
        if r.base_parent not in frames and r.base_parent not in _declared_children(root):
            raise root.child("robots", None).child(r.name, None).child("base", None).child("parent", r.base_parent).error(
                "a frame of the scene (the root, a robot frame, an entity or a link's child)",
                got=f"unknown frame {r.base_parent!r}")

    for name, n in root.get("entities", {}).items():
        sc.entities[name] = _entity(name, n, variables)
        frames.add(name)
    for name, n in root.get("parts", {}).items():
        n.mapping(allowed={"frame", "entities"})
        ents = [e.string() for e in n.get("entities", []).list()]
        for i, e in enumerate(ents):
            if e not in sc.entities:
                raise n.get("entities").list()[i].error(f"an entity name (one of {sorted(sc.entities)})")
        sc.parts[name] = {"frame": n.get("frame", name).string(), "entities": ents}

    links_node = root.get("links")
    children = {}
    for name, n in links_node.items():
        children[name] = n.get("child").string() if n.has("child") else None
    frames.update(c for c in children.values() if c)
    for name, n in links_node.items():
        n.mapping(allowed={"parent", "child", "pose", "distribution", "status", "values"}, required=("parent", "child"))
        parent, child = n.get("parent").string(), n.get("child").string()
        if parent not in frames:
            raise n.get("parent").error(f"a known frame or entity (the root {sc.root!r}, a robot frame, an entity "
                                        f"or a link's child)", got=f"unknown frame {parent!r}")
        pose, laws = {}, {}
        if n.has("status"):
            pose, laws = _status_link(name, n, variables, sc)
        if n.has("pose"):
            pose.update(n.get("pose").pose(variables))
        relation = parent in sc.entities and child in sc.entities
        for key, dn in n.get("distribution", {}).items():
            allowed = RELATION_LAWS | set(PARAMS) if relation else set(PARAMS)
            if key not in allowed:
                raise dn.error(f"a law name ({', '.join(sorted(allowed))})", got=f"key {key!r}")
            if key in pose:
                raise dn.error(f"a law on a parameter without a pose value (pose.{key} is set)", got="both")
            laws[key] = dn.distribution()
        sc.links.append((name, parent, child, pose, laws))
        sc.link_paths[name] = f"links.{name}"

    for name, n in root.get("constraints", {}).items():
        n.mapping(allowed={"expr", "low", "high"}, required=("expr", "low", "high"))
        lo, hi = n.get("low").number(), n.get("high").number()
        if not lo < hi:
            raise n.get("high").error(f"a number > low ({lo})")
        sc.constraints.append((name, n.get("expr").expr(variables), lo, hi))

    meas = root.get("measurements", {})
    items = meas.items()
    if len(items) > 1:
        raise meas.error("at most one measurement kind")
    for name, n in items:
        n.mapping(allowed={"kind", "robot", "faces", "distribution", "prefix"},
                  required=("kind", "robot", "faces", "distribution"))
        kind = n.get("kind").string(choices={"touch_probe"})
        robot = n.get("robot").string()
        if robot not in sc.robots:
            raise n.get("robot").error(f"a robot of the scene (one of {sorted(sc.robots)})")
        if sc.robots[robot].mode != "measured":
            raise n.get("robot").error("a robot with 'joints: measured'")
        faces = []
        for fn in n.get("faces").list(min_length=1):
            f = fn.string()
            if not isinstance(sc.entities.get(f), Face):
                raise fn.error(f"a face entity (faces: {sorted(k for k, e in sc.entities.items() if isinstance(e, Face))})",
                               got=f"{f!r}")
            faces.append(f)
        laws = {}
        for key, dn in n.get("distribution").items():
            if key != "tz":
                raise dn.error("the law 'tz' (distance along the face normal)", got=f"key {key!r}")
            laws[key] = dn.distribution()
        if "tz" not in laws:
            raise n.get("distribution").error("a law 'tz'")
        sc.measurement = MeasurementSpec(name, kind, robot, faces, laws, n.get("prefix", "c").string(), n.path)

    prob = root.get("problem", {})
    prob.mapping(allowed={"kind", "estimate", "task"})
    sc.problem["kind"] = prob.get("kind", "calibration").string(choices={"calibration", "ik"})
    for en in prob.get("estimate", []).list():
        f = en.string()
        if f not in frames:
            raise en.error("a frame of the scene", got=f"unknown frame {f!r}")
        sc.problem["estimate"].append(f)
    if prob.has("task"):
        t = prob.get("task").string()
        if t not in sc.link_paths:
            raise prob.get("task").error(f"a link name (one of {sorted(sc.link_paths)})")
        sc.problem["task"] = t
    if sc.problem["kind"] == "ik" and sc.problem["task"] is None:
        raise prob.error("a 'task' link for an ik problem", got="none")

    if root.has("solver"):
        sn = root.get("solver")
        sn.mapping()
        try:
            sc.solver = SolverOptions.from_dict(sn.value, where=f"{root.file}: solver")
        except (TypeError, ValueError) as exc:
            raise SceneError(str(exc) if str(exc).startswith(root.file) else f"{root.file}: solver: {exc}") from None

    try:
        sc.check()
    except GraphError as exc:
        msg = str(exc)
        path = next((p for n_, p in sc.link_paths.items() if f"'{n_}'" in msg), "links")
        raise SceneError(f"{root.file}: {path}: {msg}") from None
    return sc


def _declared_children(root):
    out = set()
    if isinstance(root.value.get("links"), dict):
        for v in root.value["links"].values():
            if isinstance(v, dict) and isinstance(v.get("child"), str):
                out.add(v["child"])
    return out


def _status_link(name, n, variables, sc):
    """Return the paper's New_Link(status, values): X values are priors, L laws, F numbers."""
    status = n.get("status").string()
    if len(status) != 6 or set(status) - set("XLF"):
        raise n.get("status").error("six letters of X, L, F (tx ty tz rx ry rz), e.g. 'XXFFFX'",
                                    got=f"{status!r} ({len(status)} entries)")
    vals = n.get("values").list(length=6)
    pose, laws = {}, {}
    for p, s, vn, unit in zip(PARAMS, status, vals, ("m", "m", "m", "rad", "rad", "rad")):
        if s == "F":
            pose[p] = vn.expr(variables)
        elif s == "L":
            laws[p] = vn.distribution()
        else:
            var = f"{name}.{p}"
            prior = vn.distribution()
            sc.unknowns.append((var, prior, unit, None, None))
            variables.add(var)
            pose[p] = var
    return pose, laws


def _robot(name, n, base_dir):
    n.mapping(allowed={"dh", "urdf", "base", "tool", "joint_zero", "joint_zeros", "limits", "joints", "joint_prior",
                       "tool_frame"})
    if n.has("dh") == n.has("urdf"):
        raise n.error("exactly one of 'dh' or 'urdf'", got="both" if n.has("dh") else "neither")
    default_zero = n.get("joint_zero").distribution() if n.has("joint_zero") else D.Gaussian(0.0, 0.01)
    zeros = {k: v.distribution() for k, v in n.get("joint_zeros", {}).items()}
    limits = {}
    for k, v in n.get("limits", {}).items():
        lv = v.list(length=2)
        lo, hi = lv[0].number(), lv[1].number()
        if not lo < hi:
            raise lv[1].error(f"a number > {lo} (limits are [low, high])")
        limits[k] = (lo, hi)
    base_node = n.get("base", {})
    base_node.mapping(allowed={"parent", "pose"})
    base_parent = base_node.get("parent", "world").string()
    base = base_node.get("pose", [0, 0, 0, 0, 0, 0]).number_pose() if base_node.has("pose") else [0.0] * 6
    tool = n.get("tool").number_pose() if n.has("tool") else [0.0] * 6
    if n.has("dh"):
        dh = n.get("dh")
        dh.mapping(allowed={"joints"}, required=("joints",))
        rows = []
        for jn in dh.get("joints").list(min_length=1):
            jn.mapping(allowed={"name", "d", "a", "alpha", "offset"}, required=("name",))
            jname = jn.get("name").string()
            rows.append(dict(name=jname, d=jn.get("d", 0.0).number(), a=jn.get("a", 0.0).number(),
                             alpha=jn.get("alpha", 0.0).number(), offset=jn.get("offset", 0.0).number(),
                             zero_prior=zeros.get(jname, default_zero),
                             limits=limits.get(jname, limits.get("default", (-math.radians(170), math.radians(170))))))
        names = [r["name"] for r in rows]
        if len(set(names)) != len(names):
            raise dh.get("joints").error("unique joint names", got=f"names {names}")
        chain = SerialChain.from_dh(name, rows, base=base, tool=tool)
    else:
        un = n.get("urdf")
        un.mapping(allowed={"path", "xml", "base_link", "tip_link"})
        if un.has("path") == un.has("xml"):
            raise un.error("exactly one of 'path' or 'xml' (the robot_description string)",
                           got="both" if un.has("path") else "neither")
        if un.has("path"):
            p = un.get("path").string()
            full = p if os.path.isabs(p) else os.path.join(base_dir, p)
            try:
                with open(full, encoding="utf-8") as f:
                    xml = f.read()
            except OSError as exc:
                raise un.get("path").error("a readable URDF file", got=f"{p!r} ({exc.strerror})") from None
        else:
            xml = un.get("xml").string()
        try:
            chain = chain_from_urdf(xml, name, base_link=un.get("base_link").string() if un.has("base_link") else None,
                                    tip_link=un.get("tip_link").string() if un.has("tip_link") else None,
                                    zero_priors=zeros, limits={k: v for k, v in limits.items() if k != "default"},
                                    base=base, tool=tool, default_zero=default_zero)
        except UrdfError as exc:
            raise un.error("a URDF with a serial chain", got=str(exc)) from None
    known = {j.name for j in chain.joints}
    for k in list(zeros) + [k for k in limits if k != "default"]:
        if k not in known:
            raise n.error(f"joint names of the robot ({sorted(known)}) in joint_zeros/limits", got=f"{k!r}")
    mode = n.get("joints", "measured").string(choices={"measured", "unknown"})
    tool_frame = n.get("tool_frame", f"{name}/tool").string()
    return RobotSpec(name, chain, mode, base_parent, None, tool_frame, n.path)


def _entity(name, n, variables):
    n.mapping(required=("type",))
    kind = n.get("type").string(choices={"vertex", "edge", "face", "sphere", "cylinder"})
    try:
        if kind == "vertex":
            n.mapping(allowed={"type"})
            return Vertex(name)
        if kind == "edge":
            n.mapping(allowed={"type", "a", "b"}, required=("a", "b"))
            a, b = ([v.number() for v in n.get(k).list(length=3)] for k in ("a", "b"))
            return Edge(name, a, b)
        if kind == "face":
            n.mapping(allowed={"type", "rectangle", "vertices"})
            if n.has("rectangle") == n.has("vertices"):
                raise n.error("exactly one of 'rectangle: [half_x, half_y]' or 'vertices: [[x, y], ...]'")
            if n.has("rectangle"):
                r = n.get("rectangle").list(length=2)
                return Face.rectangle(name, r[0].expr(variables), r[1].expr(variables))
            verts = []
            for vn in n.get("vertices").list(min_length=3):
                xy = vn.list(length=2)
                verts.append((xy[0].expr(variables), xy[1].expr(variables)))
            return Face(name, verts)
        if kind == "sphere":
            n.mapping(allowed={"type", "radius"}, required=("radius",))
            return Sphere(name, n.get("radius").expr(variables))
        n.mapping(allowed={"type", "radius", "length"}, required=("radius", "length"))
        return Cylinder(name, n.get("radius").expr(variables), n.get("length").expr(variables))
    except ValueError as exc:
        if isinstance(exc, SceneError):
            raise
        raise n.error(f"a valid {kind}", got=str(exc)) from None
