"""One small parser per top-level section of a scene file, and the table that orders them.

Each parser has the signature ``parse_<section>(node, ctx) -> spec``: ``node`` is the
section's :class:`~bayes_cad_ros.scene.schema.Node` (an empty mapping when the key is
missing), ``ctx`` the :class:`~bayes_cad_ros.scene.schema.ParseContext` (the names declared
by the sections before it, to which it adds its own), and the result that section's spec
(:mod:`bayes_cad_ros.scene.specs`).  Errors are :class:`~bayes_cad_ros.scene.schema.SceneError`
naming the key path.  :data:`SECTIONS` lists them in
dependency order; :func:`~bayes_cad_ros.scene.loader.load_scene` runs them and stores
each result in the :class:`~bayes_cad_ros.scene.scene.Scene` field of the same name.

Extending the format:

* a new top-level section (``design:``, ``suggest:``): write ``parse_design(node, ctx)``
  returning its spec, add ``Section("design", "design", parse_design)`` to
  :data:`SECTIONS` after the sections it refers to, and a ``design`` field to ``Scene``;
* a new entity type (a plane): one entry in :data:`ENTITY_KINDS`;
* a new measurement kind: one entry in :data:`MEASUREMENT_KINDS`; a new kind of touched
  artefact (faces, spheres and cylinders are): one entry in
  :data:`~bayes_cad_ros.problems.touch.TOUCH_LAWS` (the entity type and the law
  its relation with a probe tip takes), which :data:`PROBE_TARGETS` follows.
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.geometry import Cylinder, Edge, Entity, Face, Sphere, Vertex
from ..core.poses import PARAMS
from ..core.solver import SolverOptions
from .robots import parse_robots
from .schema import Node, ParseContext, SceneError, check_solver_options
from ..problems.touch import TOUCH_LAWS
from .specs import (ConstraintSpec, FreeSpec, HeaderSpec, LinkSpec, MeasurementSpec, ProblemSpec, SuggestSpec,
                    TcpMapSpec, UnknownSpec)

RELATION_LAWS = {"tz", "rx", "ry", "distance"}
PARAM_UNITS = ("m", "m", "m", "rad", "rad", "rad")


# ---------------------------------------------------------------------- scene, unknowns, free
def parse_header(node: Node, ctx: ParseContext) -> HeaderSpec:
    """Parse ``scene: {name, root, description}``.

    Returns
    -------
    HeaderSpec
        Its root frame is declared in ``ctx.frames``.
    """
    node.mapping(allowed={"name", "root", "description"})
    spec = HeaderSpec(name=node.get("name", "scene").string(), root=node.get("root", "world").string(),
                      description=node.get("description").string() if node.has("description") else "")
    ctx.frames.add(spec.root)
    return spec


def _unknown(name: str, n: Node) -> UnknownSpec:
    n.mapping(allowed={"prior", "unit", "bounds", "resolution"}, required=("prior",))
    prior = n.get("prior").distribution()
    bounds = None
    if n.has("bounds"):
        b = n.get("bounds").list(length=2)
        bounds = (b[0].number(), b[1].number())
        if not bounds[0] < bounds[1]:
            raise b[1].error(f"a number > {bounds[0]} (bounds are [low, high])")
    elif not np.all(np.isfinite(prior.support())) and prior.moments()[1] <= 0:
        raise n.error("bounds for an unknown whose prior is a point")
    res = n.get("resolution").number(positive=True) if n.has("resolution") else None
    return UnknownSpec(name, prior, n.get("unit", "m").string(choices={"m", "rad"}), bounds, res, n.path)


def parse_unknowns(node: Node, ctx: ParseContext) -> tuple[UnknownSpec, ...]:
    """Parse ``unknowns: {NAME: {prior, unit, bounds, resolution}}``: the unknowns X.

    Returns
    -------
    tuple of UnknownSpec
        In file order; their names are declared in ``ctx.variables``.
    """
    out = tuple(_unknown(name, n) for name, n in node.items())
    ctx.variables.update(u.name for u in out)
    return out


def parse_free(node: Node, ctx: ParseContext) -> tuple[FreeSpec, ...]:
    """Parse ``free: {NAME: {prior, unit}}``: shared free variables L.

    Returns
    -------
    tuple of FreeSpec
        Their names are declared in ``ctx.variables``.
    """
    out = []
    for name, n in node.items():
        n.mapping(allowed={"prior", "unit"}, required=("prior",))
        out.append(FreeSpec(name, n.get("prior").distribution(), n.get("unit", "rad").string(choices={"m", "rad"}),
                            n.path))
    ctx.variables.update(f.name for f in out)
    return tuple(out)


# ---------------------------------------------------------------------- entities
def _vertex(name: str, n: Node, variables: set[str]) -> Entity:
    n.mapping(allowed={"type"})
    return Vertex(name)


def _edge(name: str, n: Node, variables: set[str]) -> Entity:
    n.mapping(allowed={"type", "a", "b"}, required=("a", "b"))
    a, b = ([v.number() for v in n.get(k).list(length=3)] for k in ("a", "b"))
    return Edge(name, a, b)


def _face(name: str, n: Node, variables: set[str]) -> Entity:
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


def _sphere(name: str, n: Node, variables: set[str]) -> Entity:
    n.mapping(allowed={"type", "radius"}, required=("radius",))
    return Sphere(name, n.get("radius").expr(variables))


def _cylinder(name: str, n: Node, variables: set[str]) -> Entity:
    n.mapping(allowed={"type", "radius", "length"}, required=("radius", "length"))
    return Cylinder(name, n.get("radius").expr(variables), n.get("length").expr(variables))


ENTITY_KINDS: dict[str, Callable[[str, Node, set[str]], Entity]] = {
    "vertex": _vertex, "edge": _edge, "face": _face, "sphere": _sphere, "cylinder": _cylinder}


def _entity(name: str, n: Node, variables: set[str]) -> Entity:
    n.mapping(required=("type",))
    kind = n.get("type").string(choices=set(ENTITY_KINDS))
    try:
        return ENTITY_KINDS[kind](name, n, variables)
    except SceneError:
        raise
    except ValueError as exc:          # the engine's geometry checks (e.g. a non-convex face)
        raise n.error(f"a valid {kind}", got=str(exc)) from None


def parse_entities(node: Node, ctx: ParseContext) -> dict[str, Entity]:
    """Parse ``entities: {NAME: {type: vertex | edge | face | sphere | cylinder, ...}}``.

    Returns
    -------
    dict of str to Entity
        The engine's entities (dimensions may be expressions of the variables); their names
        are declared in ``ctx.frames``.
    """
    out = {name: _entity(name, n, ctx.variables) for name, n in node.items()}
    ctx.frames.update(out)
    return out


# ---------------------------------------------------------------------- links
def _status_link(name: str, n: Node, variables: set[str]) -> tuple[dict, dict, tuple[UnknownSpec, ...]]:
    """Read the paper's New_Link(status, values): X values are priors, L laws, F numbers or expressions."""
    status = n.get("status").string()
    if len(status) != 6 or set(status) - set("XLF"):
        raise n.get("status").error("six letters of X, L, F (tx ty tz rx ry rz), e.g. 'XXFFFX'",
                                    got=f"{status!r} ({len(status)} entries)")
    pose: dict[str, Any] = {}
    laws: dict[str, Any] = {}
    unknowns = []
    for p, s, vn, unit in zip(PARAMS, status, n.get("values").list(length=6), PARAM_UNITS):
        if s == "F":
            pose[p] = vn.expr(variables)
        elif s == "L":
            laws[p] = vn.distribution()
        else:
            unknowns.append(UnknownSpec(f"{name}.{p}", vn.distribution(), unit, path=vn.path))
            variables.add(f"{name}.{p}")
            pose[p] = f"{name}.{p}"
    return pose, laws, tuple(unknowns)


