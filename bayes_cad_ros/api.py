"""The library's entry points: one function per job, used by the CLI, the node's worker, the bench and the tests.

Today: :func:`solve_scene` (a calibration, self-calibration or IK scene, with its
contacts) returning a :class:`SceneResult`, :func:`load_contacts` (a YAML or MCAP contact
file), :func:`scene_geometry` (what the displays draw), and :func:`export_urdf` (the
calibrated URDF and ``calibration.yaml`` of a self-calibration; :func:`write_calibration`
is the node's never-raising form), :func:`design_scene` (workcell design: where to place a
robot so a task is done with the highest probability; :func:`load_design` reads its scene).
Later jobs (where to touch next) are sibling functions here, each taking a loaded scene and
returning a result object; the command line and the node only translate arguments and messages.
"""

import math
import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .core.expressions import Expr
from .core.genetic import Progress
from .core.graph import KinematicGraph
from .core.model import Model
from .core.result import SolveResult
from .core.solver import SolverOptions, solve
from .errors import BayesCadError
from .io.contacts import load_contacts  # noqa: F401  (the API's contact reader; the CLI imports it from there)
from .problems.contacts import Contact, Rejected, screen_contacts
from .problems.design import DesignOptions, DesignResult
from .problems.display import SceneGeometry
from .problems.estimates import frame_estimate, frame_poses_at
from .problems.ik import Arm, precision_report
from .problems.candidates import CandidateOptions
from .problems.self_calibration import VOLUME, add_reports, report_document
from .problems.suggest import SuggestResult, TcpErrorTarget, TouchProblem, TouchSetup, suggest
from .scene.design import DesignScene, load_design_scene
from .scene.scene import GraphBuilder, Scene
from .scene.specs import RobotSpec, SuggestSpec
from .scene.urdf_export import ExportError, export_calibration

MIN_ESS_AT_MAP = 2.0          # below: the MAP's value rests on one Monte Carlo draw
PRIOR_SPREAD = 0.98           # posterior std >= this x the prior's (within the search box): not determined
ON_BOUND = 1e-6               # a MAP within this fraction of its range from a bound is on it


@dataclass
class SceneResult:
    """A solved scene: the engine's result and what is reported from it.

    Attributes
    ----------
    result : SolveResult
        MAP, uncertainty, diagnostics (``scipy.optimize.OptimizeResult``-like).
    contacts : list of Contact
        The contacts solved on (validated, readings in the arm's joint order).
    skipped : list of (int, Rejected)
        Input index and reason of each contact skipped (duplicates, as the node skips them).
    estimates : list of dict
        One per ``problem.estimate`` frame: MAP pose and REP 103 covariance
        (:func:`~bayes_cad_ros.problems.estimates.frame_estimate`).
    frame_samples : dict of str to ndarray, shape (S, 4, 4)
        Poses of each estimated frame at the posterior samples of the unknowns.
    precision, extra : dict or None
        IK scenes: the predicted precision of the task and per-arm metrics
        (:func:`~bayes_cad_ros.problems.ik.precision_report`).  Self-calibration scenes carry
        ``identifiability`` and ``tcp_error_map`` in ``result`` (keys of the SolveResult).
    graph : KinematicGraph or None
        The graph solved (None once :meth:`detached`, e.g. sent between processes).
    """

    result: SolveResult
    contacts: list[Contact] = field(default_factory=list)
    skipped: list[tuple[int, Rejected]] = field(default_factory=list)
    estimates: list[dict[str, Any]] = field(default_factory=list)
    frame_samples: dict[str, np.ndarray] = field(default_factory=dict)
    precision: dict[str, dict[str, float]] | None = None
    extra: dict[str, Any] | None = None
    graph: KinematicGraph | None = None

    @property
    def x(self) -> np.ndarray:
        """The MAP of the unknowns, shape (dx,)."""
        return self.result.x

    def as_dict(self) -> dict[str, Any]:
        """Return the result JSON document (README, "Result JSON"): the same from the CLI and the node."""
        doc = self.result.as_dict()
        if self.estimates:
            doc["frames"] = self.estimates
        if self.precision is not None:
            doc["precision"], doc["extra"] = self.precision, self.extra
        doc.update(report_document(self.result))        # self-calibration: identifiability, tcp_error_map
        doc["contacts"] = len(self.contacts)
        return doc

    def detached(self) -> "SceneResult":
        """Return a copy without the graph (small and picklable: what the solver process sends back)."""
        return replace(self, graph=None)


