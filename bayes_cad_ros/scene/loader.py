"""YAML scene files -> :class:`~bayes_cad_ros.scene.scene.Scene` (the paper's specification language, 5.1).

See the README ("Scene files") for the format and a full reference of keys.  A scene is
untrusted input: it is read by :mod:`bayes_cad_ros.safe_input` (a regular file of at most
:data:`MAX_SCENE_BYTES`; plain YAML data: no aliases, duplicate keys or tags, nesting and
size bounded), expressions are parsed by a small affine-expression parser (never
``eval``), and any error stops loading with one message naming the file, the key path and
what was expected.  Each top-level section has its own parser
(:mod:`bayes_cad_ros.scene.sections`); this module reads the file, runs them in order and
checks that the static graph compiles and that the problem is one the solver can search
(:func:`check_search`).
"""

import math
import os

from ..core.expressions import Expr
from ..core.graph import GraphError, KinematicGraph
from ..safe_input import YamlLimits, parse_yaml, read_text
from .exprs import constant
from .scene import Scene
from .schema import Node, ParseContext, SceneError
from .sections import SECTIONS

MAX_SCENE_BYTES = 16 * 2 ** 20       # a scene may carry a robot_description inline
SCENE_YAML = YamlLimits(max_depth=64, max_nodes=200_000)
MAX_SEARCH_BITS = 52                 # the GA codes each unknown on at most this many bits


def load_scene(path: str | None = None, text: str | None = None, label: str | None = None) -> Scene:
    """Load a scene from a file or from YAML text.

    Parameters
    ----------
    path : str, optional
        The scene file; relative paths inside it (URDF files) are resolved against its directory.
    text : str, optional
        YAML text instead of a file (relative paths then resolve against the working directory).
    label : str, optional
        The name errors give the document (default ``path`` or ``<scene>``).

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        Naming the file, the key path and what was expected.
    """
    return build_scene(*read_scene_document(path, text, label, "load_scene"))


def read_scene_document(path: str | None, text: str | None, label: str | None, caller: str) -> tuple[Node, str]:
    """Read (bounded) and parse a scene document: its root node and the directory relative paths resolve against.

    ``caller`` names the loader in the error when neither ``path`` nor ``text`` is given;
    every other error is a :class:`SceneError` naming the file.
    """
    file = label or path or "<scene>"
    if text is None:
        if path is None:
            raise SceneError(f"{caller}: give a path or the YAML text")
        text = read_text(path, MAX_SCENE_BYTES, SceneError, label=file)
    elif len(text) > MAX_SCENE_BYTES:
        raise SceneError(f"{file}: too large ({len(text)} characters; the limit is {MAX_SCENE_BYTES} bytes)")
    data = parse_yaml(text, file, SceneError, SCENE_YAML)
    base_dir = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
    return Node(data, file), base_dir


def _ahead(root: Node) -> set[str]:
    """Frames declared anywhere in the document: entity names and link children."""
    doc = root.value
    entities = doc.get("entities")
    out = set(entities) if isinstance(entities, dict) else set()
    links = doc.get("links")
    for v in links.values() if isinstance(links, dict) else ():
        if isinstance(v, dict) and isinstance(v.get("child"), str):
            out.add(v["child"])
    return out


def build_scene(root: Node, base_dir: str) -> Scene:
    """Run every section's parser on a document and check that its static graph compiles.

    Parameters
    ----------
    root : Node
        The whole document.
    base_dir : str
        Directory for relative paths inside the scene.

    Returns
    -------
    Scene
    """
    root.mapping(allowed={s.key for s in SECTIONS}, required=[s.key for s in SECTIONS if s.required])
    ctx = ParseContext(root.file, base_dir, ahead=_ahead(root))
    for s in SECTIONS:
        ctx.specs[s.key] = s.parse(root.get(s.key, {}), ctx)
    scene = Scene(root.file, **{s.field: ctx.specs[s.key] for s in SECTIONS})
    try:
        scene.check()
    except GraphError as exc:
        # name the link the engine's message names, so the user sees where to look
        msg = str(exc)
        path = next((lk.path for lk in scene.links if f"'{lk.name}'" in msg), "links")
        raise SceneError(f"{root.file}: {path}: {msg}") from None
    check_search(scene)
    return scene


def _interval(expr: Expr, box: dict[str, tuple[float, float]]) -> tuple[float, float] | None:
    """Range of an affine expression over the unknowns' boxes (None if it uses another variable)."""
    lo = hi = constant(expr)
    for name, c in expr.coefs.items():
        if name not in box:
            return None
        a, b = c * box[name][0], c * box[name][1]
        lo, hi = lo + min(a, b), hi + max(a, b)
    return lo, hi


def check_search(scene: Scene) -> None:
    """Refuse a problem the solver cannot search, before it starts.

    Each unknown's search box must be codable (at most :data:`MAX_SEARCH_BITS` bits at its
    resolution), and no inequality may be unsatisfiable over the boxes (its expression's
    range misses ``[low, high]``): the GA would otherwise redraw zero-probability
    individuals until its temperature limit.

    Raises
    ------
    SceneError
        Naming the unknown's or the constraint's key path.
    """
    graph: KinematicGraph = scene.graph()
    paths = {u.name: u.path for u in scene.all_unknowns}
    box = {}
    for name, v in graph.variables.items():
        if v.kind != "X":
            continue
        assert v.bounds is not None and v.resolution is not None      # set for every unknown (X)
        lo, hi = v.bounds
        box[name] = (lo, hi)
        if math.log2((hi - lo) / v.resolution + 1.0) > MAX_SEARCH_BITS:
            raise SceneError(f"{scene.file}: {paths.get(name, name)}: expected a search box of at most 2^52 steps of "
                             f"its resolution, got [{lo:g}, {hi:g}] at {v.resolution:g} (give bounds or a coarser "
                             "resolution)")
    for c in scene.all_constraints:
        rng = _interval(Expr.of(c.expr), box)
        if rng is not None and (rng[1] < c.low or rng[0] > c.high):
            raise SceneError(f"{scene.file}: {c.path or 'constraints'}: expected a constraint some point of the "
                             f"unknowns' search boxes satisfies, got {c.name!r} whose expression ranges over "
                             f"[{rng[0]:g}, {rng[1]:g}], outside [{c.low:g}, {c.high:g}]")
