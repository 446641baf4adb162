"""Inverse kinematics under geometric uncertainty (paper section 6), and pose goals.

The paper's example: two Staubli RX90 arms, each holding a 0.1 m cube rigidly (centre
at flange (0, 0, 0.05), axes the flange's); face ``+z`` of the left cube must lie on
face ``+z`` of the right cube (Gaussians on tz 0.5 mm, rx and ry 0.01 rad; tx, ty, rz free
within the overlap).  Left arm at the origin with joint zeros ~ N(0, 0.01 rad), right arm
at (1.2, 0, 0), yaw pi, zeros ~ N(0, 0.05 rad).  The unknowns are the 12 joint angles
(limits +-170 deg).  The most probable solution is the one that does the task with the
highest probability given the arms' errors, i.e. the most precise one.
"""

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.distributions import Gaussian, Uniform
from ..core.geometry import Face
from ..core.graph import KinematicGraph, Link
from ..core.model import Model
from ..core.poses import PARAMS, euler_from_matrix, relative, vect
from ..core.relations import FaceOnFace, PoseLaws
from ..core.result import SolveResult
from ..core.robots import SerialChain, rx90

LIMIT = math.radians(170.0)
PAPER_TABLE1 = {"integration_dim": 50, "optimization_dim": 12, "cycles": 1, "frames": 28,
                "inequality_constraints": 16, "seconds": 13.0}
CUBE_FACES = {"+z": {"tz": 0.05}, "-z": {"tz": -0.05, "rx": math.pi}, "+x": {"tx": 0.05, "ry": math.pi / 2},
              "-x": {"tx": -0.05, "ry": -math.pi / 2}, "+y": {"ty": 0.05, "rx": -math.pi / 2},
              "-y": {"ty": -0.05, "rx": math.pi / 2}}
TASK_LAWS = {"tz": Gaussian(0.0, 0.0005), "rx": Gaussian(0.0, 0.01), "ry": Gaussian(0.0, 0.01)}
INFEASIBLE_MISS = 5.0      # a task parameter this many of its law's scales off at the solution: not met


@dataclass(frozen=True)
class Arm:
    """A robot whose joint angles are unknowns, as the IK reports see it.

    Attributes
    ----------
    name : str
        Its frames are ``<name>/...`` (and its held parts ``<name>_...``).
    chain : SerialChain
    zero_vars : tuple of str
        Names of its joint-zero free variables in the graph (for the variance shares).
    """

    name: str
    chain: SerialChain
    zero_vars: tuple[str, ...] = ()


def paper_arms() -> tuple[SerialChain, SerialChain]:
    """Return the (left, right) RX90 chains of the example."""
    left = rx90("left", base=(0, 0, 0, 0, 0, 0), zero_sigma=0.01, joint_prefix="left_j", limit=LIMIT)
    right = rx90("right", base=(1.2, 0, 0, 0, 0, math.pi), zero_sigma=0.05, joint_prefix="right_j", limit=LIMIT)
    return left, right


def two_arm_graph() -> KinematicGraph:
    """Return the example's kinematic graph, built in Python (the YAML scene builds the same)."""
    g = KinematicGraph("world")
    arms = paper_arms()
    zeros = {}
    for arm in arms:
        for j in arm.joints:
            g.add_unknown(j.name, Uniform(*j.limits), unit="rad", bounds=j.limits)
            g.add_constraint(f"{j.name}_limits", j.name, *j.limits)
    for arm in arms:
        zeros[arm.name] = arm.declare_zeros(g)
    for arm in arms:
        g.attach("world", f"{arm.name}/base", Link(f"{arm.name}/base", pose=dict(zip(PARAMS, arm.base.tolist()))))
        arm.add_to_graph(g, arm.name, arm.joint_names, base_frame=f"{arm.name}/base", zero_vars=zeros[arm.name],
                         tool_frame=f"{arm.name}/flange")
    faces = {}
    for arm in arms:
        g.attach(f"{arm.name}/flange", f"{arm.name}_cube", Link(f"{arm.name}_cube", pose={"tz": 0.05}))
        for f, pose in CUBE_FACES.items():
            face = Face.rectangle(f"{arm.name}_cube/{f}", 0.05, 0.05)
            g.attach(f"{arm.name}_cube", face, Link(face.name, pose=pose))
            faces[face.name] = face
    g.attach(faces["left_cube/+z"], faces["right_cube/+z"], Link("task", laws=dict(TASK_LAWS)))
    return g