def solve_scene(scene: Scene, contacts: Iterable[Contact] = (), options: SolverOptions | None = None,
                progress: Callable[[Progress], None] | None = None,
                should_stop: Callable[[], bool] | None = None) -> SceneResult:
    """Solve a scene on its contacts and post-process the result.

    Parameters
    ----------
    scene : Scene
        A loaded scene (:func:`~bayes_cad_ros.scene.loader.load_scene`).
    contacts : iterable of Contact
        The touch-probe contacts of a calibration scene; validated as the node validates
        them (duplicates skipped, any other bad contact an error).
    options : SolverOptions, optional
        Default: the scene's ``solver:`` block (with its seed).
    progress : callable, optional
        Called with a :class:`~bayes_cad_ros.core.genetic.Progress` after every step.
    should_stop : callable, optional
        Polled after every step; returning True cancels the solve.

    Returns
    -------
    SceneResult

    Raises
    ------
    ContactError
        A contact that does not fit the scene (:mod:`bayes_cad_ros.problems.contacts`).
    Cancelled
        ``should_stop()`` returned True (:mod:`bayes_cad_ros.core.solver`).
    """
    accepted, skipped = screen_contacts(contacts, scene.validator)
    builder = scene.builder()
    for c in accepted:
        builder.add_contact(c)
    graph = builder.graph
    res = solve(graph, options or scene.solver, callback=progress, should_stop=should_stop, problem=scene.name)
    out = SceneResult(res, accepted, skipped, graph=graph)
    if scene.problem.estimate:
        model = Model(graph, extra_frames=list(scene.problem.estimate))
        out.estimates = [frame_estimate(model, f, res.x, res.samples) for f in scene.problem.estimate]
        out.frame_samples = {f: frame_poses_at(model, f, res.samples) for f in scene.problem.estimate}
    if scene.problem.kind == "ik" and scene.problem.task is not None:
        out.precision, out.extra = precision_report(graph, res, scene.problem.task, arms(scene, builder))
    if scene.problem.kind == "self_calibration":
        self_calibration_reports(scene, out)
    review(out, scene, graph)
    return out


def review(out: SceneResult, scene: Scene, graph: KinematicGraph) -> None:
    """Say, in the result itself, when the answer cannot be trusted.

    ``success`` becomes False, with the reasons in ``message``, when the task is not met at
    the solution (IK: a constrained parameter more than
    :data:`~bayes_cad_ros.problems.ik.INFEASIBLE_MISS` scales of its law off, e.g. a goal
    out of reach) or when the Monte Carlo estimate at the MAP rests on a single draw (ESS
    below :data:`MIN_ESS_AT_MAP`: no draw of the free variables makes the laws hold
    together).  Warnings are added for a MAP outside its own 95 % interval and for a MAP on
    a joint limit, a constraint bound or the edge of its search box; a note names the
    unknowns whose posterior keeps the prior's spread (``diagnostics.prior_spread``), whose
    std and interval therefore describe the prior and not the answer.

    Parameters
    ----------
    out : SceneResult
        Modified in place (``out.result``'s ``success``, ``message`` and ``diagnostics``).
    scene : Scene
    graph : KinematicGraph
        The graph solved.
    """
    res = out.result
    diag = res.setdefault("diagnostics", {})
    warnings, notes = diag.setdefault("warnings", []), diag.setdefault("notes", [])
    reasons = [] if res.success else [str(res.message)]
    if out.extra and out.extra.get("infeasible"):
        reasons.append(str(out.extra["infeasible"]))
    ess = diag.get("ess_at_map")
    if res.success and ess is not None and ess < MIN_ESS_AT_MAP:
        reasons.append(f"Monte Carlo ESS at the MAP is {ess:.2f}: its probability rests on at most one draw of the "
                       "free variables, so the laws cannot all be met together (an infeasible problem or inconsistent "
                       "data)")
    warnings += boundary_warnings(scene, graph, res)
    diag["prior_spread"] = spread = prior_spread(graph, res)
    if spread:
        what = "any value within the limits does the task as well" if scene.problem.kind == "ik" else \
            "the data do not inform them"
        notes.append(f"{len(spread)} of {len(res.names)} unknowns keep their prior's spread ({', '.join(spread)}): "
                     f"{what}; their std and 95 % interval describe the prior, not the uncertainty of the MAP")
    if reasons:
        res.success, res.message = False, "; ".join(reasons)


