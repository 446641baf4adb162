"""Design scenes (``problem.kind: design``) -> :class:`DesignScene`: the placement-design problem and its options.

A design scene (``config/scenes/wheel_mounting_design.yaml``) uses the scene format's
sections (``scene``, ``unknowns``, ``robots``, ``entities``, ``links``, ``solver``, read by
their own parsers) and adds:

* in the robot block, ``base: {parent: ROOT, pose: {tx: X, ty: Y, tz: NUMBER, rz: YAW}}``
  with the three placement unknowns, and ``joints: per_target`` (one chain per target, the
  unknowns ``<target>_<joint>``, the joint zeros shared);
* a ``design:`` section: ``robot``, ``placement`` (the three unknowns: x, y, yaw),
  ``targets`` (frames the tool frame must coincide with), ``task_distribution`` (a law on
  each of tx ty tz rx ry rz of the tool frame in a target frame), ``hub: {frame, radius}``
  (the person's choice faces that frame's z axis; the pictures draw it),
  ``comparisons: {person: {distance}, manipulability: {grid}}``, ``heat_map: {grid,
  draws}``, ``draws`` and ``options`` (:class:`~bayes_cad_ros.problems.design.DesignOptions`).

The generic loader (:func:`~bayes_cad_ros.scene.loader.load_scene`) does not read this kind;
:func:`load_design_scene` does, with the same untrusted-input rules (:mod:`~bayes_cad_ros.safe_input`)
and errors naming the file and the key path.
"""

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ..core.expressions import Expr
from ..core.poses import PARAMS, mat, vect
from ..problems.design import PLACEMENT, DesignOptions, DesignProblem
from .exprs import constant
from .loader import _ahead, read_scene_document
from .robots import parse_robot
from .schema import Node, ParseContext, SceneError
from .sections import parse_entities, parse_header, parse_links, parse_unknowns

TOP_KEYS = {"scene", "unknowns", "robots", "entities", "links", "design", "problem", "solver"}
DESIGN_KEYS = {"robot", "placement", "targets", "task_distribution", "hub", "comparisons", "heat_map", "draws",
               "options"}
ROBOT_DESIGN_KEYS = ("base", "joints")          # read here; the rest of the block by the robot parser


@dataclass
class DesignScene:
    """A loaded design scene: the problem, the options, the heat-map grid and the seed it asks for."""

    file: str
    name: str
    problem: DesignProblem
    options: DesignOptions
    grid: int
    seed: int
    description: str = ""


def load_design_scene(path: str | None = None, text: str | None = None, label: str | None = None) -> DesignScene:
    """Load a design scene from a file or from YAML text.

    Parameters
    ----------
    path : str, optional
        The scene file.
    text : str, optional
        YAML text instead of a file.
    label : str, optional
        The name errors give the document (default ``path`` or ``<scene>``).

    Returns
    -------
    DesignScene

    Raises
    ------
    SceneError
        Naming the file, the key path and what was expected.
    """
    return build_design_scene(*read_scene_document(path, text, label, "load_design_scene"))


def is_design_document(root: Node) -> bool:
    """Tell whether a parsed scene document says ``problem.kind: design``."""
    doc = root.value
    problem = doc.get("problem") if isinstance(doc, dict) else None
    return isinstance(problem, dict) and problem.get("kind") == "design"


def is_design_file(path: str) -> bool:
    """Tell whether a file is a readable YAML scene that says ``problem.kind: design`` (False on any error)."""
    try:
        return is_design_document(read_scene_document(path, None, None, "is_design_file")[0])
    except SceneError:
        return False


