"""Robot self-calibration from touch-probe contacts on datum artefacts (issue 11).

The arm's own kinematic parameters are the unknowns: the RX90 of the paper with standard
DH ``theta_i = q_i + offset_i + zero_i``, unknowns ``zero_j1 .. zero_j6`` (N(0, 0.01 rad)),
the probe tip in the flange frame ``tool_tx, tool_ty, tool_tz`` (N((0, 0, 0.10), 1 mm)),
and the DH ``a`` of joint 2 and ``d`` of joint 4, ``a2`` and ``d4`` (N(0.45, 0.5 mm)).
The arm is touched on datum artefacts whose geometry is known only to a tolerance: four
spheres of radius 12.5 mm whose centres are *free* variables N(nominal, 0.05 mm per
axis), integrated over rather than fixed.  Each contact (a ``sensor_msgs/JointState``,
``header.frame_id`` = the artefact) adds the arm's chain at its readings and the
relation of its artefact: point-on-sphere (radial distance law), point-on-face (distance
along the normal, a plane such as a table) or point-on-cylinder (radial distance).  The
same functions place artefacts with *unknown* geometry, which calibrates a part (a
sphere's centre, a cylinder's axis and radius) from touches.

Beside the solve this module gives the identifiability report at the MAP
(:mod:`~bayes_cad_ros.core.identifiability`), the predicted 95 % tip error over a grid of
the working volume from the posterior samples, and the plain least-squares fit from the
nominal model that the bench shows beside the Bayesian answer.
"""

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Optional, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike

from ..core.distributions import Distribution, Gaussian
from ..core.expressions import Expr
from ..core.geometry import Cylinder, Entity, Face, Sphere, Vertex
from ..core.graph import KinematicGraph, Link
from ..core.result import SolveResult
from ..core.poses import PARAMS
from ..core.robots import RX90_DH, SerialChain
from ..core.solver import SolverOptions, solve
from .contacts import Contact
from .touch import TOUCH_LAWS, contact_laws, touch_law_name  # noqa: F401  (TOUCH_LAWS, touch_law_name: re-exported)

ZERO_NAMES = tuple(f"zero_j{i}" for i in range(1, 7))
TOOL_NAMES = ("tool_tx", "tool_ty", "tool_tz")
NAMES = ZERO_NAMES + TOOL_NAMES + ("a2", "d4")
ZERO_SIGMA = 0.01
TOOL_MEAN = (0.0, 0.0, 0.10)
TOOL_SIGMA = 0.001
LENGTH_MEAN = 0.45
LENGTH_SIGMA = 0.0005
PRIORS = {**{n: Gaussian(0.0, ZERO_SIGMA) for n in ZERO_NAMES},
          **{n: Gaussian(m, TOOL_SIGMA) for n, m in zip(TOOL_NAMES, TOOL_MEAN)},
          "a2": Gaussian(LENGTH_MEAN, LENGTH_SIGMA), "d4": Gaussian(LENGTH_MEAN, LENGTH_SIGMA)}
UNITS = {n: ("rad" if n in ZERO_NAMES else "m") for n in NAMES}
SPHERES = {"sphere_a": (0.60, 0.30, 0.15), "sphere_b": (0.70, -0.35, 0.25),
           "sphere_c": (0.45, 0.05, 0.55), "sphere_d": (0.40, -0.15, 0.05)}
SPHERE_RADIUS = 0.0125
CENTRE_SIGMA = 5e-5
CONTACT_SIGMA = 5e-5
VOLUME = ((0.40, 0.75), (-0.40, 0.35), (0.10, 0.55))
LIMIT = math.radians(170.0)
# the keys a self-calibration adds to the result document
REPORT_KEYS = ("identifiability", "tcp_error_map")

Value = Union[float, str, Expr]


def calibration_arm(name: str = "arm", zero_names: Sequence[Optional[str]] = ZERO_NAMES, a2: Value = "a2",
                    d4: Value = "d4", tool: Sequence[Value] = TOOL_NAMES + (0.0, 0.0, 0.0)) -> SerialChain:
    """Return the RX90 whose joint zeros, a2, d4 and probe tip are expressions of unknowns.

    Pass numbers instead of names to fix a parameter (e.g. ``a2=0.45``).
    """
    rows = []
    for i, (d, a, alpha, off) in enumerate(RX90_DH):
        zero = zero_names[i]
        offset = Expr.of(off) + (Expr.of(zero) if zero is not None else 0.0)
        rows.append(dict(name=f"j{i + 1}", d=d4 if i == 3 else d, a=a2 if i == 1 else a, alpha=alpha, offset=offset,
                         limits=(-LIMIT, LIMIT)))
    return SerialChain.from_dh(name, rows, tool=tool)