def _link(name: str, n: Node, ctx: ParseContext, entities: dict[str, Entity]) -> LinkSpec:
    n.mapping(allowed={"parent", "child", "pose", "distribution", "status", "values"}, required=("parent", "child"))
    parent, child = n.get("parent").string(), n.get("child").string()
    if parent not in ctx.frames:
        raise n.get("parent").error("a known frame or entity (the root, a robot frame, an entity or a link's child)",
                                    got=f"unknown frame {parent!r}")
    pose, laws, unknowns = _status_link(name, n, ctx.variables) if n.has("status") else ({}, {}, ())
    if n.has("pose"):
        pose.update(n.get("pose").pose(ctx.variables))
    allowed = RELATION_LAWS | set(PARAMS) if parent in entities and child in entities else set(PARAMS)
    for key, dn in n.get("distribution", {}).items():
        if key not in allowed:
            raise dn.error(f"a law name ({', '.join(sorted(allowed))})", got=f"key {key!r}")
        if key in pose:
            raise dn.error(f"a law on a parameter without a pose value (pose.{key} is set)", got="both")
        laws[key] = dn.distribution()
    return LinkSpec(name, parent, child, pose, laws, unknowns, n.path)


def parse_links(node: Node, ctx: ParseContext) -> tuple[LinkSpec, ...]:
    """Parse ``links: {NAME: {parent, child, pose | status/values, distribution}}``.

    Returns
    -------
    tuple of LinkSpec
        A link between two entities may carry the relation's laws (``tz``, ``rx``, ``ry``,
        ``distance``); a ``status:`` link declares its X parameters as unknowns.
    """
    items = node.items()
    ctx.frames.update(n.get("child").string() for _, n in items if n.has("child"))
    entities = ctx.specs.get("entities", {})
    return tuple(_link(name, n, ctx, entities) for name, n in items)