def _bounds_of(scene: Scene, graph: KinematicGraph) -> dict[str, list[tuple[float, float, str]]]:
    """Per unknown: (low, high, what) of the single-variable constraints on it, then of its search box."""
    out: dict[str, list[tuple[float, float, str]]] = {}
    joint_limits = {c.name for r in scene.robots.values() for c in r.joint_limits}
    for c in scene.all_constraints:
        e = Expr.of(c.expr)
        coefs = e.coefs
        if len(coefs) == 1 and e.const == 0.0 and list(coefs.values()) == [1.0]:
            what = "joint limit" if c.name in joint_limits else f"constraint {c.name!r}"
            out.setdefault(next(iter(coefs)), []).append((c.low, c.high, what))
    for name, v in graph.variables.items():
        if v.kind == "X" and v.bounds is not None:       # an unknown (X) always has its box
            out.setdefault(name, []).append((v.bounds[0], v.bounds[1], "search box"))
    return out


def boundary_warnings(scene: Scene, graph: KinematicGraph, res: SolveResult) -> list[str]:
    """Return warnings for MAPs outside their own 95 % interval and MAPs on a bound (limit, constraint, box)."""
    out = []
    bounds = _bounds_of(scene, graph)
    for j, name in enumerate(res.names):
        x, (lo, hi), unit = float(res.x[j]), (float(v) for v in res.ci95[j]), res.units[j]
        if not lo - 1e-12 * max(1.0, abs(x)) <= x <= hi + 1e-12 * max(1.0, abs(x)):
            out.append(f"{name}: the MAP {x:.6g} {unit} lies outside its own 95 % interval [{lo:.6g}, {hi:.6g}] (a "
                       "multi-modal posterior or one cut by a bound: the interval describes the posterior around "
                       "its mass, not the MAP)")
        for b_lo, b_hi, what in bounds.get(name, []):
            tol = ON_BOUND * (b_hi - b_lo)
            side = "lower" if abs(x - b_lo) <= tol else "upper" if abs(x - b_hi) <= tol else None
            if side is not None:
                out.append(f"{name}: the MAP {x:.6g} {unit} is on the {side} bound of its {what} "
                           f"[{b_lo:.6g}, {b_hi:.6g}]: the most probable answer may lie beyond it")
                break
    return out


def prior_spread(graph: KinematicGraph, res: SolveResult) -> list[str]:
    """Return the unknowns whose posterior std is at least :data:`PRIOR_SPREAD` of their prior's (within the box)."""
    out = []
    for j, name in enumerate(res.names):
        v = graph.variables[name]
        assert v.bounds is not None                      # res.names are unknowns (X): they have a box
        lo, hi = v.bounds
        prior_sd = min(math.sqrt(max(float(v.prior.moments()[1]), 0.0)), (hi - lo) / math.sqrt(12.0))
        if prior_sd > 0 and float(res.std[j]) >= PRIOR_SPREAD * prior_sd:
            out.append(name)
    return out


def self_calibration_reports(scene: Scene, out: SceneResult) -> None:
    """Add the identifiability report and the predicted TCP error map to a solved self-calibration, in place.

    Parameters
    ----------
    scene : Scene
        A ``problem.kind: self_calibration`` scene.
    out : SceneResult
        Its solve, with the graph.  ``out.result`` gains ``identifiability`` (at the MAP,
        weak directions also in ``diagnostics.notes``) and, when the scene asks for one,
        ``tcp_error_map`` (:func:`~bayes_cad_ros.problems.self_calibration.tcp_error_map`).
    """
    p = scene.problem
    assert p.robot is not None and out.graph is not None
    tcp = p.tcp_error_map
    add_reports(out.result, out.graph, scene.robots[p.robot].chain, tcp.shape if tcp else None,
                volume=tcp.volume if tcp else VOLUME, level=tcp.level if tcp else 0.95)


