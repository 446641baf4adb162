"""Where to touch next: expected posterior after one more contact, ranked candidates, stop rule.

The scorer works on a Gaussian over the state ``z = (X, L)``, the unknowns and the free
variables (an arm's joint zeros): the Laplace approximation of the posterior at the
solver's MAP, with the free variables at their conditional mode given it, the contacts
already in the graph linearised there (their laws' variances) and the priors' variances.
A candidate touch measures a distance ``h(X, L)`` with the contact law's variance ``r``;
with its Jacobian ``g`` the expected posterior covariance after it is the rank-one update

    Sigma' = Sigma - Sigma g g^T Sigma / (r + g^T Sigma g),

which does not depend on the value the touch will read (exact for a linear-Gaussian
model).  From it: each target quantity's expected std, the expected information gain
``1/2 log det(W Sigma W^T) / det(W Sigma' W^T)`` on the target ``W z``, and the score
(default: the sum over the target quantities of ``log(std / std')``).

Why not the solver's X covariance with the free variables conditioned on it: the floors
below hinge on motions no touch can see (the box turning about the arm base with joint 1)
being exactly as uncertain as the joint-zero prior makes them, and a sampled covariance
(a few hundred draws) is not consistent with that to the precision 10 000 touches resolve
(it put the position floor at 3.1 mm instead of 3.5 mm).  The posterior samples serve
where their non-Gaussian spread matters: whether each touch lands on its artefact, and
how far back its stand-off must start (:func:`landing`).  Reported stds are the solver's
current ones times the model's expected ratios (:class:`Display`).

**Floors.**  However many touches of this kind are taken, directions of ``z`` that no
candidate's Jacobian spans stay as uncertain as they are now.  The floor of a quantity is
its std after ``floor_touches`` (10 000) more touches spread over the candidates; its
cause is read by conditioning on the free variables (if knowing the arm's joint zeros
removes most of the floor, the arm must be calibrated first).

Entry point: :func:`suggest` (graph + how it is touched, the current SolveResult) ->
:class:`SuggestResult` with ``as_dict()`` (JSON: approach poses as position + quaternion
``x y z w`` in the root frame, REP 103, joint configurations, expected stds, stop rule).
"""

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..core.model import Model
from . import candidates as cd

POINT_KINDS = {"point_on_face": "face", "point_on_sphere": "sphere", "point_on_cylinder": "cylinder"}
FD_STEP = 1e-6
CRITERIA = ("excess", "std", "information")
EXCESS_EPS = 0.2        # 'excess': variance within (0.2 floor)^2 of the floor counts as done