# ---------------------------------------------------------------------- constraints
def parse_constraints(node: Node, ctx: ParseContext) -> tuple[ConstraintSpec, ...]:
    """Parse ``constraints: {NAME: {expr, low, high}}``: inequalities on the unknowns.

    Returns
    -------
    tuple of ConstraintSpec
    """
    out = []
    for name, n in node.items():
        n.mapping(allowed={"expr", "low", "high"}, required=("expr", "low", "high"))
        lo, hi = n.get("low").number(), n.get("high").number()
        if not lo < hi:
            raise n.get("high").error(f"a number > low ({lo})")
        out.append(ConstraintSpec(name, n.get("expr").expr(ctx.variables), lo, hi, n.path))
    return tuple(out)


# ---------------------------------------------------------------------- measurements
# entity types a probe tip may touch, with the law names of that relation's contact link
# (problems.touch.TOUCH_LAWS: the relation each contact link takes)
PROBE_TARGETS: dict[type, frozenset[str]] = {kind: frozenset({law}) for kind, law in TOUCH_LAWS.items()}
LAW_MEANING = {"tz": "distance along a face normal", "distance": "radial distance to a sphere or cylinder"}


def _probe_artefacts(n: Node, entities: dict[str, Entity]) -> list[str]:
    """Return the entity names a contact may touch: ``artefacts`` (faces, spheres, cylinders) or ``faces``."""
    if n.has("artefacts") == n.has("faces"):
        raise n.error("exactly one of 'artefacts' (faces, spheres or cylinders) or 'faces'",
                      got="both" if n.has("faces") else "neither")
    key = "artefacts" if n.has("artefacts") else "faces"
    kinds = tuple(PROBE_TARGETS) if key == "artefacts" else (Face,)
    targets = sorted(k for k, e in entities.items() if isinstance(e, kinds))
    what = "a face, sphere or cylinder entity" if key == "artefacts" else "a face entity"
    out = []
    for fn in n.get(key).list(min_length=1):
        if fn.string() not in targets:
            raise fn.error(f"{what} ({key}: {targets})", got=f"{fn.value!r}")
        out.append(fn.value)
    return out