def nominal_values(names: Sequence[str] = NAMES) -> dict[str, float]:
    """Prior means of the unknowns (the nominal model)."""
    return {n: float(PRIORS[n].moments()[0]) for n in names}


def declare_unknowns(graph: KinematicGraph, priors: Optional[Mapping[str, Distribution]] = None,
                     names: Sequence[str] = NAMES) -> None:
    """Declare the calibration unknowns with their priors (GA box: +-6 sigma)."""
    priors = dict(PRIORS, **(priors or {}))
    for n in names:
        graph.add_unknown(n, priors[n], unit=UNITS.get(n, "m"))


# ---------------------------------------------------------------------- artefacts
def add_sphere(graph: KinematicGraph, name: str, centre: Sequence[Value], radius: Value,
               parent: Optional[str] = None) -> Sphere:
    """Place a sphere entity at ``centre`` (3 numbers or expressions) in ``parent`` (default root)."""
    sphere = Sphere(name, radius)
    graph.attach(parent or graph.root, sphere, Link(f"{name}/place", pose=dict(zip(("tx", "ty", "tz"), centre))))
    return sphere


def datum_sphere(graph: KinematicGraph, name: str, nominal: Sequence[float], radius: float = SPHERE_RADIUS,
                 sigma: float = CENTRE_SIGMA) -> Sphere:
    """Return a datum sphere whose true centre is free: N(nominal, sigma) per axis, integrated."""
    centre = [graph.add_free(f"{name}_{a}", Gaussian(float(c), sigma), unit="m") for a, c in zip("xyz", nominal)]
    return add_sphere(graph, name, centre, radius)


def add_plane(graph: KinematicGraph, name: str, pose: Union[Mapping[str, Value], Sequence[Value]],
              half_sizes: Tuple[Value, Value] = (1.0, 1.0), parent: Optional[str] = None) -> Face:
    """Place a rectangular face (a table, a fixture face): frame z = outward normal.

    ``pose``: 6 entries or a mapping of PARAMS (numbers or expressions, e.g. a free
    variable ``table_z`` for a table height known to a tolerance).
    """
    face = Face.rectangle(name, *half_sizes)
    pose = dict(pose) if isinstance(pose, dict) else dict(zip(PARAMS, pose))
    graph.attach(parent or graph.root, face, Link(f"{name}/place", pose=pose))
    return face


def add_cylinder(graph: KinematicGraph, name: str, pose: Union[Mapping[str, Value], Sequence[Value]], radius: Value,
                 length: Value, parent: Optional[str] = None) -> Cylinder:
    """Place a cylinder (axis = frame z, centred); pose entries may be expressions."""
    cyl = Cylinder(name, radius, length)
    pose = dict(pose) if isinstance(pose, dict) else dict(zip(PARAMS, pose))
    graph.attach(parent or graph.root, cyl, Link(f"{name}/place", pose=pose))
    return cyl


def add_contact(graph: KinematicGraph, arm: SerialChain, artefacts: Mapping[str, Entity], contact: Contact, index: int,
                laws: Optional[Mapping[str, Distribution]] = None, base_frame: str = "arm/base", prefix: str = "c",
                zero_vars: Optional[Sequence[str]] = None) -> None:
    """One contact: the arm chain at its readings and the artefact's relation to the tip.

    ``artefacts``: name -> entity; ``laws``: name -> law of the touch (default
    N(0, 0.05 mm)); ``zero_vars``: the arm's joint-zero free variables (None: its zeros
    are not variables, e.g. unknowns inside the offsets).  Part calibration (a scene's
    :class:`~bayes_cad_ros.scene.scene.GraphBuilder`) and self-calibration both add their
    contacts here.  Raises KeyError naming an unknown artefact.
    """
    if contact.face not in artefacts:
        raise KeyError(f"contact {index}: unknown artefact {contact.face!r}; expected one of {sorted(artefacts)}")
    art = artefacts[contact.face]
    law = (laws or {}).get(contact.face, Gaussian(0.0, CONTACT_SIGMA))
    tip = Vertex(f"{prefix}{index}/tip")
    arm.add_to_graph(graph, f"{prefix}{index}", list(contact.reading(arm.joint_names)), base_frame=base_frame,
                     zero_vars=zero_vars, tool_frame=tip.frame)
    graph.add_frame(tip.frame, tip)
    graph.attach(art, tip, Link(f"{prefix}{index}/contact", laws=contact_laws(art, law)))