def build_design_scene(root: Node, base_dir: str) -> DesignScene:
    """Read a parsed design document (see the module docstring)."""
    root.mapping(allowed=TOP_KEYS, required=("robots", "links", "design", "problem"))
    root.get("problem").mapping(allowed={"kind"}, required=("kind",)).get("kind").string(choices={"design"})
    ctx = ParseContext(root.file, base_dir, ahead=_ahead(root))
    header = parse_header(root.get("scene", {}), ctx)
    unknowns = {u.name: u for u in parse_unknowns(root.get("unknowns", {}), ctx)}
    dn = root.get("design").mapping(allowed=DESIGN_KEYS,
                                    required=("robot", "placement", "targets", "task_distribution"))
    names = [n.string() for n in dn.get("placement").list(length=3)]
    bounds = _placement_bounds(dn.get("placement"), names, unknowns)
    arm, base_z = _robot(root.get("robots"), dn.get("robot"), names, header.root, base_dir)
    ctx.specs["entities"] = parse_entities(root.get("entities", {}), ctx)
    frames = _frame_poses(parse_links(root.get("links"), ctx), header.root, root.get("links"))
    targets = []
    for tn in dn.get("targets").list(min_length=1):
        t = tn.string()
        if t not in frames:
            raise tn.error(f"a frame placed by the links from {header.root!r} with constant poses", got=repr(t))
        targets.append((t, vect(frames[t])))
    td = dn.get("task_distribution").mapping(allowed=set(PARAMS), required=PARAMS)
    laws = {p: td.get(p).distribution() for p in PARAMS}
    hub = _hub(dn.get("hub", {}), frames)
    if hub:
        hub["pitch_radius"] = float(np.mean([np.linalg.norm(v[:3] - hub["centre"]) for _, v in targets]))
    options = _options(dn)
    try:
        problem = DesignProblem(header.name, arm, targets, laws, bounds, base_z=base_z, hub=hub,
                                description=header.description)
    except ValueError as exc:
        raise dn.error("a design problem", got=str(exc)) from None
    grid = dn.get("heat_map", {}).mapping(allowed={"grid", "draws"}).get("grid", 15).integer(minimum=2, maximum=201)
    seed = root.get("solver", {}).mapping(allowed={"seed"}).get("seed", 0).integer(minimum=0, maximum=2 ** 63 - 1)
    return DesignScene(root.file, header.name, problem, options, grid, seed, header.description)


def _placement_bounds(pn: Node, names: list[str], unknowns: dict[str, Any]) -> dict[str, tuple[float, float]]:
    """Return the search boxes of the placement unknowns (bounds, else the prior's support), keyed x/y/yaw."""
    if len(set(names)) != 3:
        raise pn.error("three different unknowns (x, y, yaw)", got=str(names))
    out = {}
    for role, (name, n) in zip(PLACEMENT, zip(names, pn.list(length=3))):
        if name not in unknowns:
            raise n.error(f"an unknown declared under unknowns (one of {sorted(unknowns)})", got=repr(name))
        u = unknowns[name]
        lo, hi = u.bounds if u.bounds is not None else (float(v) for v in u.prior.support())
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise n.error(f"unknowns.{name}: a bounded search box (bounds or a uniform prior)")
        out[role] = (float(lo), float(hi))
    return out


def _robot(rsn: Node, name_node: Node, placement: list[str], root: str, base_dir: str) -> tuple[Any, float]:
    """Return the design's robot chain (base at the identity) and base height; its base must carry the placement."""
    name = name_node.string()
    robots = dict(rsn.items())
    if name not in robots:
        raise name_node.error(f"a robot of robots ({sorted(robots)})", got=repr(name))
    extra = sorted(set(robots) - {name})
    if extra:
        raise robots[extra[0]].error("one robot (the design's)", got=f"another robot {extra[0]!r}")
    rn = robots[name].mapping()
    rn.get("joints", "per_target").string(choices={"per_target"})
    bn = rn.get("base", {}).mapping(allowed={"parent", "pose"}, required=("pose",))
    if bn.get("parent", root).string() != root:
        raise bn.get("parent").error(f"the root frame {root!r} (the placement is in it)")
    pose = bn.get("pose").pose(placement)
    want = {"tx": placement[0], "ty": placement[1], "rz": placement[2]}
    for p in PARAMS:
        e = pose.get(p, Expr(0.0))
        if p in want and not (e.variables() == {want[p]} and getattr(e, "coefs")[want[p]] == 1.0 and constant(e) == 0.0):
            raise bn.get("pose").child(p, None).error(f"the placement unknown {want[p]!r}")
        if p not in want and not e.is_const or p in ("rx", "ry") and constant(e) != 0.0:
            raise bn.get("pose").child(p, None).error("0" if p in ("rx", "ry") else "a number (the base height)")
    rest = Node({k: v for k, v in rn.value.items() if k not in ROBOT_DESIGN_KEYS}, rn.file, rn.path)
    spec = parse_robot(name, rest, base_dir)
    return spec.chain, float(constant(pose.get("tz", Expr(0.0))))