def calibrated_robot(scene: Scene) -> RobotSpec:
    """Return the robot a self-calibration scene calibrates (ExportError for another kind of scene)."""
    p = scene.problem
    if p.kind != "self_calibration" or p.robot is None:
        raise ExportError(f"{scene.file}: problem.kind is {p.kind!r}: only a self_calibration scene has a "
                          "calibrated robot to export")
    return scene.robots[p.robot]


def _result_document(scene: Scene, result: "SceneResult | Mapping[str, Any]", force: bool) -> dict[str, Any]:
    doc = result.as_dict() if isinstance(result, SceneResult) else dict(result)
    if not isinstance(doc.get("parameters"), list):
        raise ExportError("not a bayes-cad result (no 'parameters')")
    if doc.get("problem") not in (None, "", scene.name):
        raise ExportError(f"the result is of problem {doc.get('problem')!r}, not of this scene ({scene.name!r})")
    if not doc.get("success", False) and not force:
        raise ExportError(f"the result says it cannot be trusted (success: false, {doc.get('message')!r}); "
                          "not exporting it (force to export anyway)")
    return doc


def export_urdf(scene: Scene, result: "SceneResult | Mapping[str, Any]", urdf_path: str,
                force: bool = False) -> tuple[str, str]:
    """Write the calibrated robot's URDF and ``calibration.yaml`` beside it.

    Parameters
    ----------
    scene : Scene
        A self-calibration scene.
    result : SceneResult or dict
        Its solve, or the result JSON document (``bayes-cad solve --json``, the node's ``~/result``).
    urdf_path : str
        The URDF written.  A URDF robot gets its original file with corrected joint origins
        and the probe tip as link ``problem.export.tool_link``; a DH robot a generated one
        (:mod:`~bayes_cad_ros.scene.urdf_export`).
    force : bool
        Export a result that says ``success: false`` (refused otherwise).

    Returns
    -------
    (str, str)
        The URDF and ``calibration.yaml`` paths.

    Raises
    ------
    ExportError
        Not a self-calibration scene, a result of another scene or lacking an unknown of the
        robot, or an untrusted result.
    """
    robot = calibrated_robot(scene)
    doc = _result_document(scene, result, force)
    src = robot.urdf
    return export_calibration(robot.chain, doc, urdf_path, source_xml=src.xml if src else None,
                              base_link=src.base_link if src else None, tip_link=src.tip_link if src else None,
                              tool_link=scene.problem.export_tool_link)


def write_calibration(scene: Scene, out: SceneResult, path: str) -> tuple[bool, str]:
    """Export a solved self-calibration where the node's parameter says, never raising.

    Parameters
    ----------
    scene : Scene
    out : SceneResult
    path : str
        A ``.urdf`` file, or a directory (then ``<dir>/<scene name>_calibrated.urdf``);
        ``calibration.yaml`` goes beside it.  Each solve overwrites the previous files.

    Returns
    -------
    (bool, str)
        Whether the files were written, and a sentence saying where (or why not).
    """
    urdf = path if path.endswith(".urdf") else os.path.join(path, f"{scene.name}_calibrated.urdf")
    try:
        os.makedirs(os.path.dirname(os.path.abspath(urdf)), exist_ok=True)
        written = export_urdf(scene, out, urdf)
    except (BayesCadError, OSError) as exc:
        return False, f"calibrated URDF not written: {exc}"
    return True, f"calibrated URDF written to {written[0]} (values and std in {written[1]})"


def arms(scene: Scene, builder: GraphBuilder | None = None) -> list[Arm]:
    """Return the scene's unknown-joint robots as IK arms.

    Parameters
    ----------
    scene : Scene
    builder : GraphBuilder, optional
        The graph's builder, for the names of each arm's joint-zero variables.

    Returns
    -------
    list of Arm
    """
    zeros = builder.zero_vars if builder is not None else {}
    return [Arm(r.name, r.chain, tuple(zeros.get(r.name, ()))) for r in scene.arms]


def scene_geometry(scene: Scene, graph: KinematicGraph) -> SceneGeometry:
    """Return the display geometry of a scene's graph (RViz markers and ``bayes-cad render`` draw it).

    Parameters
    ----------
    scene : Scene
    graph : KinematicGraph
        The scene's graph (with the contacts of a calibration).

    Returns
    -------
    SceneGeometry
    """
    m = scene.measurements
    probe = scene.robots[m.robot].chain if m is not None else None
    return SceneGeometry(graph, scene.entities, arms(scene), probe)


