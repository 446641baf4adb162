"""Workcell design for maximum accuracy: where to place a robot so a task is done with the highest probability.

The paper's third use ("robotic workcell design to obtain a configuration that can
accomplish a given task with maximum accuracy"); its Figure 5 positions a robot arm to
mount a car wheel.  :func:`wheel_mounting_problem` builds that example: the paper's RX90
with joint zeros ~ N(0, 0.01 rad), a nut-runner 0.15 m along the flange z axis, a hub face
in the plane x = 1.0 m (outward normal -x, centre (1.0, 0, 0.5)), five bolts on a
114.3 mm pitch circle at 90 deg + k 72 deg (angles in the face plane from +y towards +z).
Task per bolt: the tool point on the bolt, the tool axis along +x (into the hub), the spin
free; tolerances as laws on the tool frame in the bolt frame: tx, ty, tz ~ N(0, 0.5 mm),
rx, ry ~ N(0, 0.01 rad), rz uniform.  Unknowns: ``base_x`` in [0.2, 0.8] m, ``base_y`` in
[-0.6, 0.6] m, ``base_yaw`` in [-pi, pi], and six joint angles per bolt.

**The graph** (:func:`design_graph`) is one probabilistic kinematic graph: the link
``world -> robot/base`` carries the placement unknowns; one arm chain per bolt starts at
``robot/base`` with that bolt's joint unknowns and the SAME shared free variables
``j1_zero .. j6_zero`` (one robot); each bolt's task link closes one cycle.  Its objective
(the engine's :class:`~bayes_cad_ros.core.objective.Objective`, at T = 0) is

    log G(X) = log p(X) + log E_delta[ prod_k p_task(e_k(X, delta)) ],

the expectation over the one set of joint zeros of the product of the five task laws: the
probability that all five bolts are done within tolerance by the same robot, not a product
of five marginals.

**The strategy: nested** (outer: placement; inner: the most precise IK at a placement),
optimising that same log G.  Why (measured: ``bayes-cad bench`` design section and the
report): (1) at a placement the task fixes the tool point and axis of each bolt, 5
equations for joints 1-5 (joint 6 spins the tool about its own axis, which the task and
the joint-zero errors of joint 6 ignore), so the inner problem has a finite set of nominal
solutions, the closed-form IK branches (shoulder x elbow x wrist); the most probable
joints sit within ~1e-4 rad of a nominal solution (moving off it costs ``|e|^2/sigma^2``
against a log-det gain of O(1) per rad), so the inner maximum is a choice of branch, made
by evaluating log G of the whole five-bolt graph for each branch set; (2) the base yaw
and joint 1 turn about the same axis, so yaw changes no lever arm and no joint-zero effect:
log G is flat in yaw wherever the joint-1 limits allow the branch (the yaw is set to put
joint 1 mid-range, and its flat interval is reported); (3) the 33-unknown graph solved
whole by the engine's GA spends its budget on 30 joint unknowns whose optimum is known
in closed form.  The outer search then works in (base_x, base_y) only, where each
candidate is independent: grid cells and population chunks go to Dask
(:mod:`bayes_cad_ros.distributed`).

A robot keeps one arm configuration across the five bolts (no reconfiguration between
bolts 57 mm apart): a branch set is one (shoulder, elbow) choice for all five, the wrist
flip chosen by joint-limit margin (flipping the wrist for every bolt leaves log G unchanged
in law: it negates joint 5's zero error, whose law is symmetric; measured 63.804 and 63.804
+- 0.008).  The benchmark checks both premises at the answer: joints moved off the nominal
IK lower log G, and no per-bolt mix of elbows beats the best consistent set.

Outputs (:func:`design` -> :class:`DesignResult`): the best placement, the joints per
bolt, per-bolt predicted 95 % tool position error over ``draws`` joint-zero draws (with
its Monte Carlo s.e. from order statistics), the worst bolt, a heat map of the worst-bolt
95 % error (and log G) over (base_x, base_y) with the yaw and branch optimised per cell,
and two comparison placements judged by the same evaluator: the one that maximises the
smallest Yoshikawa manipulability over the bolts, and a person's choice (centred in
front of the hub, 0.6 m away, facing it).
"""

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Optional

import numpy as np

from ..core.distributions import Distribution, Gaussian, Uniform
from ..core.graph import KinematicGraph, Link
from ..core.model import Model
from ..core.objective import Objective
from ..core.poses import PARAMS, invert, mat, relative
from ..core.robots import rx90
from . import placement as pl

PLACEMENT = ("base_x", "base_y", "base_yaw")
Progress = Optional[Callable[[str, int, int], None]]          # progress(stage, done, total)
WHEEL: dict[str, Any] = {"hub_x": 1.0, "hub_centre": (1.0, 0.0, 0.5), "pitch_diameter": 0.1143, "bolts": 5,
                         "first_angle": 90.0, "tool_z": 0.15, "zero_sigma": 0.01, "position_sigma": 0.0005,
                         "axis_sigma": 0.01}


def _task_laws(position_sigma: float, axis_sigma: float) -> dict[str, Distribution]:
    laws: dict[str, Distribution] = {p: Gaussian(0.0, position_sigma) for p in ("tx", "ty", "tz")}
    laws.update(rx=Gaussian(0.0, axis_sigma), ry=Gaussian(0.0, axis_sigma), rz=Uniform(-math.pi, math.pi))
    return laws