# ---------------------------------------------------------------------- problem description
@dataclass
class TouchSetup:
    """How a scene is touched: the arm, the graph's variables of its joint zeros, the contact law."""

    arm: Any                         # SerialChain (nominal geometry; joint limits)
    zero_vars: list                  # variables of the arm's joint zeros, in joint order: free (L) or unknown (X)
    law: Any                         # law of a new contact's distance (its variance is used)
    options: cd.CandidateOptions = field(default_factory=cd.CandidateOptions)
    artefacts: Optional[list] = None           # touchable entity names (None: every face, sphere, cylinder)
    ik_starts: Optional[list] = None           # IK start configurations (joint 1 turned towards the target)
    kind_laws: Optional[dict] = None           # artefact kind -> law, where kinds take different laws
    tip_chain: Optional[Any] = None            # the arm's chain when its kinematics are expressions of unknowns
    x_names: Optional[list] = None             # ... and the unknowns' names (self-calibration)

    @property
    def noise_var(self) -> float:
        """Variance of one contact's distance."""
        return float(self.law.moments()[1])

    def noise_vars(self, kinds: list) -> np.ndarray:
        """Variance of one contact's distance on artefacts of each kind: (C,)."""
        laws = self.kind_laws or {}
        return np.array([float(laws[k].moments()[1]) if k in laws else self.noise_var for k in kinds])

    def tips(self, q: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Return the symbolic chain's tool tips, shape (..., P, 3), at readings q (..., n) and unknowns X (P, dx)."""
        assert self.tip_chain is not None and self.x_names is not None
        values = {n: X[:, j] for j, n in enumerate(self.x_names)}
        return self.tip_chain.fk(np.asarray(q)[..., None, :], values=values)[..., :3, 3]


@dataclass
class TouchProblem:
    """A built graph (the contacts so far) and how it is touched."""

    graph: Any                       # KinematicGraph
    setup: TouchSetup


def calibration_problem(contacts: Sequence[Any], prior_box: Any = None,
                        options: Optional[cd.CandidateOptions] = None) -> "TouchProblem":
    """Return the paper's box calibration (problems/calibration.py) as a TouchProblem."""
    from ..core.distributions import HalfGaussian
    from . import calibration as cal
    arm = cal.calibration_arm()
    opt = options or cd.CandidateOptions(floor_z=0.0)
    setup = TouchSetup(arm=arm, zero_vars=[f"{n}_zero" for n in arm.joint_names], law=HalfGaussian(cal.SIGMA_C),
                       options=opt, artefacts=list(cal.FACES), ik_starts=RX90_STARTS)
    return TouchProblem(cal.build_graph(contacts, prior_box=prior_box, arm=arm), setup)


# elbow-up, wrist-down configurations of the RX90 (joint 1 is turned towards each target)
RX90_STARTS = [[0.0, 0.3, 0.6, 0.0, 0.8, 0.0], [0.0, -0.3, 1.2, 0.0, 0.5, 0.0], [0.0, 0.6, 0.2, 0.0, 1.3, 0.0]]


# ---------------------------------------------------------------------- the Gaussian state
@dataclass
class LinearState:
    """Gaussian over ``z = (X, L)`` at the linearisation point ``mean``."""

    names: list
    units: list
    dx: int
    mean: np.ndarray                 # (d,) MAP of X, conditional mode of L given it
    cov: np.ndarray                  # (d, d)
    groups: dict                     # label -> indices of free variables (e.g. the arm's joint zeros)
    n_contacts: int = 0
    reported_std: Optional[np.ndarray] = None  # (dx,) the solver's posterior std (anchors the expected stds)

    @property
    def d(self) -> int:
        """Dimension of the state."""
        return len(self.names)


def _contact_links(graph: Any) -> list[tuple[Any, str, Any, Any]]:
    """Relation links between a touchable artefact (parent) and a point (child): the contacts so far."""
    out: list[tuple[Any, str, Any, Any]] = []
    for lk in graph.links.values():
        rel = lk.relation
        kind = POINT_KINDS.get(str(getattr(rel, "kind", "")))
        if kind is not None:
            out.append((lk, kind, graph.frames[lk.parent], rel.laws()[0]))
    return out


def distance_feature(kind: str, T: np.ndarray, p: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """Signed distance of root-frame points ``p`` (..., 3) to artefacts with poses T (..., 4, 4)."""
    d = p - T[..., :3, 3]
    loc = np.einsum("...ji,...j->...i", T[..., :3, :3], d)
    if kind == "face":
        return loc[..., 2]
    if kind == "sphere":
        return np.linalg.norm(loc, axis=-1) - dims[..., 0]
    return np.hypot(loc[..., 0], loc[..., 1]) - dims[..., 0]


def _entity_dims(kind: str, entity: Any, X: np.ndarray, x_index: Mapping[str, int]) -> np.ndarray:
    """Radius (and length) of an entity at X (P, dx): (P, m); faces (P, 0)."""
    if kind == "face":
        return np.zeros((X.shape[0], 0))
    return cd.artefact_geometry(cd.Artefact(entity.name, kind, entity, ""), X, x_index)


def _existing_features(model: Model, links: list, X: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Distance features of the existing contacts: X (P, dx), L (N, dl) -> (K, P, N)."""
    T = cd.frame_poses(model, [lk.parent for lk, *_ in links] + [lk.child for lk, *_ in links], X, L)
    K = len(links)
    out = []
    for k, (lk, kind, ent, _) in enumerate(links):
        dims = _entity_dims(kind, ent, X, model.x_index)[:, None, :]
        out.append(distance_feature(kind, T[k], T[K + k][..., :3, 3], dims))
    return np.stack(out)


def _central(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, h: float = FD_STEP) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobian of a batched f: rows (2d+1, d) -> (K, 2d+1); returns f0 (K,), J (K, d)."""
    d = len(x0)
    E = np.concatenate([np.zeros((1, d)), h * np.eye(d), -h * np.eye(d)])
    v = f(x0[None] + E)
    return v[:, 0], (v[:, 1:d + 1] - v[:, d + 1:]) / (2 * h)


def contact_jacobians(model: Model, links: list, x: np.ndarray, l0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features, Jacobians in X (K, dx) and L (K, dl) of the existing contacts at (x, l0)."""
    f0, Jx = _central(lambda Xs: _existing_features(model, links, Xs, l0[None])[:, :, 0], x)
    if model.dl:
        _, Jl = _central(lambda Ls: _existing_features(model, links, x[None], Ls)[:, 0, :], l0)
    else:
        Jl = np.zeros((len(links), 0))
    return f0, Jx, Jl


def linear_state(problem: "TouchProblem", posterior: Any, model: Model, gn_steps: int = 2) -> "LinearState":
    """Build the Gaussian state: Laplace over (X, L) from the graph's contacts, at the solver's MAP.

    The free variables are set to their conditional mode given the MAP (Gauss-Newton on
    the contacts and their prior); the precision is that of the contacts (their laws'
    variances) plus the priors' variances.
    """
    names = list(posterior.names)
    if names != list(model.x_names):
        raise ValueError(f"the posterior's unknowns {names} are not the graph's {list(model.x_names)}")
    x = np.asarray(posterior.x, dtype=float)
    dx, dl = model.dx, model.dl
    m_l, v_l = model.l_moments() if dl else (np.zeros(0), np.zeros(0))
    v_x = np.array([float(v.prior.moments()[1]) for v in model.x_vars])
    links = _contact_links(problem.graph)
    l_hat = m_l.copy()
    J, r = np.zeros((0, dx + dl)), np.ones(0)
    if links:
        mu = np.array([float(law.moments()[0]) for *_, law in links])
        r = np.array([float(law.moments()[1]) for *_, law in links])
        for step in range(gn_steps + 1):        # conditional mode of L given the MAP (Gauss-Newton)
            f0, Jx, Jl = contact_jacobians(model, links, x, l_hat)
            J = np.hstack([Jx, Jl])
            if step == gn_steps or not dl:
                break
            H = Jl.T @ (Jl / r[:, None]) + np.diag(1.0 / v_l)
            l_hat = l_hat + np.linalg.solve(H, Jl.T @ ((mu - f0) / r) - (l_hat - m_l) / v_l)
    P = J.T @ (J / r[:, None]) + np.diag(1.0 / np.concatenate([v_x, v_l]))
    cov = np.linalg.inv(P)
    units = [v.unit for v in model.x_vars] + [v.unit for v in model.l_vars]
    return LinearState(names + list(model.l_names), units, dx, np.concatenate([x, l_hat]), 0.5 * (cov + cov.T),
                       _free_groups(problem.setup, model), len(links),
                       reported_std=np.asarray(posterior.std, dtype=float))


def zero_columns(setup: TouchSetup, model: Model) -> list[int]:
    """State indices of the arm's joint zeros (unknowns first in the state, then free variables)."""
    cols = []
    for v in setup.zero_vars:
        if v in model.x_index:
            cols.append(model.x_index[v])
        elif v in model.l_index:
            cols.append(model.dx + model.l_index[v])
        else:
            raise KeyError(f"touch setup: joint-zero variable {v!r} is neither an unknown nor a free variable "
                           "of the graph")
    return cols


def _free_groups(setup: TouchSetup, model: Model) -> dict[str, list[int]]:
    """Label -> state indices of the free variables (the arm's joint zeros; the rest)."""
    zero = [model.dx + model.l_index[v] for v in setup.zero_vars if v in model.l_index]
    rest = [model.dx + i for i, n in enumerate(model.l_names) if model.dx + i not in zero]
    groups = {}
    if zero:
        groups[f"the joint-zero uncertainty of arm {setup.arm.name!r}"] = zero
    if rest:
        groups["the other free variables"] = rest
    return groups


# ---------------------------------------------------------------------- candidate Jacobians
def candidate_jacobians(problem: "TouchProblem", model: Model, state: "LinearState", cand: cd.Candidates) -> np.ndarray:
    """Jacobian G (C, d) of each candidate's distance in the state, at the state's mean."""
    arts = cand.artefacts
    x = state.mean[:state.dx]
    G = np.zeros((len(cand), state.d))
    for i, art in enumerate(arts):
        rows = np.flatnonzero(cand.artefact == i)
        if not len(rows):
            continue
        cols = zero_columns(problem.setup, model)
        delta = state.mean[cols] if cols else None
        # linearise where the touch lands given the joint zeros' current mode, so that
        # motions no touch can see (the box turning with joint 1) stay exactly invisible
        p, _, Jp, _, _, _ = cd.tip_jacobian(problem.setup.arm, cand.q_contact[rows], delta)

        q_rows = cand.q_contact[rows]

        def f(Xs: np.ndarray, art: cd.Artefact = art, p: np.ndarray = p, q_rows: np.ndarray = q_rows) -> np.ndarray:
            T = cd.frame_poses(model, [art.name], Xs)[0, :, 0]                 # (P, 4, 4)
            dims = _entity_dims(art.kind, art.entity, Xs, model.x_index)
            # a self-calibration's tip moves with the unknowns (zeros, lengths, tool)
            tip = p[:, None] if problem.setup.tip_chain is None else problem.setup.tips(q_rows, Xs)
            return distance_feature(art.kind, T[None], tip, dims[None])          # (k, P)
        _, G[rows, :state.dx] = _central(f, x)
        T0 = cd.frame_poses(model, [art.name], x[None])[0, 0, 0]
        dims0 = _entity_dims(art.kind, art.entity, x[None], model.x_index)[0]
        E = FD_STEP * np.eye(3)
        grad = np.stack([(distance_feature(art.kind, T0, p + e, dims0) - distance_feature(art.kind, T0, p - e, dims0))
                         / (2 * FD_STEP) for e in E], axis=-1)                   # (k, 3)
        if cols:
            G[rows[:, None], np.array(cols)[None]] = np.einsum("ki,kin->kn", grad, Jp)
    return G


def landing(model: Model, state: "LinearState", cand: cd.Candidates, samples: Any, rng: np.random.Generator,
            problem: "TouchProblem", n_samples: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Where the touches land over posterior draws: P(on the artefact) (C,) and the signed travel (C, S).

    X comes from the posterior samples, the joint zeros from their Gaussian given X; the
    probe's path (the nominal approach line, shifted by the joint-zero effect at the
    contact configuration) meets the drawn artefact ``t`` metres beyond the planned
    contact (negative: before it).  On the artefact: faces, the path enters the part
    through this face (for a solid of >= 4 faces, the last plane it crosses inwards) inside
    its polygon; spheres and cylinders, the path meets the side (between the ends).
    """
    S = np.asarray(samples, dtype=float)
    if S.ndim != 2 or len(S) == 0:
        S = state.mean[None, :state.dx]
    S = S[rng.choice(len(S), size=min(n_samples, len(S)), replace=False)]
    cols = zero_columns(problem.setup, model)
    p = np.repeat(cand.point[:, None], len(S), axis=1)                          # (C, S, 3)
    if cols:
        free = list(range(state.dx, state.d))
        D = np.concatenate([S] + ([_conditional_draws(state, S, free, rng)] if free else []), axis=1)[:, cols]
        Jp = cd.tip_jacobian(problem.setup.arm, cand.q_contact, state.mean[cols])[2]
        p = p + np.einsum("cin,sn->csi", Jp, D - state.mean[cols])
    if problem.setup.tip_chain is not None:     # the tip moves with the drawn unknowns
        x0 = state.mean[None, :state.dx]
        p = p + problem.setup.tips(cand.q_contact, S) - problem.setup.tips(cand.q_contact, x0)
    a = cand.axis[:, None]
    arts = cand.artefacts
    T = cd.frame_poses(model, [x.name for x in arts], S)[:, :, 0]               # (A, S, 4, 4)
    dims = [cd.artefact_geometry(x, S, model.x_index) for x in arts]
    t = np.full(p.shape[:2], np.nan)
    for i, art in enumerate(arts):             # each candidate's path against its own artefact only
        own = np.flatnonzero(cand.artefact == i)
        if len(own):
            t[own] = _path_hit(art.kind, T[i], dims[i], p[own], a[own])
    ok = np.isfinite(t)
    parts: dict[str, list[int]] = {}
    for i, art in enumerate(arts):
        if art.kind == "face":
            parts.setdefault(art.part, []).append(i)
    for idx in parts.values():
        if len(idx) < 4:
            continue
        # entering planes of a convex solid: the path enters through the last one it crosses
        n = T[idx, :, :3, 2]                                                   # (F, S, 3)
        o = T[idx, :, :3, 3]
        den = np.einsum("fsi,csi->fcs", n, np.broadcast_to(a, p.shape))
        tp = np.einsum("fsi,fcsi->fcs", n, o[:, None] - p[None]) / np.where(den < 0, den, -1.0)
        entry = np.array(idx)[np.argmax(np.where(den < 0, tp, -np.inf), axis=0)]   # (C, S)
        mine = np.isin(cand.artefact, idx)
        ok[mine] &= entry[mine] == cand.artefact[mine, None]
    return ok.mean(axis=1), np.where(ok, t, np.nan)


def _path_hit(kind: str, T: np.ndarray, dims: np.ndarray, p: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Travel t (C, S) beyond p along a at which the path meets an artefact drawn per sample (NaN: misses).

    ``T`` (S, 4, 4), ``dims`` (S, m), ``p`` (C, S, 3), ``a`` (C, 1, 3).
    """
    R, o = T[None, :, :3, :3], T[None, :, :3, 3]
    pl = np.matmul((p - o)[..., None, :], R)[..., 0, :]                          # local point (C, S, 3)
    al = np.matmul(np.broadcast_to(a, p.shape)[..., None, :], R)[..., 0, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        if kind == "face":
            t = np.where(al[..., 2] < 0, -pl[..., 2] / al[..., 2], np.nan)
            hit = pl + t[..., None] * al
            inside = cd.polygon_inward_distance(hit[..., :2], dims[None]) >= 0
            return np.where(inside, t, np.nan)
        if kind == "sphere":
            b = np.sum(pl * al, axis=-1)
            disc = b * b - (np.sum(pl * pl, axis=-1) - dims[None, :, 0] ** 2)
            return np.where(disc >= 0, -b - np.sqrt(disc), np.nan)
        A = al[..., 0] ** 2 + al[..., 1] ** 2
        B = pl[..., 0] * al[..., 0] + pl[..., 1] * al[..., 1]
        disc = B * B - A * (pl[..., 0] ** 2 + pl[..., 1] ** 2 - dims[None, :, 0] ** 2)
        t = np.where((disc >= 0) & (A > 1e-12), (-B - np.sqrt(disc)) / A, np.nan)
        z = pl[..., 2] + t * al[..., 2]
        return np.where(np.abs(z) <= 0.5 * dims[None, :, 1], t, np.nan)


def _conditional_draws(state: "LinearState", Xs: np.ndarray, cols: list[int], rng: np.random.Generator) -> np.ndarray:
    """Draws of the state entries ``cols`` given X = Xs (S, dx), from the Gaussian state."""
    dx = state.dx
    C = state.cov
    K = np.linalg.solve(C[:dx, :dx], C[:dx, cols]).T                          # (n, dx)
    cond = C[np.ix_(cols, cols)] - K @ C[:dx, cols]
    Lc = np.linalg.cholesky(0.5 * (cond + cond.T) + 1e-18 * np.eye(len(cols)))
    return state.mean[cols] + (Xs - state.mean[:dx]) @ K.T + rng.standard_normal((len(Xs), len(cols))) @ Lc.T


# ---------------------------------------------------------------------- targets
class Target:
    """Quantities to shrink: linear functionals ``W z`` of the state, grouped into reported quantities.

    Each group is ``(label, unit, rows)``: one row reports that row's std; several rows
    report their RMS std (a predicted TCP error over held-out poses).
    """

    def __init__(self, W: Any, groups: Sequence[tuple[str, str, Any]], criterion: str = "excess",
                 reported: Any = None) -> None:
        self.reported = None if reported is None else np.asarray(reported, dtype=float)
        if criterion not in CRITERIA:
            raise ValueError(f"target criterion: expected one of {CRITERIA}, got {criterion!r}")
        self.W = np.atleast_2d(np.asarray(W, dtype=float))
        self.groups = [(label, unit, np.atleast_1d(np.asarray(rows, dtype=int))) for label, unit, rows in groups]
        self.criterion = criterion

    @property
    def labels(self) -> list[str]:
        """Quantity labels."""
        return [g[0] for g in self.groups]

    def quantities(self, row_var: np.ndarray) -> np.ndarray:
        """Return the reported values (..., Q) from row variances (..., m): std, or RMS std of a group."""
        return np.stack([np.sqrt(np.maximum(np.mean(row_var[..., rows], axis=-1), 0.0))
                         for _, _, rows in self.groups], axis=-1)

    def row_var(self, cov: np.ndarray) -> np.ndarray:
        """Variances of the target rows under ``cov`` (m,)."""
        return np.einsum("ij,jk,ik->i", self.W, cov, self.W)


class TcpErrorTarget:
    """The predicted tool-point error at held-out configurations (self-calibration scenes).

    ``predict(x)`` maps the unknowns (dx,) to predicted tool points (k, 3) in the root
    frame; the target is their RMS std (metres), linearised at the state's mean.
    """

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray], label: str = "tcp_rms",
                 criterion: str = "excess") -> None:
        self.predict = predict
        self.label = label
        self.criterion = criterion

    def resolve(self, state: "LinearState") -> Target:
        """Return the linear :class:`Target` at the state's mean."""
        x = state.mean[:state.dx]
        P0 = np.asarray(self.predict(x), dtype=float).reshape(-1)
        W = np.zeros((len(P0), state.d))
        for j in range(state.dx):
            e = np.zeros(state.dx)
            e[j] = FD_STEP
            W[:, j] = (np.asarray(self.predict(x + e)).reshape(-1) - np.asarray(self.predict(x - e)).reshape(-1)) \
                / (2 * FD_STEP)
        return Target(W, [(self.label, "m", np.arange(len(P0)))], self.criterion)


def resolve_target(target: Any, state: "LinearState", criterion: str = "excess") -> Target:
    """``None``/'all' (every unknown), a list of unknown names, a Target, or an object with ``resolve(state)``."""
    if isinstance(target, Target):
        return target
    if hasattr(target, "resolve"):
        return target.resolve(state)
    x_names = state.names[:state.dx]
    if target is None or (isinstance(target, str) and target == "all"):
        names = list(x_names)
    elif isinstance(target, str):
        names = [target]
    else:
        names = list(target)
    bad = [n for n in names if n not in x_names]
    if bad or not names:
        raise KeyError(f"suggest target: {bad or names} not among the unknowns {list(x_names)}")
    W = np.zeros((len(names), state.d))
    for k, n in enumerate(names):
        W[k, x_names.index(n)] = 1.0
    reported = None if state.reported_std is None else state.reported_std[[x_names.index(n) for n in names]]
    return Target(W, [(n, state.units[x_names.index(n)], [k]) for k, n in enumerate(names)], criterion, reported)


# ---------------------------------------------------------------------- scoring
def rank_one(cov: np.ndarray, G: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the rank-one update terms per candidate: ``SG = G cov`` (C, d), ``den = r + g cov g`` (C,)."""
    SG = G @ cov
    return SG, r + np.sum(G * SG, axis=1)


def score(target: Target, cov: np.ndarray, G: np.ndarray, r: np.ndarray, active: Optional[np.ndarray] = None,
          floor: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """Score each candidate (C,) and its expected quantity values after the touch (C, Q).

    ``excess`` (default): sum over the active quantities of ``1/2 log(e / e')``, ``e`` the
    variance above the quantity's floor (plus ``(EXCESS_EPS floor)^2``): each quantity's
    relative progress towards what touches can reach, so a parameter near its floor still
    counts.  ``std``: sum of ``log(q / q')`` (relative std reductions; ``excess`` with
    zero floors).  ``information``: the expected information gain (nats) on the active rows.
    """
    SG, den = rank_one(cov, G, r)
    U = SG @ target.W.T                                                       # (C, m)
    rv = target.row_var(cov)
    after = target.quantities(np.maximum(rv[None] - U * U / den[:, None], 0.0))
    now = target.quantities(rv)
    act = np.ones(len(target.groups), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if target.criterion in ("excess", "std"):
        f = np.zeros_like(now) if floor is None or target.criterion == "std" else np.minimum(floor, now)
        reg = np.maximum((EXCESS_EPS * f) ** 2, 1e-300)
        ratio = 0.5 * np.log((now ** 2 - f ** 2 + reg) / np.maximum(after ** 2 - f ** 2 + reg, reg))
        return np.sum(ratio[:, act], axis=1), after
    rows = np.concatenate([g[2] for g, a in zip(target.groups, act) if a]) if act.any() else np.zeros(0, int)
    return information_gain(target.W[rows], cov, SG, den), after


def information_gain(W: np.ndarray, cov: np.ndarray, SG: np.ndarray, den: np.ndarray) -> np.ndarray:
    """Return the expected entropy reduction (nats) of ``W z`` for each candidate: (C,)."""
    if len(W) == 0:
        return np.zeros(len(den))
    V = W @ cov @ W.T
    V = V + 1e-12 * np.trace(V) / len(V) * np.eye(len(V))
    U = SG @ W.T
    q = np.sum(U * np.linalg.solve(V, U.T).T, axis=1) / den
    return -0.5 * np.log(np.maximum(1.0 - q, 1e-300))


def update(cov: np.ndarray, g: np.ndarray, r: float) -> np.ndarray:
    """Posterior covariance after one touch with Jacobian g (d,) and noise variance r."""
    s = cov @ g
    c = cov - np.outer(s, s) / (r + g @ s)
    return 0.5 * (c + c.T)


# ---------------------------------------------------------------------- floors and the stop rule
def floor_cov(cov: np.ndarray, G: np.ndarray, r: np.ndarray, n_touches: float) -> np.ndarray:
    """Covariance after ``n_touches`` touches spread evenly over the candidates (d, d)."""
    if len(G) == 0:
        return cov
    M = G.T @ (G / r[:, None]) / len(G)
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    L = V * np.sqrt(np.maximum(w, 0.0))
    K = np.eye(len(cov)) + n_touches * L.T @ M @ L
    out = L @ np.linalg.solve(K, L.T)
    return 0.5 * (out + out.T)


def _condition(cov: np.ndarray, known: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of the other entries given ``known`` entries exactly; returns (cov_rest, rest)."""
    rest = np.array([i for i in range(len(cov)) if i not in set(known)], dtype=int)
    k = np.asarray(known, dtype=int)
    Ckk = cov[np.ix_(k, k)] + 1e-30 * np.eye(len(k))
    c = cov[np.ix_(rest, rest)] - cov[np.ix_(rest, k)] @ np.linalg.solve(Ckk, cov[np.ix_(k, rest)])
    return c, rest


def floors(target: Target, state: "LinearState", G: np.ndarray, r: np.ndarray, n_touches: float = 10000
           ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Floor of each target quantity (Q,), and per free-variable group the share of its variance (Q,)."""
    fl = target.quantities(target.row_var(floor_cov(state.cov, G, r, n_touches)))
    shares = {}
    for label, idx in state.groups.items():
        c, rest = _condition(state.cov, idx)
        sub = Target(target.W[:, rest], target.groups)
        f = sub.quantities(sub.row_var(floor_cov(c, G[:, rest], r, n_touches)))
        shares[label] = np.clip(1.0 - (f / np.maximum(fl, 1e-300)) ** 2, 0.0, 1.0)
    singles = {}
    for label, idx in state.groups.items():
        for i in idx:
            c, rest = _condition(state.cov, [i])
            sub = Target(target.W[:, rest], target.groups)
            f = sub.quantities(sub.row_var(floor_cov(c, G[:, rest], r, n_touches)))
            singles[state.names[i]] = np.clip(1.0 - (f / np.maximum(fl, 1e-300)) ** 2, 0.0, 1.0)
    return fl, shares, singles


def format_value(v: float, unit: str) -> str:
    """Format a std for a message: metres as mm, radians as mrad."""
    scale, show = {"m": (1e3, "mm"), "rad": (1e3, "mrad")}.get(unit, (1.0, unit))
    v = v * scale
    return f"{v:.0f} {show}" if v >= 100 else f"{v:.2g} {show}"


def floor_cause(q: int, shares: dict[str, np.ndarray], singles: dict[str, np.ndarray]) -> tuple[str, str, float]:
    """Cause and advice for quantity ``q``'s floor from the free-variable shares."""
    if shares:
        label, share = max(((k, float(v[q])) for k, v in shares.items()), key=lambda kv: kv[1])
        if share >= 0.5:
            top = sorted(((n, float(v[q])) for n, v in singles.items()), key=lambda kv: -kv[1])[:2]
            detail = ", ".join(f"{n} {100 * s:.0f} %" for n, s in top if s >= 0.1)
            advice = "calibrate the robot first" if "joint-zero" in label else "reduce that uncertainty first"
            return f"{label}{' (' + detail + ')' if detail else ''}", advice, share
    share = max((float(v[q]) for v in shares.values()), default=0.0)
    return ("touches of this kind do not observe it", "touch other artefacts or allow other approach directions",
            share)


@dataclass
class StopRule:
    """Per-quantity status: current std, target, floor and its cause, touches still needed."""

    entries: list
    stop: bool
    message: str
    display: Any = None              # the Display that maps model values to reported ones


class Display:
    """Map the linearised model's values of the target quantities to reported ones.

    The current value is the solver's (when the target is a set of unknowns); an expected
    value after touches is the solver's current value times the model's expected ratio,
    never below the floor.  The floor is the model's, but not above the current value.
    """

    def __init__(self, target: Target, lin_now: np.ndarray, lin_floor: np.ndarray) -> None:
        self.lin_now = lin_now
        rep = target.reported
        self.now = lin_now.copy() if rep is None else np.asarray(rep, dtype=float)
        self.anchor = self.now / np.maximum(lin_now, 1e-300)
        self.lin_floor = lin_floor
        self.floor = np.minimum(lin_floor, self.now)

    def expected(self, lin_values: np.ndarray) -> np.ndarray:
        """Return the reported expected values (..., Q) from the model's (..., Q)."""
        return np.maximum(self.anchor * lin_values, self.floor)


def stop_rule(target: Target, state: "LinearState", G: np.ndarray, r: np.ndarray, target_std: Any = None,
              n_floor: float = 10000,
              max_touches: int = 100, at_floor: float = 1.1) -> "StopRule":
    """Apply the stop rule: which targets are reached, reachable (in how many touches), or held by a floor."""
    lin_fl, shares, singles = floors(target, state, G, r, n_floor)
    disp = Display(target, target.quantities(target.row_var(state.cov)), lin_fl)
    tstd = _target_stds(target, target_std)
    need = _touches_to_target(target, state.cov, G, r, tstd, max_touches, disp)
    entries = []
    for q, (label, unit, _) in enumerate(target.groups):
        cause, advice, share = floor_cause(q, shares, singles)
        e = {"name": label, "unit": unit, "std": float(disp.now[q]), "model_std": float(disp.lin_now[q]),
             "target_std": None if np.isnan(tstd[q]) else float(tstd[q]), "floor": float(disp.floor[q]),
             "floor_cause": cause, "floor_share_free": share, "touches_to_target": need[q]}
        e.update(_entry_status(label, unit, disp.now[q], tstd[q], disp.floor[q], need[q], cause, advice,
                               max_touches, at_floor))
        entries.append(e)
    stop = all(e["reached"] or e["reachable"] is False for e in entries)
    msg = ("stop: " if stop else "continue: ") + "; ".join(str(e["message"]) for e in entries)
    return StopRule(entries, stop, msg, disp)


def _entry_status(label: str, unit: str, now: float, t: float, floor: float, need: Optional[int], cause: str,
                  advice: str, max_touches: int, at_floor: float) -> dict[str, Any]:
    """Return reached / reachable / message of one quantity."""
    f = format_value
    if np.isnan(t):
        near = now <= at_floor * floor
        return {"reached": bool(near), "reachable": None,
                "message": f"{label}: std {f(now, unit)}, floor ~{f(floor, unit)}"
                           + (f": at its floor ({cause}; {advice})" if near else "")}
    if now <= t:
        return {"reached": True, "reachable": True,
                "message": f"{label}: std {f(now, unit)} <= target {f(t, unit)}: reached"}
    if floor >= t:
        return {"reached": False, "reachable": False,
                "message": f"{label} cannot go below ~{f(floor, unit)}: {cause}; {advice}"}
    more = (f"about {need} more touch{'es' if need != 1 else ''}" if need is not None
            else f"more than {max_touches} more touches")
    return {"reached": False, "reachable": True,
            "message": f"{label}: std {f(now, unit)}, target {f(t, unit)}: {more} (floor ~{f(floor, unit)})"}


def _target_stds(target: Target, target_std: Any) -> np.ndarray:
    """Target std per quantity (Q,), NaN where none: a number, or a dict by quantity label."""
    Q = len(target.groups)
    if target_std is None:
        return np.full(Q, np.nan)
    if isinstance(target_std, dict):
        bad = [k for k in target_std if k not in target.labels]
        if bad:
            raise KeyError(f"suggest target_std: {bad} are not target quantities {target.labels}")
        vals = {k: float(v) for k, v in target_std.items()}
    else:
        vals = {k: float(target_std) for k in target.labels}
    for k, v in vals.items():
        if not v > 0:
            raise ValueError(f"suggest target_std[{k!r}]: expected > 0, got {v!r}")
    return np.array([vals.get(lbl, np.nan) for lbl in target.labels])


def _touches_to_target(target: Target, cov: np.ndarray, G: np.ndarray, r: np.ndarray, tstd: np.ndarray, max_touches: int,
                       disp: "Display") -> list[Optional[int]]:
    """Greedy forward plan on the Gaussian: touches until each target is met (None: not within max)."""
    need: list[Optional[int]] = [None] * len(target.groups)
    if np.all(np.isnan(tstd)) or len(G) == 0:
        return need
    for k in range(max_touches + 1):
        now = disp.expected(target.quantities(target.row_var(cov)))
        for q in range(len(need)):
            if need[q] is None and not np.isnan(tstd[q]) and now[q] <= tstd[q]:
                need[q] = k
        active = np.array([need[q] is None and not np.isnan(tstd[q]) and disp.floor[q] < tstd[q]
                           for q in range(len(need))])
        if not active.any() or k == max_touches:
            break
        s, _ = score(target, cov, G, r, active, disp.lin_floor)
        j = int(np.argmax(s))
        cov = update(cov, G[j], r[j])
    return need


# ---------------------------------------------------------------------- result
def _pose_dict(T: np.ndarray) -> dict[str, list[float]]:
    """Position and quaternion (x, y, z, w) of a (4, 4) pose."""
    from scipy.spatial.transform import Rotation      # lazy: `bayes-cad check` imports this module (0.19 s)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"position": [float(v) for v in T[:3, 3]], "orientation": [float(v) for v in q]}


@dataclass
class Suggestion:
    """One suggested touch, with what it is expected to teach."""

    rank: int
    index: int
    artefact: str
    kind: str
    point: np.ndarray
    normal: np.ndarray
    axis: np.ndarray
    tilt: float
    T_standoff: np.ndarray
    T_contact: np.ndarray
    joint_names: list
    q_standoff: np.ndarray
    q_contact: np.ndarray
    expected_std: dict
    std_reduction: dict
    score: float
    information_gain: float           # nats, on the target (given the touches ranked before it)
    information_gain_x: float         # nats, on all unknowns
    p_on_artefact: float
    stand_off: float = 0.02           # m back from the contact along the tool axis
    max_travel: float = 0.06          # m from the stand-off within which the contact is expected

    def as_dict(self) -> dict[str, Any]:
        """Return plain data (JSON)."""
        return {"rank": self.rank, "candidate": self.index, "artefact": self.artefact, "kind": self.kind,
                "point": [float(v) for v in self.point], "normal": [float(v) for v in self.normal],
                "approach_axis": [float(v) for v in self.axis], "tilt_rad": float(self.tilt),
                "standoff_pose": _pose_dict(self.T_standoff), "contact_pose": _pose_dict(self.T_contact),
                "joints": {"name": list(self.joint_names), "standoff": [float(v) for v in self.q_standoff],
                           "contact": [float(v) for v in self.q_contact]},
                "expected_std": {k: float(v) for k, v in self.expected_std.items()},
                "expected_std_reduction": {k: float(v) for k, v in self.std_reduction.items()},
                "score": float(self.score), "information_gain_nats": float(self.information_gain),
                "information_gain_unknowns_nats": float(self.information_gain_x),
                "p_on_artefact": float(self.p_on_artefact), "stand_off": float(self.stand_off),
                "max_travel": float(self.max_travel)}


@dataclass
class SuggestResult:
    """Ranked suggestions, the current and expected stds, and the stop rule."""

    success: bool
    message: str
    frame: str
    target: list
    criterion: str
    current_std: dict
    suggestions: list
    stop: StopRule
    counts: dict
    seconds: float
    warnings: list = field(default_factory=list)
    candidates: Any = None         # the scored Candidates (not in the JSON)
    model_std: dict = field(default_factory=dict)   # the linearised model's current stds
    solve: Any = None              # the solve suggested from (api.SceneResult; not in the JSON)
    problem: str = ""                 # the scene's name
    contacts: int = 0                 # contacts so far

    def as_dict(self) -> dict[str, Any]:
        """Return the JSON document."""
        return {"success": bool(self.success), "message": self.message, "problem": self.problem,
                "contacts": int(self.contacts), "frame": self.frame,
                "target": list(self.target), "criterion": self.criterion,
                "current_std": {k: float(v) for k, v in self.current_std.items()},
                "model_std": {k: float(v) for k, v in self.model_std.items()},
                "suggestions": [s.as_dict() for s in self.suggestions],
                "stop": {"stop": bool(self.stop.stop), "message": self.stop.message, "quantities": self.stop.entries},
                "candidates": dict(self.counts), "seconds": float(self.seconds), "warnings": list(self.warnings)}


def failed(message: str, frame: str = "world") -> "SuggestResult":
    """Return an unsuccessful result that says why."""
    return SuggestResult(False, message, frame, [], "", {}, [], StopRule([], False, message), {}, 0.0)


# ---------------------------------------------------------------------- entry point
def suggest(problem: TouchProblem, posterior: Any, candidates: Any = None, n: int = 1, target: Any = None,
            target_std: Any = None, criterion: str = "excess", rng: Optional[np.random.Generator] = None,
            min_p_on: float = 0.95, floor_touches: float = 10000, max_touches: int = 100) -> "SuggestResult":
    """Rank candidate touches by what they are expected to teach, and apply the stop rule.

    Parameters
    ----------
    problem : TouchProblem
        The graph with the contacts so far and how it is touched.
    posterior : SolveResult
        The current solve (``x``, ``std``, ``samples``, ``names``).
    candidates : Candidates or CandidateOptions, optional
        Candidate touches (default: generated at ``posterior.x`` with the setup's options).
    n : int
        Number of suggestions: a greedy sequence (each conditioned on the ones before).
    target : None, 'all', list of unknown names, Target or TcpErrorTarget
        What to shrink.
    target_std : float or dict, optional
        Stop-rule targets (per quantity label).
    criterion : {'excess', 'std', 'information'}
        Progress towards the floors (see :func:`score`), relative std reductions, or the
        information gain on the target.
    rng : numpy.random.Generator

    Returns
    -------
    SuggestResult
    """
    t0 = time.perf_counter()
    rng = rng if rng is not None else np.random.default_rng(0)
    frame = problem.graph.root
    if not getattr(posterior, "success", True) or not np.all(np.isfinite(posterior.x)):
        return failed(f"the posterior cannot be trusted: {getattr(posterior, 'message', 'non-finite MAP')}", frame)
    setup = problem.setup
    arts = cd.touchable_artefacts(problem.graph, setup.artefacts)
    model = cd.frame_model(problem.graph, [a.name for a in arts])
    state = linear_state(problem, posterior, model)
    if candidates is None or isinstance(candidates, cd.CandidateOptions):
        candidates = cd.generate(problem.graph, setup.arm, posterior.x, candidates or setup.options,
                                 setup.artefacts, setup.ik_starts, model)
    counts = dict(candidates.counts)
    if len(candidates) == 0:
        return failed("no reachable candidate touch (IK, joint limits or clearance rejected all)", frame)
    cand, p_on = _safe_candidates(problem, model, state, candidates, posterior, rng, min_p_on)
    counts["on_artefact"] = len(cand)
    if not len(cand):
        return failed(f"no candidate lands on its artefact with probability >= {min_p_on} from a stand-off "
                      f"within {setup.options.max_stand_off * 1e3:.0f} mm", frame)
    G = candidate_jacobians(problem, model, state, cand)
    r = setup.noise_vars([cand.artefacts[i].kind for i in cand.artefact])
    tgt = resolve_target(target, state, criterion)
    rule = stop_rule(tgt, state, G, r, target_std, floor_touches, max_touches)
    picks = _ranked(tgt, state, G, r, n, rule)
    sugg = [_suggestion(rank, k, s, tgt, state, cand, G, r, p_on, cov_before, rule.display)
            for rank, (k, s, cov_before) in enumerate(picks)]
    return SuggestResult(True, rule.message, frame, tgt.labels, tgt.criterion, dict(zip(tgt.labels, rule.display.now)),
                         sugg, rule, counts, time.perf_counter() - t0, candidates=cand,
                         model_std=dict(zip(tgt.labels, rule.display.lin_now)))


def _safe_candidates(problem: TouchProblem, model: Model, state: LinearState, cand: cd.Candidates, posterior: Any,
                     rng: np.random.Generator, min_p_on: float) -> tuple[cd.Candidates, np.ndarray]:
    """Keep candidates that land on their artefact in ``min_p_on`` of the posterior draws.

    The stand-off moves back where drawn artefacts come closer than ``stand_off`` (99 % of
    draws then start at least that far outside); ``max_travel`` is the travel from the
    stand-off that reaches the artefact in 99 % of draws, plus ``stand_off``.
    """
    opt = problem.setup.options
    samples = posterior.get("samples") if hasattr(posterior, "get") else getattr(posterior, "samples", None)
    p_on, t = landing(model, state, cand, samples if samples is not None else [], rng, problem)
    t = np.where(np.isfinite(t), t, 0.0)                # draws that miss are already counted in p_on
    need = opt.stand_off + np.maximum(-np.percentile(t, 1, axis=1), 0.0)
    keep = (p_on >= min_p_on) & (need <= opt.max_stand_off)
    sub = cand.subset(keep)
    x = np.asarray(posterior.x, dtype=float)[None]
    poses = cd.frame_poses(model, [a.name for a in sub.artefacts], x)[:, 0, 0]
    dims = [cd.artefact_geometry(a, x, model.x_index)[0] for a in sub.artefacts]
    sub, ok = cd.extend_standoff(problem.setup.arm, sub, need[keep], opt, poses, dims)
    sub.max_travel = sub.stand_off + np.maximum(np.percentile(t[keep], 99, axis=1), 0.0) + opt.stand_off
    return sub.subset(ok), p_on[keep][ok]


def _ranked(tgt: Target, state: LinearState, G: np.ndarray, r: np.ndarray, n: int,
            rule: "StopRule") -> list[tuple[int, float, np.ndarray]]:
    """Greedy sequence of n picks; quantities that reached their target_std stop counting.

    Quantities without a target keep counting even near their floor: what little they
    can still gain is weighed against the others (a relative reduction each).
    """
    done = np.array([e["target_std"] is not None and e["reached"] for e in rule.entries])
    act = ~done if (~done).any() else np.ones(len(done), dtype=bool)
    cov, out = state.cov, []
    used = np.zeros(len(G), dtype=bool)
    for _ in range(min(max(int(n), 0), len(G))):
        s, _ = score(tgt, cov, G, r, act, rule.display.lin_floor)
        # each candidate once per sequence: a repeat only averages the contact noise, and a
        # spread of touches is more robust to what the linearised model leaves out
        k = int(np.argmax(np.where(used, -np.inf, s)))
        used[k] = True
        out.append((k, float(s[k]), cov))
        cov = update(cov, G[k], r[k])
    return out


def _suggestion(rank: int, k: int, s: float, tgt: Target, state: LinearState, cand: cd.Candidates, G: np.ndarray,
                r: np.ndarray,
                p_on: np.ndarray, cov: np.ndarray, disp: "Display") -> "Suggestion":
    """Build one Suggestion from a pick (``cov``: the covariance before it, given the earlier picks)."""
    SG, den = rank_one(cov, G[k:k + 1], r[k:k + 1])
    before = disp.expected(tgt.quantities(tgt.row_var(cov)))
    after = disp.expected(tgt.quantities(tgt.row_var(update(cov, G[k], r[k]))))
    art = cand.artefacts[cand.artefact[k]]
    return Suggestion(
        rank=rank + 1, index=int(k), artefact=art.name, kind=art.kind, point=cand.point[k], normal=cand.normal[k],
        axis=cand.axis[k], tilt=float(cand.tilt[k]), T_standoff=cand.T_standoff[k], T_contact=cand.T_contact[k],
        joint_names=list(cand.joint_names), q_standoff=cand.q_standoff[k], q_contact=cand.q_contact[k],
        expected_std=dict(zip(tgt.labels, after)), std_reduction=dict(zip(tgt.labels, before - after)), score=s,
        information_gain=float(information_gain(tgt.W, cov, SG, den)[0]),
        information_gain_x=float(information_gain(np.eye(state.d)[:state.dx], cov, SG, den)[0]),
        p_on_artefact=float(p_on[k]), stand_off=float(cand.stand_off[k]), max_travel=float(cand.max_travel[k]))


__all__ = ["suggest", "SuggestResult", "Suggestion", "StopRule", "TouchSetup", "TouchProblem", "Target",
           "TcpErrorTarget", "LinearState", "calibration_problem", "linear_state", "candidate_jacobians", "score",
           "update", "floors", "floor_cov", "stop_rule", "resolve_target"]