def ghost_kind(scene: Scene) -> str:
    """How a scene's uncertainty is drawn: ``'free'`` (IK: the arms' errors) or ``'posterior'`` (the unknowns)."""
    return "free" if scene.problem.kind == "ik" else "posterior"


# ---------------------------------------------------------------------- where to touch next (issue 14)
class SuggestError(BayesCadError, ValueError):
    """A scene or request ``suggest`` cannot work with (no measurements, a robot it cannot model)."""


_HELD_OUT: dict[tuple[str, str], np.ndarray] = {}      # scene -> held-out readings of its tcp_error target


def _touch_chain(scene: Scene, x: np.ndarray, names: list[str]) -> tuple[Any, Any]:
    """Return the measuring robot's nominal chain at the MAP and, for a symbolic chain, the chain itself."""
    assert scene.measurements is not None
    robot = scene.robots[scene.measurements.robot]
    chain = robot.chain
    if not chain.symbolic:
        return chain, None
    other = sorted(chain.variables() - set(names))
    if other:
        raise SuggestError(f"{scene.file}: suggest: robot {robot.name!r} depends on free variables {other}: only "
                           "kinematics in numbers or in unknowns (a self-calibration) can be planned for")
    return chain.bind({n: float(v) for n, v in zip(names, x)}), chain


def touch_problem(scene: Scene, contacts: Iterable[Contact], x: np.ndarray, names: list[str],
                  spec: SuggestSpec | None = None) -> TouchProblem:
    """Return the scene's graph on ``contacts`` and how it is touched (:class:`~bayes_cad_ros.problems.suggest.TouchSetup`).

    Parameters
    ----------
    scene : Scene
        A scene with ``measurements`` (touch-probe contacts).
    contacts : iterable of Contact
    x : ndarray, shape (dx,)
        The current MAP (the nominal arm of a self-calibration is its model there).
    names : list of str
        The unknowns' names, in ``x``'s order.
    spec : SuggestSpec, optional
        Default: the scene's ``suggest:`` block (or its defaults).
    """
    m = scene.measurements
    if m is None:
        raise SuggestError(f"{scene.file}: suggest: the scene declares no measurements (nothing is touched)")
    spec = spec or scene.suggest or SuggestSpec()
    builder = scene.builder()
    for c in screen_contacts(contacts, scene.validator)[0]:
        builder.add_contact(c)
    arm, symbolic = _touch_chain(scene, np.asarray(x, dtype=float), names)
    laws = {"face" if law == "tz" else kind: v for law, v in m.laws.items()
            for kind in (("face",) if law == "tz" else ("sphere", "cylinder"))}
    opt = CandidateOptions(spacing=spec.spacing, max_tilt=spec.max_tilt, stand_off=spec.stand_off,
                           floor_z=spec.floor_z, max_stand_off=max(0.10, 5 * spec.stand_off))
    setup = TouchSetup(arm=arm, zero_vars=list(builder.zero_vars.get(m.robot, [])), law=next(iter(m.laws.values())),
                       options=opt, artefacts=list(m.artefacts), ik_starts=[list(q) for q in spec.ik_starts] or None,
                       kind_laws=laws, tip_chain=symbolic, x_names=list(names) if symbolic is not None else None)
    return TouchProblem(builder.graph, setup)


HELD_OUT_POSES = 60           # configurations of a tcp_error target
HELD_OUT_TILT = math.radians(60.0)


def _held_out_readings(scene: Scene, names: list[str]) -> np.ndarray:
    """Return the readings (k, n) of a ``tcp_error`` target: the nominal tip in the ``tcp_error_map`` volume (cached).

    Joint values drawn uniformly within the limits (seeded), kept where the nominal model
    puts the tip inside the volume with the tool within 60 deg of straight down, any spin
    about it: the tip error over the working volume, not at one tool orientation per point.
    """
    key = (scene.file, scene.name)
    if key not in _HELD_OUT:
        p = scene.problem
        assert p.robot is not None
        tcp = p.tcp_error_map
        lo, hi = (np.array([v[i] for v in (tcp.volume if tcp else VOLUME)]) for i in (0, 1))
        chain = scene.robots[p.robot].chain
        values = {u.name: float(u.prior.moments()[0]) for u in scene.all_unknowns}
        limits = np.array([j.limits for j in chain.joints], dtype=float)
        rng, found = np.random.default_rng(0), []
        for _ in range(50):
            q = rng.uniform(limits[:, 0], limits[:, 1], (20_000, chain.n))
            T = chain.fk(q, values=values)
            ok = np.all((T[:, :3, 3] >= lo) & (T[:, :3, 3] <= hi), axis=1) & (-T[:, 2, 2] >= math.cos(HELD_OUT_TILT))
            found += list(q[ok])
            if len(found) >= HELD_OUT_POSES:
                break
        if not found:
            raise SuggestError(f"{scene.file}: suggest.target tcp_error: the nominal robot does not reach the "
                               "tcp_error_map volume with the tool within 60 deg of straight down")
        _HELD_OUT[key] = np.array(found[:HELD_OUT_POSES])
    return _HELD_OUT[key]