@dataclass
class DesignProblem:
    """A placement-design problem: one arm, tool targets, task laws, placement bounds.

    ``arm``: a :class:`~bayes_cad_ros.core.robots.SerialChain` with its base at the
    identity (the placement puts it on the floor at height ``base_z``) and its tool set;
    ``targets``: ``[(name, pose 6-vector in the world)]``, the tool frame must coincide
    with each (its z axis is the tool axis); ``task_laws``: a law per pose parameter of
    the tool frame in the target frame; ``bounds``: ``{base_x, base_y, base_yaw: (low,
    high)}``.  ``hub``: display geometry only.
    """

    name: str
    arm: Any
    targets: list
    task_laws: dict
    bounds: dict
    base_z: float = 0.0
    hub: dict = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        missing = [p for p in PARAMS if p not in self.task_laws]
        if missing:
            raise ValueError(f"design {self.name!r}: task_laws needs a law on every pose parameter; missing {missing}")
        for p, law in self.task_laws.items():
            if p not in PARAMS or not isinstance(law, Distribution):
                raise ValueError(f"design {self.name!r}: task_laws.{p}: expected a law on one of {PARAMS}")
        for n in PLACEMENT:
            lo, hi = self.bounds.get(n, (None, None))
            if lo is None or not float(lo) < float(hi):
                raise ValueError(f"design {self.name!r}: bounds.{n}: expected [low, high] with low < high")
        if not self.targets:
            raise ValueError(f"design {self.name!r}: at least one target is needed")
        names = [t for t, _ in self.targets]
        if len(set(names)) != len(names):
            raise ValueError(f"design {self.name!r}: target names must be unique")
        if not np.allclose(self.arm.base, 0.0):
            raise ValueError(f"design {self.name!r}: the arm's base must be the identity (the placement moves it)")
        pl.rx90_geometry(self.arm)
        self.targets = [(str(t), np.asarray(v, dtype=float)) for t, v in self.targets]
        self._cache: dict[str, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = {}                   # compiled models are rebuilt where they are used
        return state

    @property
    def target_names(self) -> list[str]:
        """Names of the targets, in order."""
        return [t for t, _ in self.targets]

    def target_matrices(self) -> np.ndarray:
        """Target frames (B, 4, 4) in the world."""
        return mat(np.stack([v for _, v in self.targets]))

    def joint_names(self, target: str) -> list[str]:
        """Unknown names of one target's joints."""
        return [f"{target}_{j.name}" for j in self.arm.joints]

    def graph(self) -> KinematicGraph:
        """Return the design's kinematic graph, built once."""
        if "graph" not in self._cache:
            self._cache["graph"] = design_graph(self)
        return self._cache["graph"]

    def model(self) -> Model:
        """Return the compiled model of :meth:`graph` (cached)."""
        if "model" not in self._cache:
            self._cache["model"] = Model(self.graph())
        return self._cache["model"]

    def layout(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the indices in the unknowns vector of the placement (3,) and joints (B, 6), in the model's order."""
        if "layout" not in self._cache:
            idx = self.model().x_index
            self._cache["layout"] = (np.array([idx[n] for n in PLACEMENT]),
                                     np.array([[idx[n] for n in self.joint_names(t)] for t in self.target_names]))
        return self._cache["layout"]

    def x_vector(self, placement: Any, joints: Any) -> np.ndarray:
        """Unknowns (..., dx) in the model's order from placements (..., 3) and joints (..., B, 6)."""
        ip, iq = self.layout()
        placement, joints = np.asarray(placement, dtype=float), np.asarray(joints, dtype=float)
        x = np.empty(joints.shape[:-2] + (self.model().dx,))
        x[..., ip] = placement
        x[..., iq.ravel()] = joints.reshape(joints.shape[:-2] + (-1,))
        return x

    def split(self, x: Any) -> tuple[np.ndarray, np.ndarray]:
        """(placements (..., 3), joints (..., B, 6)) of unknowns vectors (..., dx)."""
        ip, iq = self.layout()
        x = np.asarray(x)
        return x[..., ip], x[..., iq]


def wheel_mounting_problem(position_sigma: float = WHEEL["position_sigma"], axis_sigma: float = WHEEL["axis_sigma"],
                           zero_sigma: float = WHEEL["zero_sigma"], bolts: int = WHEEL["bolts"]) -> DesignProblem:
    """Return the paper's Figure 5 example as a :class:`DesignProblem` (see the module docstring)."""
    arm = rx90("robot", tool=(0, 0, WHEEL["tool_z"], 0, 0, 0), zero_sigma=zero_sigma, joint_prefix="j")
    cx, cy, cz = WHEEL["hub_centre"]
    r = 0.5 * WHEEL["pitch_diameter"]
    targets = []
    for k in range(bolts):
        a = math.radians(WHEEL["first_angle"] + k * 360.0 / bolts)
        # bolt frame: z along +x (into the hub), so the tool frame coincides with it when aligned
        targets.append((f"bolt{k}", np.array([cx, cy + r * math.cos(a), cz + r * math.sin(a), 0.0, math.pi / 2, 0.0])))
    bounds = {"base_x": (0.2, 0.8), "base_y": (-0.6, 0.6), "base_yaw": (-math.pi, math.pi)}
    hub = {"centre": [cx, cy, cz], "normal": [-1.0, 0.0, 0.0], "pitch_radius": r, "radius": 0.2}
    return DesignProblem("wheel_mounting_design", arm, targets, _task_laws(position_sigma, axis_sigma), bounds,
                         hub=hub, description="place an RX90 to tighten five wheel bolts with the highest probability")


def design_graph(problem: DesignProblem) -> KinematicGraph:
    """Return the whole design problem as one kinematic graph (see the module docstring)."""
    g = KinematicGraph("world")
    b = problem.bounds
    for n in PLACEMENT:
        g.add_unknown(n, Uniform(*b[n]), unit="rad" if n == "base_yaw" else "m", bounds=b[n])
    for t in problem.target_names:
        for j, n in zip(problem.arm.joints, problem.joint_names(t)):
            g.add_unknown(n, Uniform(*j.limits), unit="rad", bounds=j.limits)
            g.add_constraint(f"{n}_limits", n, *j.limits)
    zeros = problem.arm.declare_zeros(g)                        # ONE robot: shared by every bolt's chain
    base_pose: dict[str, str | float] = {"tx": "base_x", "ty": "base_y", "tz": problem.base_z, "rz": "base_yaw"}
    g.attach("world", "robot/base", Link("robot/base", pose=base_pose))
    for t, pose in problem.targets:
        g.attach("world", t, Link(t, pose=dict(zip(PARAMS, pose.tolist()))))
        tool = problem.arm.add_to_graph(g, t, problem.joint_names(t), base_frame="robot/base", zero_vars=zeros,
                                        tool_frame=f"{t}/tool")
        g.attach(t, tool, Link(f"{t}/task", laws=dict(problem.task_laws)))
    return g


# ---------------------------------------------------------------------- inner problem: joints at a placement
def joint_candidates(problem: DesignProblem, xy: Any, yaw: Optional[np.ndarray] = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nominal joint solutions of every target for placements, one per arm set.

    ``xy`` (M, 2); ``yaw`` None (centred per shoulder, see :func:`.placement.centred_yaw`)
    or (M,) fixed yaws.  Returns ``X`` (M, S, dx) unknowns vectors, ``feasible`` (M, S)
    (every target reached within the joint limits) and ``yaws`` (M, S), S =
    len(:data:`.placement.ARM_SETS`).
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    M, arm = len(xy), problem.arm
    Tt = problem.target_matrices()
    W = pl.wrist_centres(arm, Tt)
    S = len(pl.ARM_SETS)
    X = np.zeros((M, S, problem.model().dx))
    feasible = np.zeros((M, S), dtype=bool)
    yaws = np.zeros((M, S))
    for a, (s, e) in enumerate(pl.ARM_SETS):
        yw = pl.centred_yaw(W, xy[:, 0], xy[:, 1], s) if yaw is None else np.broadcast_to(yaw, (M,)).astype(float)
        base = pl.placement_matrix(xy[:, 0], xy[:, 1], yw, problem.base_z)
        q, reach = pl.closed_form_ik(arm, invert(base)[:, None] @ Tt[None])          # (M, B, 8, 6)
        best, best_margin = None, np.full(M, -np.inf)
        for f in (1, -1):
            k = pl.BRANCH_LABELS.index((s, e, f))
            margin = pl.limit_margin(arm, q[:, :, k]).min(axis=1)
            ok = reach[:, :, k].all(axis=1) & (margin >= 0)
            take = ok & (margin > best_margin)
            best = np.where(take[:, None, None], q[:, :, k], q[:, :, k] if best is None else best)
            best_margin = np.where(take, margin, best_margin)
        feasible[:, a] = np.isfinite(best_margin)
        yaws[:, a] = yw
        X[:, a] = problem.x_vector(np.stack([xy[:, 0], xy[:, 1], yw], axis=1), best)
    return X, feasible, yaws


def quantile_se(values: np.ndarray, p: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Quantile of ``values`` (..., n) along the last axis with its Monte Carlo s.e. (order statistics).

    The s.e. is the half-width of the distribution-free 95 % interval of the quantile
    (order statistics ``n p -+ 1.96 sqrt(n p (1 - p))``) divided by 1.96.
    """
    v = np.sort(values, axis=-1)
    n = v.shape[-1]
    h = 1.96 * math.sqrt(n * p * (1 - p))
    lo, hi = max(0, int(math.floor(n * p - h)) - 1), min(n - 1, int(math.ceil(n * p + h)) - 1)
    return np.quantile(values, p, axis=-1), (v[..., hi] - v[..., lo]) / (2 * 1.96)


def tool_errors(problem: DesignProblem, x: np.ndarray, rng: np.random.Generator, draws: int) -> dict[str, np.ndarray]:
    """Per-target tool errors under ``draws`` joint-zero draws (shared by all targets).

    Returns a dict: ``q95`` and ``q95_se`` (B,) of the tool position error norm (m),
    ``axis_q95`` (B,) of the tool axis angle (rad), and the nominal (delta = 0) position
    and axis errors (B,).
    """
    model = problem.model()
    tools = [f"{t}/tool" for t in problem.target_names]
    Tt = problem.target_matrices()[:, None, None]
    L = model.sample_l(rng, draws)[None]
    O = relative(Tt, model.frame_poses(tools, x[None], L))                  # tool in target frames (B, 1, n)
    pos = np.linalg.norm(O[..., :3, 3], axis=-1).reshape(len(tools), -1)
    axis = np.arccos(np.clip(O[..., 2, 2], -1.0, 1.0)).reshape(len(tools), -1)
    q95, se = quantile_se(pos)
    O0 = relative(Tt, model.frame_poses(tools, x[None], model.l_moments()[0][None, None]))
    return {"q95": q95, "q95_se": se, "axis_q95": np.quantile(axis, 0.95, axis=-1),
            "nominal_position": np.linalg.norm(O0[..., :3, 3], axis=-1).reshape(-1),
            "nominal_axis": np.arccos(np.clip(O0[..., 2, 2], -1.0, 1.0)).reshape(-1)}


def score_placement(problem: DesignProblem, item: Any, rng: np.random.Generator, n_samples: int = 256, draws: int = 0,
                    candidates: Optional[tuple[np.ndarray, np.ndarray, np.ndarray]] = None) -> dict[str, Any]:
    """Solve the inner problem at one placement: the most probable branch set and its log G.

    ``item``: (x, y) (yaw centred per shoulder) or (x, y, yaw) (fixed yaw).  Returns a
    dict: ``feasible``; then ``log_g``, ``log_g_se``, ``ess``, ``x`` (the unknowns),
    ``arm_set`` (shoulder, elbow), ``yaw``, ``log_g_sets`` (every arm set, -inf when
    infeasible), and with ``draws`` the :func:`tool_errors` entries.  ``candidates``:
    this placement's ``(X (S, dx), feasible (S,), yaws (S,))`` from
    :func:`joint_candidates`, when already computed.
    """
    item = tuple(float(v) for v in item)
    if candidates is None:
        yaw = None if len(item) == 2 else np.array([item[2]])
        X, feas, yaws = (a[0] for a in joint_candidates(problem, np.array([item[:2]]), yaw))
    else:
        X, feas, yaws = candidates
    out = {"feasible": bool(feas.any()), "item": item}
    if not out["feasible"]:
        return out
    obj = Objective(problem.model(), rng, n_samples=n_samples, sampler="laplace", arc_model=False)
    est = obj(X[feas], 0.0)
    vals = np.full(len(pl.ARM_SETS), -np.inf)
    vals[feas] = est.log_value
    i = int(np.argmax(vals))
    j = int(np.flatnonzero(feas).tolist().index(i))
    out.update(log_g=float(vals[i]), log_g_se=float(est.log_se[j]), ess=float(est.ess[j]), x=X[i],
               arm_set=pl.ARM_SETS[i], yaw=float(yaws[i]), log_g_sets=vals.tolist(), n_samples=int(est.n))
    if draws:
        out.update(tool_errors(problem, X[i], rng, draws))
    return out


def score_chunk(items: list, seeds: list, problem: DesignProblem, options: dict[str, Any]) -> list[dict[str, Any]]:
    """Worker function of :class:`~bayes_cad_ros.distributed.CandidatePool`: one result per placement.

    The nominal IK of the whole chunk is one batched call (it is deterministic); each
    placement's Monte Carlo uses its own seed.
    """
    items = [tuple(float(v) for v in it) for it in items]
    cands: list[Optional[tuple[np.ndarray, np.ndarray, np.ndarray]]] = [None] * len(items)
    for fixed in (False, True):
        idx = [k for k, it in enumerate(items) if (len(it) == 3) == fixed]
        if idx:
            xy = np.array([items[k][:2] for k in idx])
            X, feas, yaws = joint_candidates(problem, xy, np.array([items[k][2] for k in idx]) if fixed else None)
            for m, k in enumerate(idx):
                cands[k] = (X[m], feas[m], yaws[m])
    return [score_placement(problem, it, np.random.default_rng(s), candidates=c, **options)
            for it, s, c in zip(items, seeds, cands)]


# ---------------------------------------------------------------------- comparison placements
def manipulability_placement(problem: DesignProblem, grid: int = 41, zooms: int = 3
                             ) -> tuple[tuple[float, float, float], float]:
    """Return the placement that maximises the smallest Yoshikawa manipulability over the targets.

    What manipulability-scored placement tools pick: the score of a placement is the best
    arm set's smallest manipulability over the targets (joint limits respected).  A grid
    search over (base_x, base_y), then ``zooms`` finer 9 x 9 grids spanning two cells
    around the best point (the score is deterministic and cheap, so no Monte Carlo).  The
    yaw is centred like the design's (manipulability does not depend on it either).
    Returns ((x, y, yaw), score).
    """
    lo = np.array([problem.bounds["base_x"][0], problem.bounds["base_y"][0]])
    hi = np.array([problem.bounds["base_x"][1], problem.bounds["base_y"][1]])
    best, best_score, step = None, -np.inf, (hi - lo) / (grid - 1)
    centre, n = 0.5 * (lo + hi), grid
    for _ in range(zooms + 1):
        axes = [np.clip(np.linspace(centre[i] - step[i] * (n - 1) / 2, centre[i] + step[i] * (n - 1) / 2, n), lo[i], hi[i])
                for i in range(2)]
        gx, gy = np.meshgrid(*axes, indexing="ij")
        xy = np.unique(np.stack([gx.ravel(), gy.ravel()], axis=1), axis=0)
        score, _ = _manipulability_scores(problem, xy)
        k = int(np.argmax(score))
        if score[k] > best_score:
            best, best_score = xy[k], float(score[k])
        if best is None:
            raise ValueError(f"design {problem.name!r}: no placement in the bounds reaches every target")
        centre, step, n = best, step / 4.0, 9
    assert best is not None
    s, yaw = _manipulability_scores(problem, best[None])
    return (float(best[0]), float(best[1]), float(yaw[0])), float(s[0])


def _manipulability_scores(problem: DesignProblem, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best arm set's smallest manipulability (M,) over targets and its yaw (M,)."""
    X, feas, yaws = joint_candidates(problem, xy)
    M = feas.shape[0]
    w = pl.manipulability(problem.arm, problem.split(X)[1]).min(axis=-1)            # (M, S)
    score = np.where(feas, w, -np.inf)
    k = np.argmax(score, axis=1)
    return score[np.arange(M), k], yaws[np.arange(M), k]


def person_placement(problem: DesignProblem, distance: float = 0.6) -> tuple[float, float, float]:
    """Return a person's choice: centred in front of the hub, ``distance`` away on the floor, facing it."""
    c = np.asarray(problem.hub.get("centre", np.mean([v[:3] for _, v in problem.targets], axis=0)), dtype=float)
    n = np.asarray(problem.hub.get("normal", [-1.0, 0.0, 0.0]), dtype=float)
    p = c[:2] + distance * n[:2] / np.linalg.norm(n[:2])
    return float(p[0]), float(p[1]), float(math.atan2(-n[1], -n[0]))


# ---------------------------------------------------------------------- the design
@dataclass
class DesignOptions:
    """Options of :func:`design` (sample sizes, optimiser, comparisons)."""

    n_samples: int = 256            # Monte Carlo samples of log G per candidate (heat map, optimiser)
    n_final: int = 2048             # ... for the finalists and the judged placements
    draws: int = 10000              # joint-zero draws of the judged placements' 95 % errors
    map_draws: int = 2000           # ... of each heat-map cell
    population: int = 40            # optimiser: candidates per generation
    generations: int = 8
    n_growth: int = 4               # optimiser: samples at the last generation / n_samples
    elites: int = 10
    polish: int = 2                 # zoom grids around the best finalist (0: none)
    finalists: int = 5              # best distinct candidates re-evaluated with n_final samples
    manipulability_grid: int = 41
    person_distance: float = 0.6
    chunk_size: int = 0             # candidates per Dask task (0: about eight tasks per worker)

    def validate(self) -> "DesignOptions":
        """Raise ValueError naming the first bad option."""
        for f in fields(self):
            v = getattr(self, f.name)
            low = 0 if f.name in ("chunk_size", "polish") else 1
            if f.name == "person_distance":
                if not (isinstance(v, (int, float)) and v > 0):
                    raise ValueError(f"design.person_distance: expected a positive number, got {v!r}")
            elif not isinstance(v, int) or v < low:
                raise ValueError(f"design.{f.name}: expected an integer >= {low}, got {v!r}")
        if self.elites > self.population:
            raise ValueError("design.elites: must not exceed design.population")
        return self


class DesignResult(dict):
    """Result of :func:`design` (a dict with attribute access); :meth:`as_dict` is the JSON document.

    Keys: ``problem``, ``success``, ``message``, ``seed``, ``strategy``, ``placement``
    (base_x, base_y, base_yaw, yaw_interval), ``chosen``, ``manipulability``, ``person``
    (each judged by the same evaluator: log G with its s.e., joints per target, per-target
    95 % tool position error with s.e., the worst target, nominal errors, limits),
    ``ratios``, ``heat_map``, ``optimiser``, ``agreement``, ``acceptance``, ``yaw_check``,
    ``timings``, ``pool``, ``options``, ``warnings``.
    """

    __getattr__ = dict.__getitem__

    def as_dict(self) -> dict[str, Any]:
        """Return the JSON-safe document (NaN and infinities as null)."""
        return _json_safe(dict(self))


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.ndarray):
        return _json_safe(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(float(v)) else None
    return v


def _optimise(pool: Any, problem: DesignProblem, opt: "DesignOptions", seed: int, progress: Progress
              ) -> tuple[np.ndarray, np.ndarray, int, list[dict[str, Any]]]:
    """Cross-entropy search over (base_x, base_y); each generation goes to the pool.

    Generation 0 is uniform over the box; each next one keeps the ``elites`` best of the
    last (re-evaluated with fresh seeds, so a lucky Monte Carlo value does not survive)
    and draws the rest from a Gaussian fitted to them.  The samples per log G grow
    geometrically from ``n_samples`` to ``n_growth`` times it at the last generation: near
    the optimum log G changes by ~0.1 per cm, comparable to its noise at N = 256.
    Returns the last generation's (points (P, 2), log G (P,)), the evaluation count and
    the history.
    """
    from ..distributed import stage_key
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stage_key("optimiser"),)))
    lo = np.array([problem.bounds["base_x"][0], problem.bounds["base_y"][0]])
    hi = np.array([problem.bounds["base_x"][1], problem.bounds["base_y"][1]])
    pts = lo + (hi - lo) * rng.random((opt.population, 2))
    history, count, G = [], 0, opt.generations
    for g in range(G):
        n = int(round(opt.n_samples * opt.n_growth ** (g / max(1, G - 1))))
        res = pool.map(score_chunk, [tuple(p) for p in pts], seed, f"optimise/{g}",
                       args=(problem, {"n_samples": n}), chunk_size=opt.chunk_size or None,
                       progress=_stage_progress(progress, f"optimise {g + 1}/{G}"))
        count += len(pts)
        v = np.array([r["log_g"] if r["feasible"] else -np.inf for r in res])
        if g == G - 1:
            break
        elite = np.argsort(-v, kind="stable")[:opt.elites]
        elite = elite[np.isfinite(v[elite])]
        if len(elite) < 2:
            pts = lo + (hi - lo) * rng.random((opt.population, 2))
            continue
        E = pts[elite]
        mean = E.mean(axis=0)
        cov = np.cov(E.T) + np.diag((1e-3 * (hi - lo)) ** 2)
        history.append({"generation": g, "n_samples": n, "best_log_g": float(v[elite[0]]), "mean": mean.tolist(),
                        "std": np.sqrt(np.diag(cov)).tolist()})
        fresh = np.clip(rng.multivariate_normal(mean, cov, size=opt.population - len(elite)), lo, hi)
        pts = np.concatenate([E, fresh])
    return pts, v, count, history


def _polish(pool: Any, problem: DesignProblem, opt: "DesignOptions", seed: int, start: np.ndarray, value: float,
            scale: Any, progress: Progress) -> tuple[np.ndarray, float, int]:
    """Zoom grids (5 x 5) around the best finalist at ``n_final`` samples; the half-width shrinks by 3.

    The optimum sits where the arm folds closest to the hub, beside placements it cannot
    reach at all (log G falls off a cliff there): the cross-entropy mean is pulled away
    from such a wall; a local grid is not.  Returns (point, log G, evaluations).
    """
    lo = np.array([problem.bounds["base_x"][0], problem.bounds["base_y"][0]])
    hi = np.array([problem.bounds["base_x"][1], problem.bounds["base_y"][1]])
    best, best_v, count = np.asarray(start, dtype=float), float(value), 0
    half = np.clip(2.0 * np.asarray(scale, dtype=float), 0.01, 0.03)
    for r in range(opt.polish):
        gx, gy = np.meshgrid(*(np.linspace(best[i] - half[i], best[i] + half[i], 5) for i in range(2)), indexing="ij")
        pts = np.unique(np.clip(np.stack([gx.ravel(), gy.ravel()], axis=1), lo, hi), axis=0)
        res = pool.map(score_chunk, [tuple(p) for p in pts], seed, f"polish/{r}",
                       args=(problem, {"n_samples": opt.n_final}), chunk_size=opt.chunk_size or None,
                       progress=_stage_progress(progress, f"polish {r + 1}/{opt.polish}"))
        count += len(pts)
        v = np.array([x["log_g"] if x["feasible"] else -np.inf for x in res])
        k = int(np.argmax(v))
        if v[k] > best_v:
            best, best_v = pts[k], float(v[k])
        half = half / 3.0
    return best, best_v, count


def _stage_progress(progress: Progress, stage: str) -> Optional[Callable[[int, int], None]]:
    if progress is None:
        return None
    return lambda done, total: progress(stage, done, total)


def _finalists(points: np.ndarray, values: np.ndarray, k: int, min_dist: float = 1e-3) -> list[int]:
    """Return the indices of the k best distinct (farther apart than ``min_dist``) finite candidates."""
    out: list[int] = []
    for i in np.argsort(-values, kind="stable"):
        if not np.isfinite(values[i]) or len(out) >= k:
            break
        if all(np.max(np.abs(points[i] - points[j])) > min_dist for j in out):
            out.append(int(i))
    return out


def _heat_map(pool: Any, problem: DesignProblem, grid: int, opt: "DesignOptions", seed: int, progress: Progress
              ) -> dict[str, Any]:
    """Worst-target 95 % error and log G over a grid x grid of (base_x, base_y) cell centres."""
    (x0, x1), (y0, y1) = problem.bounds["base_x"], problem.bounds["base_y"]
    xs, ys = np.linspace(x0, x1, grid), np.linspace(y0, y1, grid)
    items = [(x, y) for x in xs for y in ys]
    options = {"n_samples": opt.n_samples, "draws": opt.map_draws}
    res = pool.map(score_chunk, items, seed, "heat_map", args=(problem, options),
                   chunk_size=opt.chunk_size or None, progress=_stage_progress(progress, "heat map"))
    worst = np.full(len(items), np.nan)
    log_g = np.full(len(items), -np.inf)
    se = np.full(len(items), np.nan)
    yaw = np.full(len(items), np.nan)
    arm_set = np.full(len(items), -1)
    for i, r in enumerate(res):
        if r["feasible"]:
            worst[i], log_g[i], se[i], yaw[i] = np.max(r["q95"]), r["log_g"], r["log_g_se"], r["yaw"]
            arm_set[i] = pl.ARM_SETS.index(tuple(r["arm_set"]))
    shape = (grid, grid)
    out = {"base_x": xs, "base_y": ys, "worst_error_95": worst.reshape(shape), "log_g": log_g.reshape(shape),
           "log_g_se": se.reshape(shape), "yaw": yaw.reshape(shape), "arm_set": arm_set.reshape(shape),
           "arm_sets": [list(a) for a in pl.ARM_SETS], "draws": opt.map_draws, "n_samples": opt.n_samples,
           "layout": "[i][j] = cell (base_x[i], base_y[j]); NaN / -inf where no arm set reaches every target"}
    if np.isfinite(log_g).any():
        out["best_cell_log_g"] = [int(v) for v in np.unravel_index(int(np.argmax(log_g)), shape)]
        out["best_cell_error"] = [int(v) for v in np.unravel_index(int(np.nanargmin(worst)), shape)]
    return out


def _summary(problem: DesignProblem, r: dict[str, Any]) -> dict[str, Any]:
    """Summarise a judged placement as a JSON-ready dict (``r`` from :func:`score_placement` with draws)."""
    if not r["feasible"]:
        return {"feasible": False, "placement": list(r["item"])}
    p, q = problem.split(r["x"])
    names = problem.target_names
    worst = int(np.argmax(r["q95"]))
    lim = np.array([j.limits for j in problem.arm.joints])
    tol_p, tol_a = _tolerances(problem)
    nominal = bool(np.all(r["nominal_position"] < tol_p) and np.all(r["nominal_axis"] < tol_a))
    within = bool(np.all((q >= lim[:, 0]) & (q <= lim[:, 1])))
    return {"feasible": True, "placement": {n: float(v) for n, v in zip(PLACEMENT, p)},
            "arm_set": {"shoulder": int(r["arm_set"][0]), "elbow": int(r["arm_set"][1])},
            "log_g": r["log_g"], "log_g_se": r["log_g_se"], "ess": r["ess"], "n_samples": r["n_samples"],
            "joints": {t: {j.name: float(v) for j, v in zip(problem.arm.joints, qt)} for t, qt in zip(names, q)},
            "per_target": [{"target": t, "error_95_m": float(r["q95"][k]), "error_95_se_m": float(r["q95_se"][k]),
                            "axis_95_rad": float(r["axis_q95"][k]), "nominal_position_m": float(r["nominal_position"][k]),
                            "nominal_axis_rad": float(r["nominal_axis"][k])} for k, t in enumerate(names)],
            "worst": {"target": names[worst], "error_95_m": float(r["q95"][worst]),
                      "error_95_se_m": float(r["q95_se"][worst])},
            "nominal_met": nominal, "joints_within_limits": within,
            "joint_limit_margin_rad": float(pl.limit_margin(problem.arm, q).min())}


def _tolerances(problem: DesignProblem) -> tuple[float, float]:
    """Nominal tolerances: one standard deviation of the position and axis-tilt laws."""
    sd = {p: math.sqrt(float(np.max(problem.task_laws[p].moments()[1]))) for p in ("tx", "ty", "tz", "rx", "ry")}
    return max(sd["tx"], sd["ty"], sd["tz"]), max(sd["rx"], sd["ry"])


def _yaw_interval(problem: DesignProblem, summary: dict[str, Any]) -> list[float]:
    """Yaws that keep every target's joint 1 within its limits (log G is the same over it)."""
    lo, hi = problem.arm.joints[0].limits
    q1 = np.array([list(v.values())[0] for v in summary["joints"].values()])
    yaw = summary["placement"]["base_yaw"]
    return [float(yaw + q1.max() - hi), float(yaw + q1.min() - lo)]


def _mirror_symmetric(problem: DesignProblem) -> bool:
    """Tell whether the targets and the base_y bounds are symmetric under y -> -y (mirror optima)."""
    T = problem.target_matrices()
    p = T[:, :3, 3]
    m = p * np.array([1.0, -1.0, 1.0])
    same = all(np.min(np.linalg.norm(p - mi, axis=1)) < 1e-9 for mi in m)
    lo, hi = problem.bounds["base_y"]
    return bool(same and abs(lo + hi) < 1e-12 and np.allclose(T[:, 1, 2], 0.0))


def _agreement(problem: DesignProblem, heat: dict[str, Any], placement: tuple[float, float]) -> dict[str, Any]:
    """Where the optimiser's placement falls on the heat map, against its best cells."""
    if "best_cell_log_g" not in heat:
        return {"within_one_cell": False, "reason": "no feasible cell"}
    xs, ys = heat["base_x"], heat["base_y"]
    cell = [int(np.argmin(np.abs(xs - placement[0]))), int(np.argmin(np.abs(ys - placement[1])))]
    sym = _mirror_symmetric(problem)
    out: dict[str, Any] = {"optimiser_cell": cell, "mirror_symmetric": sym}
    for key in ("best_cell_log_g", "best_cell_error"):
        best = heat[key]
        d = max(abs(cell[0] - best[0]), abs(cell[1] - best[1]))
        if sym:                       # the mirror image of the best cell is an equally good optimum
            d = min(d, max(abs(cell[0] - best[0]), abs(cell[1] - (len(ys) - 1 - best[1]))))
        out[key.replace("best_cell", "cells_from_best")] = int(d)
    out["within_one_cell"] = out["cells_from_best_log_g"] <= 1
    return out


def _yaw_check(problem: DesignProblem, summary: dict[str, Any], seed: int, n_samples: int,
               offsets: tuple[float, ...] = (-1.0, -0.5, 0.5, 1.0)) -> dict[str, Any]:
    """Evaluate log G with the base yaw turned by each offset and every joint 1 turned back (one sample set).

    Offsets outside the flat interval (a joint 1 would leave its limits) are skipped.
    The values agree to rounding: the yaw is only a joint-1 shift.
    """
    from ..distributed import stage_key
    p = summary["placement"]
    lo, hi = summary["yaw_interval"]
    x = problem.x_vector([p[n] for n in PLACEMENT], [list(v.values()) for v in summary["joints"].values()])
    ip, iq = problem.layout()
    offs = [d for d in (0.0,) + tuple(offsets) if lo <= p["base_yaw"] + d <= hi]
    X = np.repeat(x[None], len(offs), axis=0)
    for k, d in enumerate(offs):
        X[k, ip[2]] += d
        X[k, iq[:, 0]] -= d
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stage_key("yaw_check"),)))
    v = Objective(problem.model(), rng, n_samples=n_samples, sampler="laplace", arc_model=False)(X, 0.0).log_value
    return {"offsets_rad": offs, "log_g": v.tolist(), "max_change": float(np.max(np.abs(v - v[0])))}


