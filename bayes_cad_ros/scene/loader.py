"""YAML scene files -> :class:`~bayes_cad_ros.scene.scene.Scene` (the paper's specification language, 5.1).

See the README ("Scene files") for the format and a full reference of keys.  A scene is
untrusted input: it is read with ``yaml.safe_load``, expressions are parsed by a small
affine-expression parser (never ``eval``), and any error stops loading with one message
naming the file, the key path and what was expected.  Each top-level section has its own
parser (:mod:`bayes_cad_ros.scene.sections`); this module reads the file, runs them in
order and checks that the static graph compiles.
"""

import os

import yaml

from ..core.graph import GraphError
from .scene import Scene
from .schema import Node, ParseContext, SceneError
from .sections import SECTIONS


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
    file = label or path or "<scene>"
    if text is None:
        if path is None:
            raise SceneError("load_scene: give a path or the YAML text")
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
    return build_scene(Node(data, file), base_dir)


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
    return scene