# ---------------------------------------------------------------------- reports
def _task_link(model: Model, task_link: str) -> Any:
    return next(k for k in model.structure.closing if k.name == task_link)


def task_features(model: Model, task_link: str, X: np.ndarray, L: np.ndarray) -> tuple[list[str], np.ndarray]:
    """Return the constrained parameters of the task link.

    Parameters
    ----------
    model : Model
        Compiled with the task link's two frames among its extra frames.
    task_link : str
        A closing link: face-on-face (tz, rx, ry of the mating frame) or a pose link (the
        parameters carrying laws).
    X : ndarray, shape (P, dx)
        Unknowns.
    L : ndarray, shape (Pl, N, dl)
        Free variables.

    Returns
    -------
    names : list of str
    values : ndarray, shape (P', N', F)
    """
    lk = _task_link(model, task_link)
    T = model.frame_poses([lk.parent, lk.child], X, L)
    O = relative(T[0], T[1])
    rel = lk.relation
    if isinstance(rel, FaceOnFace):
        M = O.copy()
        M[..., :3, 1:3] *= -1.0
        t, R = M[..., :3, 3], M[..., :3, :3]
        rx, ry, _ = euler_from_matrix(R)
        return ["tz", "rx", "ry"], np.stack([t[..., 2], rx, ry], axis=-1)
    if isinstance(rel, PoseLaws):
        v = vect(O)
        names = [p for p, law in zip(PARAMS, rel.laws()) if law.gaussian_approx(0.0) is not None]
        return names, v[..., [PARAMS.index(p) for p in names]]
    raise ValueError(f"task link {task_link!r}: precision is reported for face-on-face and pose links")