def _probe_laws(n: Node, needed: set[str]) -> dict[str, Any]:
    """Return the contact laws by name: exactly those the touched artefacts' relations take."""
    laws = {}
    for key, dn in n.get("distribution").items():
        if key not in needed:
            expected = " or ".join(f"'{k}' ({LAW_MEANING[k]})" for k in sorted(needed))
            raise dn.error(f"the law {expected}", got=f"key {key!r}")
        laws[key] = dn.distribution()
    for key in sorted(needed - set(laws)):
        raise n.get("distribution").error(f"a law '{key}' ({LAW_MEANING[key]})")
    return laws


def _touch_probe(name: str, n: Node, ctx: ParseContext) -> MeasurementSpec:
    n.mapping(allowed={"kind", "robot", "faces", "artefacts", "distribution", "prefix"},
              required=("kind", "robot", "distribution"))
    robots, entities = ctx.specs.get("robots", {}), ctx.specs.get("entities", {})
    robot = n.get("robot").string()
    if robot not in robots:
        raise n.get("robot").error(f"a robot of the scene (one of {sorted(robots)})")
    if robots[robot].mode != "measured":
        raise n.get("robot").error("a robot with 'joints: measured'")
    artefacts = _probe_artefacts(n, entities)
    needed = set().union(*(PROBE_TARGETS[type(entities[a])] for a in artefacts))
    laws = _probe_laws(n, needed)
    return MeasurementSpec(name, "touch_probe", robot, tuple(artefacts), laws, n.get("prefix", "c").string(), n.path)


MEASUREMENT_KINDS: dict[str, Callable[[str, Node, ParseContext], MeasurementSpec]] = {"touch_probe": _touch_probe}


def parse_measurements(node: Node, ctx: ParseContext) -> MeasurementSpec | None:
    """Parse ``measurements: {NAME: {kind: touch_probe, robot, artefacts | faces, distribution, prefix}}`` (at most one).

    Returns
    -------
    MeasurementSpec or None
        None when the scene takes no contacts (an IK task).  ``artefacts`` name faces,
        spheres or cylinders (``faces``: faces only); ``distribution`` holds ``tz`` when a
        face is touched and ``distance`` when a sphere or cylinder is.
    """
    items = node.items()
    if len(items) > 1:
        raise node.error("at most one measurement kind")
    for name, n in items:
        n.mapping(required=("kind",))
        return MEASUREMENT_KINDS[n.get("kind").string(choices=set(MEASUREMENT_KINDS))](name, n, ctx)
    return None


# ---------------------------------------------------------------------- problem, solver
PROBLEM_KINDS = {"calibration", "ik", "self_calibration"}


def _tcp_error_map(n: Node) -> TcpMapSpec:
    n.mapping(allowed={"volume", "shape", "level"}, required=("volume",))
    volume = []
    for vn in n.get("volume").list(length=3):
        lo, hi = (v.number() for v in vn.list(length=2))
        if not lo < hi:
            raise vn.error("[low, high] with low < high", got=f"[{lo}, {hi}]")
        volume.append((lo, hi))
    shape = tuple(v.integer(minimum=1) for v in n.get("shape", [4, 4, 3]).list(length=3))
    level = n.get("level", 0.95).number(positive=True)
    if not level < 1.0:
        raise n.get("level").error("a quantile level in (0, 1)")
    return TcpMapSpec(tuple(volume), shape, level)


def _calibrated_robot(node: Node, ctx: ParseContext) -> str:
    """Return ``problem.robot`` of a self-calibration: the measuring robot, whose kinematics depend on unknowns only."""
    measurement = ctx.specs.get("measurements")
    robots = ctx.specs.get("robots", {})
    if measurement is None:
        raise node.error("a 'measurements' section (the contacts a self-calibration is solved on)", got="none")
    rn = node.get("robot", measurement.robot)
    robot = rn.string()
    if robot != measurement.robot:
        raise rn.error(f"the measuring robot {measurement.robot!r} (measurements.{measurement.name}.robot)")
    chain = robots[robot].chain
    free = {f.name for f in ctx.specs.get("free", ())}
    if not chain.variables():
        raise rn.error("a robot whose kinematics depend on unknowns (DH fields, offsets or tool as expressions)",
                       got=f"robot {robot!r} with numeric kinematics")
    others = sorted(chain.variables() & free)
    if others:
        raise rn.error("a robot whose kinematics depend on unknowns only (the calibrated model is their MAP)",
                       got=f"free variables {others} in robot {robot!r}")
    return robot