def suggest_target(scene: Scene, names: list[str], spec: SuggestSpec | None = None) -> Any:
    """Return what ``suggest`` shrinks: unknown names, or a TCP-error target (self-calibration, ``tcp_error``)."""
    spec = spec or scene.suggest or SuggestSpec()
    if spec.target == "all":
        return None
    if spec.target != "tcp_error":
        return list(spec.target)
    if scene.problem.kind != "self_calibration" or scene.problem.robot is None:
        raise SuggestError(f"{scene.file}: suggest.target: 'tcp_error' is for self-calibration scenes")
    chain, q = scene.robots[scene.problem.robot].chain, _held_out_readings(scene, names)
    return TcpErrorTarget(lambda x: chain.fk(q, values=dict(zip(names, x)))[..., :3, 3], label="tcp_rms")


def suggest_scene(scene: Scene, contacts: Iterable[Contact] = (), options: SolverOptions | None = None,
                  n: int | None = None, seed: int | None = None, posterior: "SceneResult | SolveResult | None" = None,
                  spec: SuggestSpec | None = None, progress: Callable[[Progress], None] | None = None,
                  should_stop: Callable[[], bool] | None = None) -> SuggestResult:
    """Solve the current posterior, then rank candidate touches and apply the stop rule.

    Parameters
    ----------
    scene : Scene
        A scene with touch-probe ``measurements``; its ``suggest:`` block (or ``spec``) says
        what to shrink, the stop rule's targets and how candidates are laid out.
    contacts : iterable of Contact
        The contacts so far.
    options : SolverOptions, optional
        The solve's options (default: the scene's).
    n : int, optional
        Suggestions returned (default ``suggest.n``).
    seed : int, optional
        Seed of the landing draws (default ``suggest.seed``).
    posterior : SceneResult or SolveResult, optional
        A solve of these contacts already at hand (the node's last one; a bench's cheaper
        update): not solved again.
    spec : SuggestSpec, optional
        Instead of the scene's ``suggest:`` block.
    progress, should_stop : callable, optional
        As for :func:`solve_scene`.

    Returns
    -------
    SuggestResult
        ``as_dict()`` is the JSON document (README, "Where to touch next"); ``success:
        false`` with the reason when the posterior cannot be trusted or no touch is reachable.
    """
    spec = spec or scene.suggest or SuggestSpec()
    contacts = list(contacts)
    solved = posterior if posterior is not None else solve_scene(scene, contacts, options, progress, should_stop)
    res = solved.result if isinstance(solved, SceneResult) else solved
    names = list(res.names)
    problem = touch_problem(scene, contacts, res.x, names, spec)
    out = suggest(problem, res, n=spec.n if n is None else int(n), target=suggest_target(scene, names, spec),
                  target_std=spec.target_std, criterion=spec.criterion,
                  rng=np.random.default_rng(spec.seed if seed is None else seed))
    out.solve = solved if isinstance(solved, SceneResult) else None
    out.problem, out.contacts = scene.name, len(contacts)
    if not res.success and out.success:
        out.success, out.message = False, f"the solve says it cannot be trusted: {res.message}"
    return out


# ---------------------------------------------------------------------- workcell design (issue 12)
def load_design(path: str) -> DesignScene:
    """Load a design scene (``problem.kind: design``; :mod:`~bayes_cad_ros.scene.design`).

    Parameters
    ----------
    path : str
        The scene file, e.g. ``config/scenes/wheel_mounting_design.yaml``.

    Returns
    -------
    DesignScene
        The problem, its options, the heat-map grid and the seed the scene asks for.
    """
    return load_design_scene(path)