def build_graph(contacts: Sequence[Contact], arm: Optional[SerialChain] = None, spheres: Optional[dict] = None,
                priors: Optional[dict] = None, laws: Optional[dict] = None,
                extra_artefacts: Optional[Callable[[KinematicGraph], dict[str, Entity]]] = None) -> KinematicGraph:
    """Return the self-calibration graph for a list of :class:`~.contacts.Contact`.

    ``spheres``: name -> nominal centre (default the issue's four); ``extra_artefacts``:
    a callable ``f(graph) -> {name: entity}`` placing planes or cylinders.
    """
    arm = arm or calibration_arm()
    g = KinematicGraph("world")
    declare_unknowns(g, priors, names=[n for n in NAMES if n in arm.variables()])
    g.attach("world", "arm/base", Link("arm/base", pose=dict(zip(PARAMS, arm.base.tolist()))))
    artefacts: dict[str, Entity] = {n: datum_sphere(g, n, c) for n, c in (SPHERES if spheres is None else spheres).items()}
    if extra_artefacts is not None:
        artefacts.update(extra_artefacts(g))
    for k, c in enumerate(contacts):
        add_contact(g, arm, artefacts, c, k, laws)
    return g


def contacts_from_readings(readings: Sequence[Tuple[str, ArrayLike]],
                           joint_names: Sequence[str] = ("j1", "j2", "j3", "j4", "j5", "j6")) -> list[Contact]:
    """Return Contacts from (artefact name, joint readings) pairs, stamped 0, 1, 2, ..."""
    return [Contact(name, list(joint_names), np.asarray(q, dtype=float), float(k)) for k, (name, q) in
            enumerate(readings)]


# ---------------------------------------------------------------------- solve
SOLVER = {"ga": {"t_start": 10.0, "dT": 10.0}, "n_refine": 32, "refine_iterations": 25, "n_posterior": 16,
          "posterior_draws": 1000, "n_final": 256}


def default_options(seed: int = 0) -> SolverOptions:
    """Return the solver options of the self-calibration scene (``config/scenes/rx90_self_calibration.yaml``).

    Measured on simulated arms (``python -m bayes_cad_ros.benchmarks.selfcal``):

    * ``refine_iterations: 25`` (default 10): the GA ends in the right basin but far below
      its narrow peak (contact law 0.05 mm against 9 mm of prior tip spread); the
      refinement then climbs for 10-15 iterations (it stops early once converged).  With
      10, one of ten arms (with a finer GA coding) stopped short of the peak (log
      posterior 126 instead of 386, posterior ESS 2); with 25, none of 30 did.
    * ``posterior_draws: 1000`` with ``n_posterior: 16``: in 11 dimensions the inflated
      Student-t proposal keeps ~25 % of its draws (ESS ~260 instead of ~70 of 300); the
      integral over the sphere centres is nearly Gaussian, so 16 samples per draw suffice
      (Monte Carlo s.e. of the log posterior ~0.06).
    * ``n_refine: 32``, ``n_final: 256``: same answers as 128 and 1024, 4x cheaper.
    * ``ga.t_start: 10, ga.dT: 10``: the initial temperature is ~80; the default start
      (0, +0.5 per round) spent 85 rounds getting there.
    """
    return SolverOptions.from_dict(dict(SOLVER, seed=seed))