def _frame_poses(links: Any, root: str, node: Node) -> dict[str, np.ndarray]:
    """Return the world poses (4, 4) of every frame the links place from the root with constant poses."""
    by_child = {lk.child: lk for lk in links}
    out: dict[str, np.ndarray] = {root: np.eye(4)}

    def pose_of(frame: str, depth: int = 0) -> np.ndarray | None:
        if frame in out:
            return out[frame]
        lk = by_child.get(frame)
        if lk is None or depth > len(by_child) or lk.laws or any(not Expr.of(e).is_const for e in lk.pose.values()):
            return None
        parent = pose_of(lk.parent, depth + 1)
        if parent is None:
            return None
        v = [float(constant(Expr.of(lk.pose.get(p, 0.0)))) for p in PARAMS]
        out[frame] = parent @ mat(np.array(v))
        return out[frame]

    for child in by_child:
        pose_of(child)
    return out


def _hub(hn: Node, frames: dict[str, np.ndarray]) -> dict[str, Any]:
    """Return the hub's display geometry: its frame's origin and z axis (the outward normal), its radius."""
    hn.mapping(allowed={"frame", "radius"})
    if not hn.has("frame"):
        return {}
    f = hn.get("frame").string()
    if f not in frames:
        raise hn.get("frame").error("a frame placed by the links with constant poses", got=repr(f))
    T = np.where(np.abs(frames[f]) < 1e-12, 0.0, frames[f])          # no -1e-16 in the documents
    return {"centre": T[:3, 3].tolist(), "normal": T[:3, 2].tolist(),
            "radius": hn.get("radius", 0.2).number(positive=True), "frame": f}


def _options(dn: Node) -> DesignOptions:
    """Read the design options from ``design.options``, ``draws``, ``heat_map.draws`` and ``comparisons``."""
    names = {f.name for f in fields(DesignOptions)} - {"draws", "map_draws", "manipulability_grid", "person_distance"}
    on = dn.get("options", {}).mapping(allowed=names)
    kw: dict[str, Any] = {k: n.integer(minimum=0, maximum=10 ** 7) for k, n in on.items()}
    if dn.has("draws"):
        kw["draws"] = dn.get("draws").integer(minimum=100, maximum=10 ** 7)
    hm = dn.get("heat_map", {}).mapping(allowed={"grid", "draws"})
    if hm.has("draws"):
        kw["map_draws"] = hm.get("draws").integer(minimum=100, maximum=10 ** 7)
    cn = dn.get("comparisons", {}).mapping(allowed={"person", "manipulability"})
    person = cn.get("person", {}).mapping(allowed={"distance"})
    if person.has("distance"):
        kw["person_distance"] = person.get("distance").number(positive=True)
    manip = cn.get("manipulability", {}).mapping(allowed={"grid"})
    if manip.has("grid"):
        kw["manipulability_grid"] = manip.get("grid").integer(minimum=2, maximum=1001)
    try:
        return replace(DesignOptions(), **kw).validate()
    except ValueError as exc:
        raise dn.get("options").error("valid design options", got=str(exc)) from None