def design_scene(scene: DesignScene | str, options: DesignOptions | None = None, workers: int | None = None,
                 scheduler: str | None = None, grid: int | None = None, seed: int | None = None,
                 draws: int | None = None, progress: Callable[[str, int, int], None] | None = None,
                 pool: Any = None) -> DesignResult:
    """Design a workcell: where to place the robot so the task is done with the highest probability.

    The nested strategy of :mod:`~bayes_cad_ros.problems.design` (outer: the placement;
    inner: the most precise IK branch set), the candidates evaluated on Dask
    (:class:`~bayes_cad_ros.distributed.CandidatePool`).

    Parameters
    ----------
    scene : DesignScene or str
        A loaded design scene (:func:`load_design`) or its path.
    options : DesignOptions, optional
        Default: the scene's (``design.options``, ``draws``, ``heat_map.draws``, comparisons).
    workers : int, optional
        LocalCluster worker processes (None: one per core; 0: in this process).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``); exclusive with ``workers``.
    grid : int, optional
        Heat-map cells per axis (default: the scene's ``heat_map.grid``).
    seed, draws : int, optional
        Default: the scene's ``solver.seed`` (same seed, same answer for any worker count) and
        joint-zero draws of each judged placement's 95 % errors.
    progress : callable, optional
        ``progress(stage, done, total)`` as candidate chunks finish.
    pool : CandidatePool, optional
        An open pool to reuse (left open; ``workers`` and ``scheduler`` are then ignored).

    Returns
    -------
    DesignResult
        A dict (``as_dict()``: the JSON document); ``success`` False with the reason in
        ``message`` when no placement reaches every target, or the chosen joints miss a
        target at zero joint-zero error (0.5 mm, 0.01 rad) or leave the joint limits.

    Raises
    ------
    DesignInputError, DesignClusterError
        Bad options or arguments (the message names the field); an unreachable Dask scheduler
        (bounded wait) or a cluster that cannot start.
    """
    from .problems.design import design
    sc = load_design(scene) if isinstance(scene, str) else scene
    opt = _design_options(sc, options, workers, scheduler, grid, draws)
    own, t0 = pool is None, time.perf_counter()
    pool, started = (_design_pool(workers, scheduler) if own else pool), time.perf_counter() - t0
    try:
        out = design(sc.problem, grid=sc.grid if grid is None else grid, seed=sc.seed if seed is None else seed,
                     progress=progress, options=opt, pool=pool)
        out["timings"]["pool_start"] = started              # design() was given the pool: it started here
        out["timings"]["total"] += started
    except ValueError as exc:
        raise DesignInputError(str(exc)) from None
    finally:
        if own:
            pool.close()
    out["scene"] = sc.file
    return out


class DesignInputError(BayesCadError, ValueError):
    """A design option or argument that cannot be used (the message names it)."""


class DesignClusterError(BayesCadError):
    """The Dask cluster of a design cannot be reached or started."""


def _design_options(sc: DesignScene, options: DesignOptions | None, workers: int | None, scheduler: str | None,
                    grid: int | None, draws: int | None) -> DesignOptions:
    """Return the options of a design (the scene's unless given), checked with the arguments; DesignInputError if bad."""
    if workers is not None and scheduler:
        raise DesignInputError("workers and scheduler: give one of them (a LocalCluster of K workers, or a running "
                               "Dask scheduler's address)")
    opt = options or sc.options
    try:
        opt = replace(opt, draws=draws) if draws is not None else opt
        opt.validate()
    except (ValueError, TypeError) as exc:
        raise DesignInputError(str(exc)) from None
    if grid is not None and (not isinstance(grid, int) or grid < 2):
        raise DesignInputError(f"grid: expected an integer >= 2, got {grid!r}")
    return opt


def _design_pool(workers: int | None, scheduler: str | None) -> Any:
    """Open the candidate pool, turning a bad count or address, or a connection failure, into one clear error."""
    from .distributed import CandidatePool, ClusterError
    try:
        return CandidatePool(workers, scheduler)
    except ClusterError as exc:
        raise DesignClusterError(str(exc)) from None
    except ValueError as exc:
        raise DesignInputError(str(exc)) from None