def add_reports(res: SolveResult, graph: KinematicGraph, arm: SerialChain, tcp_grid: Optional[Sequence[int]] = (4, 4, 3),
                volume: Sequence[Tuple[float, float]] = VOLUME, level: float = 0.95) -> SolveResult:
    """Add ``identifiability`` (and ``tcp_error_map`` unless ``tcp_grid`` is None) to a solved result, in place.

    The identifiability report is taken at the MAP with the posterior covariance; each
    weak direction's message goes to ``diagnostics.notes`` (its interval is then about
    its prior).  The TCP map is :func:`tcp_error_map` of ``arm`` over ``volume``.
    Returns ``res``.
    """
    from ..core.identifiability import identifiability      # lazy: loading a scene (`bayes-cad check`) needs no Model
    from ..core.model import Model
    report = identifiability(Model(graph), res.x, posterior_cov=res.cov)
    res["identifiability"] = report
    for w in report["weak_directions"]:
        res.diagnostics.setdefault("notes", []).append(w["message"])
    if tcp_grid:
        res["tcp_error_map"] = tcp_error_map(arm, res.names, res.x, res.samples, shape=tuple(tcp_grid), volume=volume,
                                             level=level)
    return res


def solve_self_calibration(contacts: Sequence[Contact], options: Optional[SolverOptions] = None,
                           arm: Optional[SerialChain] = None, tcp_grid: Optional[Sequence[int]] = (4, 4, 3),
                           callback: Optional[Callable[[Any], None]] = None,
                           **graph_kw: Any) -> Tuple[SolveResult, KinematicGraph]:
    """Solve; the result also carries ``identifiability`` and ``tcp_error_map``.

    Returns ``(result, graph)``.  Unobservable directions are named in
    ``diagnostics.notes``; their intervals are then their priors.
    """
    arm = arm or calibration_arm()
    graph = build_graph(contacts, arm=arm, **graph_kw)
    res = solve(graph, options or default_options(), callback=callback, problem="rx90_self_calibration")
    return add_reports(res, graph, arm, tcp_grid), graph


def report_document(res: Mapping[str, Any]) -> dict[str, Any]:
    """Return the self-calibration keys of a result (those present) as strict JSON (non-finite numbers as null)."""
    return {key: _json_safe(res[key]) for key in REPORT_KEYS if key in res}


def result_document(res: SolveResult, samples: int = 100) -> dict[str, Any]:
    """Return the result JSON with the self-calibration keys at the top level (non-finite numbers as null)."""
    out: dict[str, Any] = res.as_dict(samples=samples)
    out.update(report_document(res))
    return out


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.bool_):
        return bool(v)
    return v


# ---------------------------------------------------------------------- predictions
def values_of(names: Sequence[str], x: ArrayLike) -> dict[str, Any]:
    """Return {name: value} (x (d,)) or {name: column} (x (S, d)) for chain evaluation."""
    x = np.asarray(x, dtype=float)
    return {n: x[..., j] for j, n in enumerate(names)}


def predict_tips(arm: SerialChain, names: Sequence[str], x: ArrayLike, q: ArrayLike) -> np.ndarray:
    """Tip positions (..., 3) of the model at unknowns x for readings q (broadcasting)."""
    return arm.fk(q, values=values_of(names, x))[..., :3, 3]


def tool_ik(arm: SerialChain, values: Mapping[str, Any], target: np.ndarray, axis: np.ndarray,
            q0: Optional[np.ndarray] = None) -> Tuple[np.ndarray, float]:
    """Return joint readings putting the tip at ``target`` with the tool z axis along ``axis`` (least squares).

    The spin about the tool axis is free: a small pull towards ``q0`` (elbow up, wrist
    not flipped) picks the solution.  Returns ``(q, tip position error in m)``.
    """
    yaw = math.atan2(target[1], target[0])
    q0 = np.array([yaw, 0.5, 1.5, 0.0, 1.1, 0.0]) if q0 is None else q0

    def res(q: np.ndarray) -> np.ndarray:
        T = arm.fk(q, values=values)
        return np.concatenate([T[:3, 3] - target, 0.1 * (T[:3, 2] - axis), 1e-6 * (q - q0)])

    from scipy.optimize import least_squares     # lazy: `bayes-cad check` never needs it
    sol = least_squares(res, q0, xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=500)
    return sol.x, float(np.linalg.norm(sol.fun[:3]))