def predicted_precision(model: Model, task_link: str, x: np.ndarray, rng: np.random.Generator, n: int = 10000,
                        only: Collection[str] | None = None) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of the task's constrained parameters under the free variables' priors.

    Parameters
    ----------
    model : Model
    task_link : str
    x : ndarray, shape (dx,)
        The solution.
    rng : numpy.random.Generator
    n : int
        Draws of the free variables.
    only : collection of str, optional
        Restrict the sampling to these free variables (the others at their means).

    Returns
    -------
    dict
        ``{parameter: {"mean": float, "std": float}}``.
    """
    L = model.sample_l(rng, n)[None]
    if only is not None:
        m0 = model.l_moments()[0]
        keep = np.array([nm in only for nm in model.l_names])
        L[..., ~keep] = m0[~keep]
    names, F = task_features(model, task_link, np.asarray(x)[None], L)
    F = F.reshape(-1, F.shape[-1])
    return {nm: {"mean": float(F[:, i].mean()), "std": float(F[:, i].std(ddof=1))} for i, nm in enumerate(names)}


def nominal_task(model: Model, task_link: str, x: np.ndarray) -> dict[str, float]:
    """Return the task parameters at the nominal free values (delta = 0).

    Parameters
    ----------
    model : Model
        With the task link's frames.
    task_link : str
    x : ndarray, shape (dx,)
        Where to evaluate the task (a solution, or a nominal IK answer).

    Returns
    -------
    dict
        ``{parameter: value}`` (see :func:`task_features`).
    """
    m0 = model.l_moments()[0][None, None, :]
    names, F = task_features(model, task_link, np.asarray(x)[None], m0)
    return dict(zip(names, F.reshape(-1).tolist()))


def law_miss(law: Any, value: float) -> float | None:
    """How far ``value`` lies from where ``law`` puts its mass, in the law's own scale.

    Gaussian: ``|v - mu| / sigma``; half-Gaussian: ``|v - lower| / sigma``; fixed:
    ``|v - value| / scale``; uniform: the distance outside ``[low, high]`` in units of 1 %
    of its width (inside: 0).  None for other laws.
    """
    kind = getattr(law, "kind", None)
    if kind == "gaussian":
        return abs(value - float(law.mu)) / float(law.sigma)
    if kind == "half_gaussian":
        return abs(value - float(law.lower)) / float(law.sigma)
    if kind == "fixed":
        return abs(value - float(law.value)) / float(law.scale)
    if kind == "uniform":
        lo, hi = float(law.low), float(law.high)
        return max(lo - value, value - hi, 0.0) / (0.01 * (hi - lo))
    return None


def task_misses(model: Model, task_link: str, x: np.ndarray) -> dict[str, float]:
    """Return how far each constrained task parameter is from its law at ``x`` (free variables nominal).

    Parameters
    ----------
    model : Model
        With the task link's frames.
    task_link : str
    x : ndarray, shape (dx,)

    Returns
    -------
    dict
        ``{parameter: miss}`` in the law's scale (see :func:`law_miss`).
    """
    rel = _task_link(model, task_link).relation
    laws = dict(zip(["tz", "rx", "ry"] if isinstance(rel, FaceOnFace) else PARAMS, rel.laws()))
    out = {}
    for name, v in nominal_task(model, task_link, x).items():
        miss = law_miss(laws.get(name), v)
        if miss is not None:
            out[name] = float(miss)
    return out


def infeasibility(misses: dict[str, float], nominal: dict[str, float], task: str) -> str | None:
    """Return why the task is not met at the solution (the worst parameters), or None when it is."""
    bad = sorted(((m, k) for k, m in misses.items() if not m <= INFEASIBLE_MISS), reverse=True)
    if not bad:
        return None
    unit = {"tx": "m", "ty": "m", "tz": "m"}
    worst = ", ".join(f"{k} = {nominal[k]:+.6g} {unit.get(k, 'rad')} ({m:.3g} scales of its law)" for m, k in bad[:3])
    return (f"infeasible task: at the best solution found the task link {task!r} misses its laws ({worst}); "
            "the goal is out of reach or the laws conflict")


def arm_metrics(arms: Sequence[Arm], x: np.ndarray, names: Sequence[str], model: Model | None = None,
                task_link: str | None = None) -> dict[str, dict[str, float]]:
    """How coiled each arm is at the solution.

    ``shoulder_to_wrist_m``: distance from the shoulder (origin of joint 2's axis, DH
    frame 1) to the wrist centre (origin of joint 5's axis, DH frame 4, where the
    spherical wrist's axes meet).  ``shoulder_to_task_m``: from the shoulder to the task
    link's end on that arm (the lever arm of the first joints).

    Parameters
    ----------
    arms : sequence of Arm
    x : ndarray, shape (dx,)
        The solution, in the order of ``names``.
    names : sequence of str
        Names of the unknowns (the arms' joint names among them).
    model, task_link : optional
        To measure ``shoulder_to_task_m``.

    Returns
    -------
    dict
        ``{arm name: {metric: float}}``.
    """
    out = {}
    idx = {n: i for i, n in enumerate(names)}
    points = {}
    if model is not None and task_link is not None:
        lk = _task_link(model, task_link)
        L = model.l_moments()[0][None, None, :]
        T = model.frame_poses([lk.parent, lk.child], np.asarray(x)[None], L)
        points = {lk.parent: T[0].reshape(-1, 4, 4)[0, :3, 3], lk.child: T[1].reshape(-1, 4, 4)[0, :3, 3]}
    for r in arms:
        q = np.array([x[idx[j]] for j in r.chain.joint_names])
        shoulder = r.chain.fk(q, upto=2)[:3, 3]
        wrist = r.chain.fk(q, upto=min(5, r.chain.n))[:3, 3]
        out[r.name] = {"shoulder_to_wrist_m": float(np.linalg.norm(wrist - shoulder))}
        for frame, p in points.items():
            if frame.startswith(f"{r.name}_") or frame.startswith(f"{r.name}/"):
                out[r.name]["shoulder_to_task_m"] = float(np.linalg.norm(p - shoulder))
    return out


def precision_report(graph: KinematicGraph, result: SolveResult, task: str, arms: Sequence[Arm], n: int = 10000,
                     seed: int = 1) -> tuple[dict[str, dict[str, float]], dict[str, Any]]:
    """Return the predicted precision of an IK solution and per-arm metrics.

    Parameters
    ----------
    graph : KinematicGraph
        The problem solved.
    result : SolveResult
        Its ``x`` and ``names`` are used.
    task : str
        The task link (``problem.task``).
    arms : sequence of Arm
        The robots whose joints are unknowns; with several, each one's share of the tz
        variance is reported (its joint zeros sampled alone).
    n : int
        Draws of the free variables.
    seed : int
        Seed of those draws.

    Returns
    -------
    precision : dict
        ``{parameter: {"mean", "std"}}`` (see :func:`predicted_precision`).
    extra : dict
        ``nominal_task``, ``task_miss`` (each parameter's distance from its law, in the
        law's scale: :func:`task_misses`), ``infeasible`` (why the task is not met, or None:
        :func:`infeasibility`), ``arms`` (see :func:`arm_metrics`, plus
        ``tz_variance_share``), ``precision_draws`` and ``share_draws`` (the draws behind the shares).
    """
    lk = next(k for k in graph.compile().closing if k.name == task)
    assert lk.parent is not None and lk.child is not None             # an attached link
    model = Model(graph, extra_frames=[lk.parent, lk.child])
    prec = predicted_precision(model, task, result.x, np.random.default_rng(seed), n)
    nominal = nominal_task(model, task, result.x)
    misses = task_misses(model, task, result.x)
    extra: dict[str, Any] = {"nominal_task": nominal, "task_miss": misses,
                             "infeasible": infeasibility(misses, nominal, task),
                             "arms": arm_metrics(arms, result.x, result.names, model, task), "precision_draws": n}
    if len(arms) > 1 and "tz" in prec:
        var = {}
        # the shares are a breakdown, not the reported precision: a quarter of the draws gives each
        # share to ~3 % of the variance (s.e. sqrt(2 / m)) and cuts the report's cost in half (measured
        # 0.13 -> ~0.07 s CPU per two-arm solve, 10-15 % of that solve)
        extra["share_draws"] = m = max(n // SHARE_DRAWS_DIVISOR, 1000)
        for r in arms:
            pred = predicted_precision(model, task, result.x, np.random.default_rng(seed + 1), m, only=set(r.zero_vars))
            var[r.name] = pred["tz"]["std"] ** 2
        tot = sum(var.values())
        for r in arms:
            extra["arms"][r.name]["tz_variance_share"] = float(var[r.name] / tot) if tot > 0 else float("nan")
    return prec, extra


#: the per-arm tz variance shares of :func:`precision_report` use ``n // SHARE_DRAWS_DIVISOR`` draws
SHARE_DRAWS_DIVISOR = 4


# ---------------------------------------------------------------------- nominal IK baseline
def nominal_ik_solutions(model: Model, task_link: str, n: int = 20, rng: np.random.Generator | None = None,
                         max_tries: int = 400) -> np.ndarray:
    """Solve the task as a user would today, with nominal arms: up to ``n`` distinct solutions.

    Least squares on tz = rx = ry = 0 and coincident face centres (tx = ty = 0), from random
    starts within the limits.

    Parameters
    ----------
    model : Model
    task_link : str
        A face-on-face closing link.
    n : int
        Solutions wanted.
    rng : numpy.random.Generator, optional
        Random starts (default seed 0).
    max_tries : int
        Starts tried at most.

    Returns
    -------
    ndarray, shape (k, dx)
        ``k <= n`` solutions that meet the task to 1e-8.
    """
    rng = rng or np.random.default_rng(0)
    lk = _task_link(model, task_link)
    lo = np.array([v.bounds[0] for v in model.x_vars])
    hi = np.array([v.bounds[1] for v in model.x_vars])
    m0 = model.l_moments()[0][None, None, :]

    def residual(x: np.ndarray) -> np.ndarray:
        T = model.frame_poses([lk.parent, lk.child], x[None], m0)
        O = relative(T[0], T[1]).reshape(4, 4)
        M = O.copy()
        M[:3, 1:3] *= -1.0
        rx, ry, _ = euler_from_matrix(M[:3, :3])
        return np.array([M[0, 3], M[1, 3], M[2, 3], rx, ry])

    from scipy.optimize import least_squares     # lazy: `bayes-cad check` and solves without it skip scipy.optimize
    sols = []
    for _ in range(max_tries):
        x0 = rng.uniform(lo, hi)
        try:
            sol = least_squares(residual, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
        except ValueError:
            continue
        if np.max(np.abs(sol.fun)) < 1e-8:
            sols.append(sol.x)
            if len(sols) >= n:
                break
    return np.array(sols)
