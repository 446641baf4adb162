"""``bayes-cad render``: pictures of a solution with its uncertainty clouds (headless matplotlib).

For a calibration: the box at the estimate, outlines of the box at posterior samples, and
the contact points.  For IK: the arms at the solution and outlines of the held parts (and
thin copies of the arms) at poses drawn from the arms' joint-zero uncertainty; a scene
with no entity, a pose goal, draws its arms alone.  ``--compare`` draws two solutions side
by side on the same axes, as the paper compares solutions (5.2.2).  A self-calibration
result also gets a panel of its predicted TCP error map (:func:`draw_tcp_map`): the grid
over the working volume, each point coloured by the predicted tip error.
"""

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .api import ghost_kind, scene_geometry
from .core.graph import KinematicGraph
from .errors import BayesCadError
from .problems.contacts import Contact
from .problems.display import SceneGeometry, bounds
from .scene.scene import Scene
from .safe_input import read_text
from .scene.schema import SceneError

MAX_RESULT_BYTES = 256 * 2 ** 20


class ResultFileError(BayesCadError, ValueError):
    """A result document that cannot be drawn (not JSON, not a result, another scene's)."""


def result_x(doc: dict[str, Any], names: Sequence[str]) -> np.ndarray:
    """Return the unknowns in model order from a result JSON document."""
    by = {p["name"]: p["map"] for p in doc["parameters"]}
    missing = [n for n in names if n not in by]
    if missing:
        raise ResultFileError(f"result has no values for unknowns {missing}: not a result of this scene")
    return np.array([by[n] for n in names])