def reach_with_tool_down(arm: SerialChain, values: Mapping[str, Any], target: np.ndarray,
                         tilts: Sequence[float] = tuple(np.radians([0, 15, 30, 45, 60]))
                         ) -> Tuple[Optional[np.ndarray], Optional[float]]:
    """Return readings at ``target`` with the tool straight down, or tilted outwards (tip away from the base).

    The far top corners of the working volume are out of reach with a vertical tool (the
    wrist centre would be beyond a2 + d4 from the shoulder); tilting the tool moves the
    wrist back.  Returns ``(q, tilt in rad)`` or ``(q, None)`` when no tilt reaches.
    """
    out = np.array([target[0], target[1], 0.0])
    out = out / max(np.linalg.norm(out), 1e-12)
    q = None
    for tilt in tilts:
        axis = np.array([0.0, 0.0, -math.cos(tilt)]) + math.sin(tilt) * out
        q, err = tool_ik(arm, values, target, axis)
        if err < 1e-9 and np.all(np.abs(q) <= LIMIT):
            return q, float(tilt)
    return q, None


def tcp_error_map(arm: SerialChain, names: Sequence[str], x_map: ArrayLike, samples: ArrayLike,
                  shape: Sequence[int] = (4, 4, 3), volume: Sequence[Tuple[float, float]] = VOLUME,
                  level: float = 0.95) -> dict[str, Any]:
    """Predicted ``level`` tip position error over a grid of the working volume.

    At each grid point the joint readings of the MAP model with the tool straight down
    (tilted outwards up to 60 deg where that is out of reach) are found; the tip predicted
    by each posterior sample of the unknowns is compared with the MAP's prediction, and
    the ``level`` quantile of the distance is reported (m; null where unreachable).
    """
    axes = [np.linspace(lo, hi, k) for (lo, hi), k in zip(volume, shape)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = values_of(names, x_map)
    found = [reach_with_tool_down(arm, values, p) for p in grid]
    qs = np.array([q for q, _ in found])
    ok = np.array([t is not None for _, t in found])
    S = np.asarray(samples, dtype=float)
    tips = predict_tips(arm, names, S[:, None, :], qs[None])                       # (S, G, 3)
    ref = predict_tips(arm, names, np.asarray(x_map)[None], qs)                      # (G, 3)
    err = np.quantile(np.linalg.norm(tips - ref[None], axis=-1), level, axis=0)
    err = np.where(ok, err, np.nan)
    return {"level": level, "volume": [list(v) for v in volume], "shape": list(shape),
            "points": grid.tolist(), "joints": qs.tolist(), "reachable": ok.tolist(),
            "tool_tilt_rad": [t for _, t in found],
            "error_m": [None if not np.isfinite(e) else float(e) for e in err],
            "max_m": float(np.nanmax(err)) if np.any(ok) else None,
            "median_m": float(np.nanmedian(err)) if np.any(ok) else None, "samples": int(len(S))}


# ---------------------------------------------------------------------- baseline
def least_squares_fit(contacts: Sequence[Contact], arm: Optional[SerialChain] = None, spheres: Optional[dict] = None,
                      x0: Optional[ArrayLike] = None, names: Sequence[str] = NAMES) -> Tuple[np.ndarray, np.ndarray, float]:
    """Plain least squares from the nominal model: radial residuals to the nominal spheres.

    No priors, sphere centres fixed at their nominal values (scipy ``least_squares``,
    trust-region reflective).  Returns ``(x, std, cost)`` with ``s^2 (J^T J)^+`` errors.
    """
    arm = arm or calibration_arm()
    spheres = SPHERES if spheres is None else spheres
    q = np.array([c.reading(arm.joint_names) for c in contacts])
    centres = np.array([spheres[c.face] for c in contacts])
    x0 = np.array([nominal_values(names)[n] for n in names]) if x0 is None else np.asarray(x0, dtype=float)
    scale = np.array([ZERO_SIGMA if UNITS[n] == "rad" else TOOL_SIGMA for n in names])

    def res(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(predict_tips(arm, names, x, q) - centres, axis=-1) - SPHERE_RADIUS

    from scipy.optimize import least_squares     # lazy: `bayes-cad check` never needs it
    sol = least_squares(res, x0, x_scale=scale)
    dof = max(len(contacts) - len(names), 1)
    s2 = float(sol.fun @ sol.fun) / dof
    cov = s2 * np.linalg.pinv(sol.jac.T @ sol.jac)
    return sol.x, np.sqrt(np.maximum(np.diag(cov), 0.0)), float(sol.cost)