def _self_calibration(node: Node, ctx: ParseContext) -> dict[str, Any]:
    out: dict[str, Any] = {"robot": _calibrated_robot(node, ctx)}
    if node.has("tcp_error_map"):
        out["tcp_error_map"] = _tcp_error_map(node.get("tcp_error_map"))
    if node.has("export"):
        en = node.get("export")
        en.mapping(allowed={"tool_link"})
        out["export_tool_link"] = en.get("tool_link", "tool").string()
    return out


def parse_problem(node: Node, ctx: ParseContext) -> ProblemSpec:
    """Parse ``problem: {kind: calibration | ik | self_calibration, estimate, task, robot, tcp_error_map, export}``.

    Returns
    -------
    ProblemSpec
        An ``ik`` problem must name its ``task`` link; a ``self_calibration`` names the
        calibrated ``robot`` (default: the measuring one), an optional ``tcp_error_map:
        {volume, shape, level}`` and ``export: {tool_link}``.
    """
    node.mapping(allowed={"kind", "estimate", "task", "robot", "tcp_error_map", "export"})
    kind = node.get("kind", "calibration").string(choices=PROBLEM_KINDS)
    for key in ("robot", "tcp_error_map", "export"):
        if node.has(key) and kind != "self_calibration":
            raise node.get(key).error(f"no key {key!r} for a {kind} problem (it belongs to kind: self_calibration)",
                                      got="an unexpected key")
    estimate = []
    for en in node.get("estimate", []).list():
        if en.string() not in ctx.frames:
            raise en.error("a frame of the scene", got=f"unknown frame {en.value!r}")
        estimate.append(en.value)
    links = [lk.name for lk in ctx.specs.get("links", ())]
    task = None
    if node.has("task"):
        task = node.get("task").string()
        if task not in links:
            raise node.get("task").error(f"a link name (one of {sorted(links)})")
    if kind == "ik" and task is None:
        raise node.error("a 'task' link for an ik problem", got="none")
    extra = _self_calibration(node, ctx) if kind == "self_calibration" else {}
    return ProblemSpec(kind, tuple(estimate), task, **extra)


def parse_solver(node: Node, ctx: ParseContext) -> SolverOptions:
    """Parse ``solver:``, the options of ``config/solver.yaml`` (defaults for what is missing).

    Returns
    -------
    SolverOptions
        Validated; an unknown or out-of-range option is a SceneError naming it.
    """
    options = check_solver_options(node)          # types and ranges first, naming the key (scene/schema.py)
    try:
        return SolverOptions.from_dict(options, where=f"{ctx.file}: solver")
    except (TypeError, ValueError) as exc:
        raise SceneError(str(exc) if str(exc).startswith(ctx.file) else f"{ctx.file}: solver: {exc}") from None


# ---------------------------------------------------------------------- suggest (where to touch next)
SUGGEST_KEYS = {"target", "target_std", "n", "max_tilt_deg", "stand_off", "spacing", "seed", "floor_z", "ik_starts",
                "criterion"}
SUGGEST_CRITERIA = {"excess", "std", "information"}
TCP_ERROR = "tcp_error"


def _suggest_target(node: Node, ctx: ParseContext) -> str | tuple[str, ...]:
    """Return ``suggest.target``: 'all', 'tcp_error' (self-calibration) or a list of unknown names."""
    unknowns = [u.name for u in ctx.specs.get("unknowns", ())]
    for lk in ctx.specs.get("links", ()):
        unknowns += [u.name for u in lk.unknowns]
    tn = node.get("target", "all")
    if isinstance(tn.value, str):
        name = tn.string()
        if name == TCP_ERROR and ctx.specs["problem"].kind != "self_calibration":
            raise tn.error("'all' or a list of unknowns ('tcp_error' is for problem.kind: self_calibration)",
                           got="'tcp_error'")
        if name in ("all", TCP_ERROR):
            return name
        items = [tn]
    else:
        items = tn.list(min_length=1)
    names = []
    for it in items:
        if it.string() not in unknowns:
            raise it.error(f"'all', 'tcp_error' or unknown names (one of {unknowns})", got=f"{it.value!r}")
        names.append(it.value)
    return tuple(names)