def _draw(ax: Any, geo: SceneGeometry, x: np.ndarray, samples: np.ndarray, contacts: Sequence[Contact], title: str,
          n_ghosts: int, kind: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
    solid = geo.primitives(x, contacts=contacts)
    ghosts = geo.ghosts(x, samples, rng, n_ghosts, kind)
    polys = [p["points"] for p in solid if p["kind"] == "polygon"]
    if polys:
        ax.add_collection3d(Poly3DCollection(polys, facecolor=(0.25, 0.55, 0.85, 0.55), edgecolor="k", linewidths=0.6))
    segs = []
    for g in ghosts:
        for p in g:
            P = np.asarray(p.get("points", np.zeros((0, 3))))
            if p["kind"] == "polygon":
                segs += [np.stack([P[i], P[(i + 1) % len(P)]]) for i in range(len(P))]
            elif p["kind"] == "chain":
                segs += [P[i:i + 2] for i in range(len(P) - 1)]
    if segs:
        ax.add_collection3d(Line3DCollection(segs, colors=[(0.95, 0.45, 0.1, 0.25)], linewidths=0.6))
    for p in solid:
        P = np.asarray(p.get("points", np.zeros((0, 3))))
        if p["kind"] == "points" and len(P):
            ax.scatter(P[:, 0], P[:, 1], P[:, 2], color="red", s=12, depthshade=False)
        elif p["kind"] == "chain":
            ax.plot(P[:, 0], P[:, 1], P[:, 2], "-o", color="0.25", lw=3, ms=3)
        elif p["kind"] == "sphere":
            ax.scatter(*p["center"], color="green", s=40)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    return solid + [q for g in ghosts for q in g]


def render(scene: Scene, graph: KinematicGraph, docs: Sequence[dict[str, Any]], out: str, n_ghosts: int = 30,
           contacts: Sequence[Contact] = (), size: tuple[float, float] = (8.0, 6.0), dpi: int = 100,
           seed: int = 0) -> str:
    """Draw one or two result documents side by side, on one scale, into a PNG.

    Parameters
    ----------
    scene : Scene
    graph : KinematicGraph
        The scene's graph (with its contacts for a calibration).
    docs : sequence of dict
        Result documents (``SceneResult.as_dict()`` or the node's ``~/result``).
    out : str
        The PNG file.
    n_ghosts : int
        Uncertainty samples drawn per panel (posterior samples, or the arms' errors for IK).
    contacts : sequence of Contact
        Drawn as points.
    size : (float, float)
        Inches per panel.
    dpi : int
    seed : int
        Of the ghosts drawn from the free variables.

    Returns
    -------
    str
        ``out``.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    geo = scene_geometry(scene, graph)
    if geo.model is None:
        raise SceneError(f"{scene.file}: nothing to draw: the scene has no faces, spheres, cylinders or arms with "
                         "unknown joints")
    kind = ghost_kind(scene)
    maps = [doc for doc in docs if doc.get("tcp_error_map")]
    fig = plt.figure(figsize=(size[0] * (len(docs) + len(maps)), size[1]), dpi=dpi)
    axes, drawn = [], []
    for i, doc in enumerate(docs):
        ax = fig.add_subplot(1, len(docs) + len(maps), i + 1, projection="3d")
        x = result_x(doc, geo.model.x_names)
        samples = np.asarray(doc.get("samples") or np.zeros((0, len(x))))
        title = f"{doc.get('problem', scene.name)}  log p = {doc.get('log_posterior') or float('nan'):.2f}"
        if "precision" in doc and "tz" in doc["precision"]:
            title += f"\n predicted tz std {doc['precision']['tz']['std'] * 1e3:.2f} mm"
        drawn.append(_draw(ax, geo, x, samples, contacts, title, n_ghosts, kind, np.random.default_rng(seed)))
        axes.append(ax)
    _one_scale(axes, bounds([p for d in drawn for p in d]))
    fig.tight_layout()
    for j, doc in enumerate(maps):
        draw_tcp_map(fig, fig.add_subplot(1, len(docs) + len(maps), len(docs) + j + 1, projection="3d"),
                     doc["tcp_error_map"], title=f"{doc.get('problem', scene.name)}\n")
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def _one_scale(axes: Sequence[Any], b: np.ndarray) -> None:
    """Give every panel the same cubic limits around the bounds ``b`` (2, 3)."""
    c, half = b.mean(axis=0), max(float(np.max(b[1] - b[0])) / 2.0, 0.05) * 1.1
    for ax in axes:
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
        ax.set_box_aspect((1, 1, 1))


def draw_tcp_map(fig: Any, ax: Any, tcp: dict[str, Any], title: str = "") -> int:
    """Draw a predicted TCP error map (a result's ``tcp_error_map``) on a 3D axis.

    Parameters
    ----------
    fig : matplotlib Figure
        For the colour bar.
    ax : matplotlib 3D Axes
    tcp : dict
        ``points`` (G, 3), ``error_m`` (G, null where unreachable), ``level``, ``reachable``.
    title : str
        Prefix of the panel's title.

    Returns
    -------
    int
        The number of reachable points drawn (unreachable ones are grey crosses).
    """
    P = np.asarray(tcp["points"], dtype=float).reshape(-1, 3)
    err = np.array([np.nan if e is None else 1e3 * float(e) for e in tcp["error_m"]])
    ok = np.isfinite(err)
    if np.any(ok):
        sc = ax.scatter(P[ok, 0], P[ok, 1], P[ok, 2], c=err[ok], cmap="viridis", s=60, depthshade=False,
                        vmin=0.0, vmax=float(np.max(err[ok])))
        fig.colorbar(sc, ax=ax, shrink=0.6, pad=0.1, label=f"predicted {100 * tcp['level']:.0f} % tip error (mm)")
    if np.any(~ok):
        ax.scatter(P[~ok, 0], P[~ok, 1], P[~ok, 2], color="0.6", marker="x", s=40, depthshade=False)
    worst = f", max {np.max(err[ok]):.3f} mm" if np.any(ok) else ""
    ax.set_title(f"{title}TCP error map, {int(ok.sum())}/{len(P)} points reachable{worst}", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    return int(ok.sum())


def load_result(path: str) -> dict[str, Any]:
    """Return a result JSON document (ResultFileError if it is not one)."""
    text = read_text(path, MAX_RESULT_BYTES, ResultFileError)       # a regular file: never blocks on a FIFO
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ResultFileError(f"{path}: not JSON ({exc})") from None
    except RecursionError:
        raise ResultFileError(f"{path}: not a result (JSON nested too deeply)") from None
    if isinstance(doc, dict) and is_design_result(doc):        # bayes-cad design --json
        check_design_result(doc, path)
        return doc
    if not isinstance(doc, dict) or "parameters" not in doc:
        raise ResultFileError(f"{path}: not a bayes-cad result (no 'parameters')")
    _check_result(doc, path)
    return doc


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= 1e6


def _parameters_ok(v: object, doc: dict[str, Any]) -> bool:
    return isinstance(v, list) and all(isinstance(p, dict) and isinstance(p.get("name"), str) and _finite(p.get("map"))
                                       for p in v)


def _samples_ok(v: object, doc: dict[str, Any]) -> bool:
    n = len(doc["parameters"])
    return v is None or isinstance(v, list) and all(isinstance(r, list) and len(r) == n and all(map(_finite, r))
                                                    for r in v)


def _precision_ok(v: object, doc: dict[str, Any]) -> bool:
    return v is None or isinstance(v, dict) and all(isinstance(p, dict) and _finite(p.get("std")) for p in v.values())


# the fields a picture uses: (key, check, what it must be)
RESULT_FIELDS: tuple[tuple[str, Any, str], ...] = (
    ("parameters", _parameters_ok, "a list of {name: string, map: finite number}"),
    ("samples", _samples_ok, "rows of one finite number per parameter"),
    ("log_posterior", lambda v, d: v is None or isinstance(v, (int, float)) and not isinstance(v, bool),
     "a number or null"),
    ("precision", _precision_ok, "{parameter: {mean, std}}"),
    ("problem", lambda v, d: v is None or isinstance(v, str), "a string"))


def _check_result(doc: dict[str, Any], path: str) -> None:
    """Check the parts of a result document that are drawn (parameters, samples, title values)."""
    for key, ok, what in RESULT_FIELDS:
        if not ok(doc.get(key), doc):
            raise ResultFileError(f"{path}: {key}: expected {what}")


# ---------------------------------------------------------------------- workcell design (issue 12)
DESIGN_MARKERS = (("chosen", "*", "red"), ("manipulability", "s", "white"), ("person", "^", "orange"))


def is_design_result(doc: dict[str, Any]) -> bool:
    """Tell whether a document is a design result (``bayes-cad design --json``)."""
    return isinstance(doc, dict) and "heat_map" in doc and "chosen" in doc


def draw_heat_map(doc: dict[str, Any], out: str, dpi: int = 100) -> str:
    """Draw a design's heat map (worst-target 95 % error over base_x x base_y) into a PNG.

    Parameters
    ----------
    doc : dict
        A design result document (``DesignResult.as_dict()``).
    out : str
        The PNG file.
    dpi : int

    Returns
    -------
    str
        ``out``.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    heat = _design_field(doc, "heat_map", dict)
    xs, ys = (np.asarray(heat[k], dtype=float) for k in ("base_x", "base_y"))
    W = np.array([[np.nan if v is None else 1e3 * float(v) for v in row] for row in heat["worst_error_95"]])
    if W.shape != (len(xs), len(ys)) or len(xs) < 2 or len(ys) < 2:
        raise ResultFileError("heat_map: expected worst_error_95 of len(base_x) x len(base_y) cells")
    fig, ax = plt.subplots(figsize=(7.0, 6.0), dpi=dpi)
    dx, dy = (xs[1] - xs[0]) / 2, (ys[1] - ys[0]) / 2
    im = ax.imshow(np.ma.masked_invalid(W.T), origin="lower", cmap="viridis_r", aspect="auto",
                   extent=(xs[0] - dx, xs[-1] + dx, ys[0] - dy, ys[-1] + dy))
    fig.colorbar(im, ax=ax, label="worst-target 95 % tool position error (mm)")
    for name, marker, colour in DESIGN_MARKERS:
        s = doc.get(name) or {}
        if s.get("feasible"):
            p = s["placement"]
            ax.plot(p["base_x"], p["base_y"], marker, color=colour, mec="k", ms=12,
                    label=f"{name}: {1e3 * s['worst']['error_95_m']:.2f} mm")
    if "best_cell_error" in heat:
        i, j = heat["best_cell_error"]
        ax.plot(xs[i], ys[j], "o", mfc="none", mec="red", ms=18, label="best cell")
    ax.set_xlabel("base_x (m)")
    ax.set_ylabel("base_y (m)")
    ax.set_title(f"{doc.get('problem', 'design')}: yaw and arm set optimised per cell; grey: unreachable", fontsize=9)
    ax.set_facecolor("0.8")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def _design_field(doc: dict[str, Any], key: str, kind: type) -> Any:
    v = doc.get(key)
    if not isinstance(v, kind):
        raise ResultFileError(f"{key}: expected {'a mapping' if kind is dict else kind.__name__} in a design result")
    return v


def _finite_map(v: object, n: int | None = None) -> bool:
    return isinstance(v, dict) and (n is None or len(v) == n) and all(_finite(x) for x in v.values())


def check_design_result(doc: dict[str, Any], path: str = "result") -> None:
    """Check the parts of a design document that are drawn (placements, joints, errors); ResultFileError if not."""
    for name, _, _ in DESIGN_MARKERS:
        s = doc.get(name)
        if not isinstance(s, dict) or not isinstance(s.get("feasible"), bool):
            raise ResultFileError(f"{path}: {name}: expected a judged placement {{feasible, ...}}")
        if not s["feasible"]:
            continue
        if not _finite_map(s.get("placement"), 3) or set(s["placement"]) != {"base_x", "base_y", "base_yaw"}:
            raise ResultFileError(f"{path}: {name}.placement: expected {{base_x, base_y, base_yaw}} finite numbers")
        joints = s.get("joints")
        if not isinstance(joints, dict) or not joints or not all(_finite_map(q) for q in joints.values()):
            raise ResultFileError(f"{path}: {name}.joints: expected {{target: {{joint: finite number}}}}")
        if not isinstance(s.get("worst"), dict) or not _finite(s["worst"].get("error_95_m")):
            raise ResultFileError(f"{path}: {name}.worst.error_95_m: expected a finite number")


def render_design(scene: Any, doc: dict[str, Any], out: str, compare: str | None = "manipulability",
                  n_ghosts: int = 30, seed: int = 0, magnify: float = 5.0, size: tuple[float, float] = (7.0, 6.0),
                  dpi: int = 100) -> str:
    """Draw the cell at a design's chosen placement, beside a comparison placement, into a PNG.

    Each panel: the arm reaching every target (the first solid, the others thin), the hub
    and the targets, and ``n_ghosts`` tool frames per target (a short segment along the
    tool axis) at joint-zero draws of the robot's own uncertainty, on one scale.

    Parameters
    ----------
    scene : DesignScene
        The design scene of the document (:func:`~bayes_cad_ros.api.load_design`).
    doc : dict
        Its design result (``bayes-cad design --json``).
    out : str
        The PNG file.
    compare : str or None
        ``'manipulability'``, ``'person'`` or None (the chosen placement alone).
    n_ghosts : int
        Joint-zero draws per target.
    seed : int
        Of the draws (the same draws in every panel).
    magnify : float
        The ghosts' deviations from the nominal tool frame are drawn this many times larger
        (a 10 mm error is invisible at the scale of the cell); the title says so.

    Returns
    -------
    str
        ``out``.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    if doc.get("problem") not in (None, scene.name):
        raise ResultFileError(f"the result is of problem {doc.get('problem')!r}, not of this scene ({scene.name!r})")
    check_design_result(doc)
    names = ["chosen"] + ([compare] if compare else [])
    fig = plt.figure(figsize=(size[0] * len(names), size[1]), dpi=dpi)
    axes, pts = [], []
    for i, name in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1, projection="3d")
        s = doc[name]
        if not s["feasible"]:
            ax.set_title(f"{name}: does not reach every target", fontsize=9)
            continue
        pts.append(_draw_cell(ax, scene.problem, s, n_ghosts, np.random.default_rng(seed), magnify))
        p, w = s["placement"], s["worst"]
        ax.set_title(f"{name}: base ({p['base_x']:.3f}, {p['base_y']:.3f}) m, yaw {p['base_yaw']:.2f} rad\n"
                     f"worst {w['target']} 95 % error {1e3 * w['error_95_m']:.2f} mm "
                     f"(ghosts: tool at {n_ghosts} joint-zero draws, deviations x{magnify:g})", fontsize=9)
        axes.append(ax)
    if pts:
        P = np.concatenate(pts)
        _one_scale(axes, np.stack([P.min(axis=0), P.max(axis=0)]))
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def _draw_cell(ax: Any, problem: Any, s: dict[str, Any], n_ghosts: int, rng: np.random.Generator,
               magnify: float) -> np.ndarray:
    """Draw one judged placement; return the points drawn (N, 3) for the common scale."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection
    from .problems.placement import placement_matrix
    arm, p = problem.arm, s["placement"]
    base = placement_matrix(p["base_x"], p["base_y"], p["base_yaw"], problem.base_z)
    targets = dict(problem.targets)
    drawn = [base[:3, 3][None]]
    L = problem.model().sample_l(rng, n_ghosts)               # the robot's joint-zero law, as the evaluator's
    segs = []
    for k, (t, q) in enumerate(s["joints"].items()):
        if t not in targets:
            raise ResultFileError(f"joints: target {t!r} is not one of this scene's ({sorted(targets)})")
        q = np.array([q[j.name] for j in arm.joints]) if all(j.name in q for j in arm.joints) else None
        if q is None:
            raise ResultFileError(f"joints.{t}: expected the joints {[j.name for j in arm.joints]}")
        chain = np.stack([base[:3, 3]] + [(base @ arm.fk(q, upto=i))[:3, 3] for i in range(1, arm.n + 1)]
                         + [(base @ arm.fk(q))[:3, 3]])
        ax.plot(*chain.T, "-o", color="0.25", lw=3 if k == 0 else 0.8, ms=3 if k == 0 else 1, alpha=1 if k == 0 else 0.5)
        T0 = base @ arm.fk(q)
        G = base @ arm.fk(np.broadcast_to(q, (n_ghosts, arm.n)), delta=L[:, :arm.n])
        tip = T0[:3, 3] + magnify * (G[:, :3, 3] - T0[:3, 3])
        axis = T0[:3, 2] + magnify * (G[:, :3, 2] - T0[:3, 2])
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        segs += [np.stack([a, a - 0.05 * z]) for a, z in zip(tip, axis)]
        drawn += [chain, tip]
        ax.scatter(*targets[t][:3], color="red", s=14, depthshade=False)
    ax.add_collection3d(Line3DCollection(segs, colors=[(0.95, 0.45, 0.1, 0.5)], linewidths=0.8))
    hub = problem.hub
    if hub:
        c, n = np.asarray(hub["centre"]), np.asarray(hub["normal"], dtype=float)
        u = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        a = np.linspace(0, 2 * np.pi, 49)
        ring = c + hub.get("radius", 0.2) * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
        ax.plot(*ring.T, color=(0.25, 0.55, 0.85), lw=1.5)
        drawn.append(ring)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    return np.concatenate(drawn)