def design(problem: DesignProblem, grid: int = 15, workers: Optional[int] = None, scheduler: Optional[str] = None,
           seed: int = 0, progress: Optional[Callable[[str, int, int], None]] = None,
           options: Optional[DesignOptions] = None, pool: Any = None) -> DesignResult:
    """Design the placement: heat map, optimiser, finalists, comparison placements.

    Parameters
    ----------
    problem : DesignProblem
    grid : int
        Heat-map cells per axis (grid x grid over base_x, base_y).
    workers, scheduler
        Where candidates are evaluated (see :class:`~bayes_cad_ros.distributed.CandidatePool`):
        K LocalCluster processes (None: one per core), 0 in this process, or a Dask scheduler
        address.
    seed : int
        Every random stream derives from it (per candidate: same answer for any worker count).
    progress : callable, optional
        ``progress(stage, done, total)`` as candidate chunks finish.
    options : DesignOptions, optional
    pool : CandidatePool, optional
        An open pool to reuse (then ``workers``/``scheduler`` are ignored and it stays open).

    Returns
    -------
    DesignResult
    """
    from ..distributed import CandidatePool
    opt = (options or DesignOptions()).validate()
    if not isinstance(grid, int) or grid < 2:
        raise ValueError(f"design: grid must be an integer >= 2, got {grid!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"design: seed must be an integer >= 0, got {seed!r}")
    t0 = time.perf_counter()
    own = pool is None
    pool = pool if pool is not None else CandidatePool(workers, scheduler)
    timings = {"pool_start": time.perf_counter() - t0}
    try:
        out = _run_design(pool, problem, grid, opt, seed, progress, timings)
        out["pool"] = {"kind": pool.kind, "workers": pool.n_workers}
    finally:
        if own:
            pool.close()
    timings["total"] = time.perf_counter() - t0
    out["timings"] = timings
    return out


def _timed(timings: dict[str, float], name: str, fn: Callable, *args: Any) -> Any:
    t = time.perf_counter()
    value = fn(*args)
    timings[name] = time.perf_counter() - t
    return value


def _run_design(pool: Any, problem: DesignProblem, grid: int, opt: "DesignOptions", seed: int, progress: Progress,
                timings: dict[str, float]) -> "DesignResult":
    heat = _timed(timings, "heat_map", _heat_map, pool, problem, grid, opt, seed, progress)
    P, V, count, history = _timed(timings, "optimiser", _optimise, pool, problem, opt, seed, progress)
    base = {"problem": problem.name, "seed": seed, "strategy": "nested: outer placement (base_x, base_y), "
            "inner most-precise IK branch set at that placement, both on the whole graph's log G",
            "heat_map": heat, "options": {f.name: getattr(opt, f.name) for f in fields(opt)}, "warnings": []}
    fin = _finalists(P, V, opt.finalists)
    if not fin:
        return DesignResult(base, success=False, message="no candidate placement reaches every target within the "
                            "joint limits")
    t = time.perf_counter()
    res = pool.map(score_chunk, [tuple(P[i]) for i in fin], seed, "finalists", args=(problem, {"n_samples": opt.n_final}),
                   progress=_stage_progress(progress, "finalists"))
    k = int(np.argmax([r["log_g"] for r in res]))
    scale = history[-1]["std"] if history else [0.01, 0.01]
    xy, xy_log_g, n_polish = _polish(pool, problem, opt, seed, P[fin[k]], res[k]["log_g"], scale, progress)
    manip, manip_score = manipulability_placement(problem, opt.manipulability_grid)
    person = person_placement(problem, opt.person_distance)
    judged = pool.map(score_chunk, [tuple(xy), manip[:2], person], seed, "judge",
                      args=(problem, {"n_samples": opt.n_final, "draws": opt.draws}),
                      progress=_stage_progress(progress, "judge"))
    timings["finalists_polish_judge"] = time.perf_counter() - t
    chosen, m_sum, p_sum = (_summary(problem, r) for r in judged)
    m_sum["min_manipulability"] = manip_score
    base["optimiser"] = {"method": "cross-entropy over (base_x, base_y), elites re-evaluated, growing N",
                         "evaluations": count, "polish_evaluations": n_polish,
                         "polished": {"base_x": float(xy[0]), "base_y": float(xy[1]), "log_g": xy_log_g},
                         "history": history, "finalists": [{"base_x": float(P[i][0]), "base_y": float(P[i][1]),
                                                            "log_g": r["log_g"], "log_g_se": r["log_g_se"]}
                                                           for i, r in zip(fin, res)]}
    return _assemble(problem, base, chosen, m_sum, p_sum, seed, opt)


def _assemble(problem: DesignProblem, base: dict[str, Any], chosen: dict[str, Any], manip: dict[str, Any],
              person: dict[str, Any], seed: int, opt: "DesignOptions") -> "DesignResult":
    """Add the comparisons, ratios, acceptance figures and checks to the result."""
    out = DesignResult(base, chosen=chosen, manipulability=manip, person=person)
    if not chosen["feasible"]:
        out.update(success=False, message="the chosen placement does not reach every target")
        return out
    chosen["yaw_interval"] = _yaw_interval(problem, chosen)
    out["placement"] = dict(chosen["placement"], yaw_interval=chosen["yaw_interval"])
    out["yaw_check"] = _yaw_check(problem, chosen, seed, opt.n_samples)
    pc = chosen["placement"]
    out["agreement"] = _agreement(problem, base["heat_map"], (pc["base_x"], pc["base_y"]))
    wc, sc = chosen["worst"]["error_95_m"], chosen["worst"]["error_95_se_m"]
    ratios: dict[str, float] = {}
    acc: dict[str, Any] = {}
    for name, other in (("manipulability", manip), ("person", person)):
        if not other["feasible"]:
            continue
        wo, so = other["worst"]["error_95_m"], other["worst"]["error_95_se_m"]
        ratios[f"chosen/{name}"] = wc / wo
        acc[f"lower_than_{name}"] = {"difference_m": wo - wc, "chosen_se_m": sc, "difference_se_m": math.hypot(sc, so),
                                     "holds": bool(wo - wc > math.hypot(sc, so))}
    acc["ratio_manipulability_at_most_0.7"] = bool(ratios.get("chosen/manipulability", np.inf) <= 0.7)
    acc["heat_map_agrees"] = bool(out["agreement"]["within_one_cell"])
    acc["nominal_and_within_limits"] = bool(chosen["nominal_met"] and chosen["joints_within_limits"])
    out.update(ratios=ratios, acceptance=acc)
    for name, s in (("chosen", chosen), ("manipulability", manip), ("person", person)):
        if s["feasible"] and s["ess"] < 30:
            out["warnings"].append(f"{name}: Monte Carlo ESS {s['ess']:.1f} at its log G: the value is unreliable")
    ok = acc["nominal_and_within_limits"]
    out.update(success=ok, message="ok" if ok else "the chosen joints miss a target nominally or leave the limits")
    return out
