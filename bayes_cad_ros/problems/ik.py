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

import numpy as np
from scipy.optimize import least_squares

from ..core.distributions import Gaussian, Uniform
from ..core.geometry import Face
from ..core.graph import KinematicGraph, Link
from ..core.model import Model
from ..core.poses import PARAMS, relative
from ..core.relations import FaceOnFace, PoseLaws
from ..core.robots import rx90

LIMIT = math.radians(170.0)
PAPER_TABLE1 = {"integration_dim": 50, "optimization_dim": 12, "cycles": 1, "frames": 28,
                "inequality_constraints": 16, "seconds": 13.0}
CUBE_FACES = {"+z": {"tz": 0.05}, "-z": {"tz": -0.05, "rx": math.pi}, "+x": {"tx": 0.05, "ry": math.pi / 2},
              "-x": {"tx": -0.05, "ry": -math.pi / 2}, "+y": {"ty": 0.05, "rx": -math.pi / 2},
              "-y": {"ty": -0.05, "rx": math.pi / 2}}
TASK_LAWS = {"tz": Gaussian(0.0, 0.0005), "rx": Gaussian(0.0, 0.01), "ry": Gaussian(0.0, 0.01)}


def paper_arms():
    """(left, right) RX90 chains of the example."""
    left = rx90("left", base=(0, 0, 0, 0, 0, 0), zero_sigma=0.01, joint_prefix="left_j", limit=LIMIT)
    right = rx90("right", base=(1.2, 0, 0, 0, 0, math.pi), zero_sigma=0.05, joint_prefix="right_j", limit=LIMIT)
    return left, right


def two_arm_graph():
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
def task_features(model, task_link, X, L):
    """Constrained parameters of the task link (names, array (..., F)) for X (P, dx), L (Pl, N, dl)."""
    s = model.structure
    lk = next(k for k in s.closing if k.name == task_link)
    T = model.frame_poses([lk.parent, lk.child], X, L)
    O = relative(T[0], T[1])
    rel = lk.relation
    if isinstance(rel, FaceOnFace):
        M = O.copy()
        M[..., :3, 1:3] *= -1.0
        t, R = M[..., :3, 3], M[..., :3, :3]
        from ..core.poses import euler_from_matrix
        rx, ry, _ = euler_from_matrix(R)
        return ["tz", "rx", "ry"], np.stack([t[..., 2], rx, ry], axis=-1)
    if isinstance(rel, PoseLaws):
        from ..core.poses import vect
        v = vect(O)
        names = [p for p, law in zip(PARAMS, rel.laws()) if law.gaussian_approx(0.0) is not None]
        return names, v[..., [PARAMS.index(p) for p in names]]
    raise ValueError(f"task link {task_link!r}: precision is reported for face-on-face and pose links")


def predicted_precision(model, task_link, x, rng, n=10000, only=None):
    """Mean and std of the task's constrained parameters under the free variables' priors.

    ``only``: restrict the sampling to these free variables (others at their means).
    """
    L = model.sample_l(rng, n)[None]
    if only is not None:
        m0 = model.l_moments()[0]
        keep = np.array([nm in only for nm in model.l_names])
        L[..., ~keep] = m0[~keep]
    names, F = task_features(model, task_link, np.asarray(x)[None], L)
    F = F.reshape(-1, F.shape[-1])
    return {nm: {"mean": float(F[:, i].mean()), "std": float(F[:, i].std(ddof=1))} for i, nm in enumerate(names)}


def nominal_task(model, task_link, x):
    """Task parameters at the nominal free values (delta = 0)."""
    m0 = model.l_moments()[0][None, None, :]
    names, F = task_features(model, task_link, np.asarray(x)[None], m0)
    return dict(zip(names, F.reshape(-1).tolist()))


def arm_metrics(scene, x, names, model=None, task_link=None):
    """How coiled each unknown-joint robot is at the solution.

    ``shoulder_to_wrist_m``: distance from the shoulder (origin of joint 2's axis, DH
    frame 1) to the wrist centre (origin of joint 5's axis, DH frame 4, where the
    spherical wrist's axes meet).  ``shoulder_to_task_m``: from the shoulder to the task
    link's end on that arm (the lever arm of the first joints).
    """
    out = {}
    idx = {n: i for i, n in enumerate(names)}
    points = {}
    if model is not None and task_link is not None:
        lk = next(k for k in model.structure.closing if k.name == task_link)
        L = model.l_moments()[0][None, None, :]
        T = model.frame_poses([lk.parent, lk.child], np.asarray(x)[None], L)
        points = {lk.parent: T[0].reshape(-1, 4, 4)[0, :3, 3], lk.child: T[1].reshape(-1, 4, 4)[0, :3, 3]}
    for r in scene.robots.values():
        if r.mode != "unknown":
            continue
        q = np.array([x[idx[j]] for j in r.chain.joint_names])
        shoulder = r.chain.fk(q, upto=2)[:3, 3]
        wrist = r.chain.fk(q, upto=min(5, r.chain.n))[:3, 3]
        out[r.name] = {"shoulder_to_wrist_m": float(np.linalg.norm(wrist - shoulder))}
        for frame, p in points.items():
            if frame.startswith(f"{r.name}_") or frame.startswith(f"{r.name}/"):
                out[r.name]["shoulder_to_task_m"] = float(np.linalg.norm(p - shoulder))
    return out


def precision_report(scene, graph, res, n=10000, seed=1):
    """(precision dict, extra dict) for an IK result: predicted precision, per-arm metrics."""
    task = scene.problem["task"]
    lk = next(k for k in graph.compile().closing if k.name == task)
    model = Model(graph, extra_frames=[lk.parent, lk.child])
    rng = np.random.default_rng(seed)
    prec = predicted_precision(model, task, res.x, rng, n)
    extra = {"nominal_task": nominal_task(model, task, res.x),
             "arms": arm_metrics(scene, res.x, res.names, model, task),
             "precision_draws": n}
    robots = [r for r in scene.robots.values() if r.mode == "unknown"]
    if len(robots) > 1 and "tz" in prec:
        var = {}
        for r in robots:
            zs = set(r.zero_vars)
            pred = predicted_precision(model, task, res.x, np.random.default_rng(seed + 1), n, only=zs)
            var[r.name] = pred["tz"]["std"] ** 2
        tot = sum(var.values())
        for r in robots:
            extra["arms"][r.name]["tz_variance_share"] = float(var[r.name] / tot) if tot > 0 else float("nan")
    return prec, extra


# ---------------------------------------------------------------------- nominal IK baseline
def nominal_ik_solutions(model, task_link, n=20, rng=None, max_tries=400):
    """Solve the task as a user would today, with nominal arms: up to ``n`` distinct solutions.

    Least squares on tz = rx = ry = 0 and coincident face centres (tx = ty = 0), from random
    starts within the limits.
    """
    rng = rng or np.random.default_rng(0)
    lk = next(k for k in model.structure.closing if k.name == task_link)
    lo = np.array([v.bounds[0] for v in model.x_vars])
    hi = np.array([v.bounds[1] for v in model.x_vars])
    m0 = model.l_moments()[0][None, None, :]

    def residual(x):
        T = model.frame_poses([lk.parent, lk.child], x[None], m0)
        O = relative(T[0], T[1]).reshape(4, 4)
        M = O.copy()
        M[:3, 1:3] *= -1.0
        from ..core.poses import euler_from_matrix
        rx, ry, _ = euler_from_matrix(M[:3, :3])
        return np.array([M[0, 3], M[1, 3], M[2, 3], rx, ry])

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