def _suggest_target_std(node: Node, target: str | tuple[str, ...],
                        unknowns: list[str]) -> float | dict[str, float] | None:
    """Return ``suggest.target_std``: one number, or a mapping from target names to numbers."""
    if not node.has("target_std"):
        return None
    sn = node.get("target_std")
    if not isinstance(sn.value, dict):
        return sn.number(positive=True)
    if target == TCP_ERROR:
        raise sn.error("one number (m, the RMS tip error target of target: tcp_error)")
    names = unknowns if target == "all" else list(target)
    out = {}
    for k, vn in sn.items():
        if k not in names:
            raise vn.error(f"a target std per target unknown (one of {names})", got=f"key {k!r}")
        out[k] = vn.number(positive=True)
    return out


def _ik_starts(node: Node, ctx: ParseContext) -> tuple[tuple[float, ...], ...]:
    """Return ``suggest.ik_starts``: joint vectors of the measuring robot's length."""
    if not node.has("ik_starts"):
        return ()
    m = ctx.specs["measurements"]
    n = ctx.specs["robots"][m.robot].chain.n
    return tuple(tuple(v.number() for v in qn.list(length=n)) for qn in node.get("ik_starts").list(min_length=1))


def parse_suggest(node: Node, ctx: ParseContext) -> SuggestSpec | None:
    """Parse ``suggest: {target, target_std, n, max_tilt_deg, stand_off, spacing, seed, floor_z, ik_starts, criterion}``.

    Returns
    -------
    SuggestSpec or None
        None when the section is missing; a scene without ``measurements`` cannot have one.
    """
    if node.value == {}:
        return None
    node.mapping(allowed=SUGGEST_KEYS)
    if ctx.specs.get("measurements") is None:
        raise node.error("no 'suggest' section in a scene without 'measurements' (nothing is touched)",
                         got="a suggest section")
    target = _suggest_target(node, ctx)
    unknowns = [u.name for u in ctx.specs.get("unknowns", ())]
    unknowns += [u.name for lk in ctx.specs.get("links", ()) for u in lk.unknowns]
    tilt = node.get("max_tilt_deg", 45.0).number(nonnegative=True)
    if not tilt < 90.0:
        raise node.get("max_tilt_deg").error("an angle in degrees in [0, 90)")
    floor_z = node.get("floor_z").number() if node.has("floor_z") else None
    return SuggestSpec(target=target, target_std=_suggest_target_std(node, target, unknowns),
                       n=node.get("n", 5).integer(minimum=1, maximum=1000), max_tilt=float(np.radians(tilt)),
                       stand_off=node.get("stand_off", 0.020).number(positive=True),
                       spacing=node.get("spacing", 0.06).number(positive=True),
                       seed=node.get("seed", 0).integer(minimum=0), floor_z=floor_z, ik_starts=_ik_starts(node, ctx),
                       criterion=node.get("criterion", "excess").string(choices=SUGGEST_CRITERIA), path=node.path)


# ---------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Section:
    """A top-level key, the Scene field its spec goes to, and its parser."""

    key: str
    field: str
    parse: Callable[[Node, ParseContext], Any]
    required: bool = False


# dependency order: a section may refer to what the sections above it declared
SECTIONS: tuple[Section, ...] = (
    Section("scene", "header", parse_header),
    Section("unknowns", "unknowns", parse_unknowns),
    Section("free", "free", parse_free),
    Section("robots", "robots", parse_robots),
    Section("entities", "entities", parse_entities),
    Section("links", "links", parse_links, required=True),
    Section("constraints", "constraints", parse_constraints),
    Section("measurements", "measurements", parse_measurements),
    Section("problem", "problem", parse_problem),
    Section("solver", "solver", parse_solver),
    Section("suggest", "suggest", parse_suggest),
)
