"""The paper's calibration example (section 7): a box's pose and size from probe contacts.

Scene (kept exactly so results compare across versions):

* table top ``z = 0`` is the root frame ``world``;
* box unknowns ``X = (x, y, alpha, sx, sy, sz)``: ``(x, y)`` the centre of the bottom
  face, ``alpha`` its yaw, ``sx sy sz`` the distances between opposite faces; truth
  ``(0.900, -0.900, 0.7854, 0.300, 0.300, 0.300)``; a uniform prior over :data:`PRIOR_BOX`;
* faces ``+x -x +y -y top`` with outward normals (``+x`` is ``(cos a, sin a, 0)``);
* a Staubli RX90 with its base at ``(0.55, -0.55, 0)``, yaw 0, and a probe tip 0.10 m
  along the flange z axis; joint zeros ``delta_i ~ N(0, 0.01 rad)``, *shared* by every
  contact (one physical arm);
* contact law: half-Gaussian, ``sigma_c = 0.5 mm``, on the tip's distance along the face
  normal, the tip inside the face polygon.

Each contact adds the arm chain at its joint readings (7 frames, X-free: cached) and a
point-on-face link that closes one cycle.
"""

import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from ..core.distributions import HalfGaussian, Uniform
from ..core.geometry import Face, Vertex
from ..core.graph import KinematicGraph, Link
from ..core.poses import mat, vect
from ..core.robots import SerialChain, rx90
from .contacts import Contact

TRUTH = {"x": 0.900, "y": -0.900, "alpha": 0.7854, "sx": 0.300, "sy": 0.300, "sz": 0.300}
NAMES = ("x", "y", "alpha", "sx", "sy", "sz")
UNITS = {"x": "m", "y": "m", "alpha": "rad", "sx": "m", "sy": "m", "sz": "m"}
PRIOR_BOX = {"x": (0.80, 1.00), "y": (-1.00, -0.80), "alpha": (0.50, 1.10),
             "sx": (0.25, 0.35), "sy": (0.25, 0.35), "sz": (0.25, 0.35)}
FACES = ("+x", "-x", "+y", "-y", "top")
PAPER_FACES = ("+x", "+x", "-x", "-x", "+y", "+y", "-y", "-y", "top", "top")
PAPER_DISTANCES_MM = (0.677, 0.567, 0.303, 0.792, 0.724, 0.791, 0.883, 0.858, 0.383, 0.111)
# contact points in face coordinates (m): two per face, away from the edges
PAPER_POINTS = ((-0.08, 0.02), (0.08, -0.03), (-0.07, -0.04), (0.09, 0.03), (-0.08, 0.04),
                (0.07, -0.02), (-0.09, -0.03), (0.08, 0.04), (-0.07, 0.05), (0.08, -0.06))
SIGMA_C = 0.5e-3
ZERO_SIGMA = 0.01
ARM_BASE = (0.55, -0.55, 0.0, 0.0, 0.0, 0.0)
PROBE_LENGTH = 0.10
PAPER_TABLE2 = {"integration_dim": 30, "optimization_dim": 6, "cycles": 10, "frames": 77,
                "inequality_constraints": 40, "seconds": 23.0}

_BX, _BY, _BZ = np.eye(3)
# face frame axes (x_f, y_f, z_f) in box coordinates; z_f is the outward normal
_FACE_AXES = {
    "+x": (_BY, _BZ, _BX), "-x": (-_BY, _BZ, -_BX),
    "+y": (-_BX, _BZ, _BY), "-y": (_BX, _BZ, -_BY),
    "top": (_BX, _BY, _BZ),
}


def calibration_arm() -> SerialChain:
    """Return the RX90 of the example with its probe."""
    return rx90("arm", base=ARM_BASE, tool=(0, 0, PROBE_LENGTH, 0, 0, 0), zero_sigma=ZERO_SIGMA)


def face_rotation(face: str) -> np.ndarray:
    """Rotation (rx, ry, rz) of a face frame in the box frame."""
    T = np.eye(4)
    T[:3, :3] = np.stack(_FACE_AXES[face], axis=1)
    return vect(T)[3:]


def face_placement(face: str, sx: Any, sy: Any, sz: Any) -> tuple[tuple[Any, Any, Any], tuple[Any, Any]]:
    """Face frame origin (box frame) and polygon half sizes, for numbers or Exprs."""
    return {
        "+x": ((sx * 0.5, 0.0, sz * 0.5), (sy * 0.5, sz * 0.5)),
        "-x": ((sx * -0.5, 0.0, sz * 0.5), (sy * 0.5, sz * 0.5)),
        "+y": ((0.0, sy * 0.5, sz * 0.5), (sx * 0.5, sz * 0.5)),
        "-y": ((0.0, sy * -0.5, sz * 0.5), (sx * 0.5, sz * 0.5)),
        "top": ((0.0, 0.0, sz), (sx * 0.5, sy * 0.5)),
    }[face]


def face_to_world(X: Mapping[str, float] | Sequence[float] | np.ndarray,
                  face: str) -> tuple[np.ndarray, tuple[float, float]]:
    """Numeric pose (4, 4) of a face frame for box parameters X (dict or 6-array)."""
    p = dict(zip(NAMES, X)) if not isinstance(X, dict) else X
    origin, half = face_placement(face, p["sx"], p["sy"], p["sz"])
    box = mat([p["x"], p["y"], 0, 0, 0, p["alpha"]])
    return box @ mat(np.concatenate([origin, face_rotation(face)])), half


def add_box(graph: KinematicGraph, prior_box: Optional[Mapping[str, tuple[float, float]]] = None) -> dict[str, Face]:
    """Declare the box unknowns, its frame and its five faces; returns {face: Face}."""
    prior_box = dict(PRIOR_BOX, **(prior_box or {}))
    e = {n: graph.add_unknown(n, Uniform(*prior_box[n]), unit=UNITS[n]) for n in NAMES}
    graph.attach(graph.root, "box", Link("box_on_table", pose={"tx": e["x"], "ty": e["y"], "rz": e["alpha"]}))
    faces = {}
    for f in FACES:
        origin, half = face_placement(f, e["sx"], e["sy"], e["sz"])
        face = Face.rectangle(f, *half)
        rot = face_rotation(f)
        graph.attach("box", face, Link(f"box/{f}", pose={"tx": origin[0], "ty": origin[1], "tz": origin[2],
                                                         "rx": rot[0], "ry": rot[1], "rz": rot[2]}))
        faces[f] = face
    return faces


def add_contact(graph: KinematicGraph, faces: Mapping[str, Face], arm: SerialChain, zero_vars: Any,
                contact: Contact, index: int, sigma_c: float = SIGMA_C) -> None:
    """One contact: the arm chain at its readings and a point-on-face closing link."""
    if contact.face not in faces:
        raise KeyError(f"contact {index}: unknown face {contact.face!r}; expected one of {sorted(faces)}")
    q = contact.reading(arm.joint_names)
    tip = Vertex(f"c{index}/tip")
    arm.add_to_graph(graph, f"c{index}", list(q), base_frame="arm/base", zero_vars=zero_vars, tool_frame=tip.frame)
    graph.add_frame(tip.frame, tip)
    graph.attach(faces[contact.face], tip, Link(f"c{index}/contact", laws={"tz": HalfGaussian(sigma_c)}))


def build_graph(contacts: Sequence[Contact], prior_box: Optional[Mapping[str, tuple[float, float]]] = None,
                sigma_c: float = SIGMA_C, arm: Optional[SerialChain] = None) -> KinematicGraph:
    """Return the calibration graph for a list of :class:`Contact`."""
    arm = arm or calibration_arm()
    g = KinematicGraph("world")
    faces = add_box(g, prior_box)
    zeros = arm.declare_zeros(g)
    g.attach("world", "arm/base", Link("arm/base", pose=dict(zip(("tx", "ty", "tz", "rx", "ry", "rz"), arm.base))))
    for k, c in enumerate(contacts):
        add_contact(g, faces, arm, zeros, c, k, sigma_c)
    return g


# ---------------------------------------------------------------------- synthetic contacts
def probe_axis(face: str, normal: np.ndarray) -> np.ndarray:
    """Direction of the probe (flange z) at contact: into the face, 45 deg downwards on sides."""
    if face == "top":
        return np.array([0.0, 0.0, -1.0])
    a = -normal - np.array([0.0, 0.0, 1.0])
    return a / np.linalg.norm(a)


def solve_probe_ik(arm: SerialChain, target: np.ndarray, axis: np.ndarray, delta: Optional[np.ndarray] = None,
                   q0: Optional[np.ndarray] = None, restarts: int = 8,
                   rng: Optional[np.random.Generator] = None) -> np.ndarray:
    """Joint readings that put the probe tip at ``target`` with its axis along ``axis``.

    Least squares on tip position and axis direction (roll left free, regularised towards
    ``q0``); several starts; raises if no start reaches 1e-9 m.
    """
    rng = rng or np.random.default_rng(0)
    base = np.asarray(arm.base[:3])
    yaw = math.atan2(target[1] - base[1], target[0] - base[0])
    starts = [np.array([yaw, 0.3, 0.6, 0.0, 0.8, 0.0]) if q0 is None else np.asarray(q0, dtype=float)]
    starts += [np.array([yaw, 0, 0, 0, 0, 0]) + rng.normal(0, 0.6, 6) for _ in range(restarts)]
    best: Optional[tuple[float, np.ndarray, float]] = None
    from scipy.optimize import least_squares     # lazy: `bayes-cad check` never needs it
    for s in starts:
        def res(q: np.ndarray, s: np.ndarray = s) -> np.ndarray:
            T = arm.fk(q, delta)
            return np.concatenate([T[:3, 3] - target, 0.05 * (T[:3, 2] - axis), 1e-6 * (q - s)])
        sol = least_squares(res, s, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
        T = arm.fk(sol.x, delta)
        err = float(np.linalg.norm(T[:3, 3] - target))
        limits_ok = all(j.limits[0] <= v <= j.limits[1] for j, v in zip(arm.joints, sol.x))
        score = err + (0 if limits_ok else 1.0)
        if best is None or score < best[0]:
            best = (score, sol.x, err)
        if err < 1e-10 and limits_ok:
            break
    if best is None or best[2] > 1e-9:
        raise RuntimeError(f"probe IK did not converge (tip error {best[2] if best else math.inf:.2e} m)")
    return best[1]


def synthesize_contacts(X: Mapping[str, float] | Sequence[float], faces: Sequence[str],
                        distances: Sequence[float] | np.ndarray,
                        points: Sequence[tuple[float, float]], arm: Optional[SerialChain] = None,
                        delta: Optional[np.ndarray] = None, rng: Optional[np.random.Generator] = None,
                        stamp0: float = 0.0) -> list[Contact]:
    """Contacts realising tip distances ``distances`` (m) outside ``faces`` at face points.

    ``delta``: the arm's true joint-zero errors (the readings are what a controller with
    nominal zeros would report); None for a perfect arm.
    """
    arm = arm or calibration_arm()
    out = []
    for k, (f, d, pt) in enumerate(zip(faces, distances, points)):
        F2W, _ = face_to_world(X, f)
        n = F2W[:3, 2]
        target = F2W[:3, :3] @ np.array([pt[0], pt[1], 0.0]) + F2W[:3, 3] + d * n
        q = solve_probe_ik(arm, target, probe_axis(f, n), delta=delta, rng=rng)
        out.append(Contact(f, arm.joint_names, q, stamp0 + float(k)))
    return out


def paper_contacts() -> list[Contact]:
    """Return the paper's ten contacts (nominal arm, Table 3 distances), generated by IK."""
    return synthesize_contacts(TRUTH, PAPER_FACES, [d * 1e-3 for d in PAPER_DISTANCES_MM], PAPER_POINTS)


def random_session(rng: np.random.Generator, n_contacts: int = 10, arm: Optional[SerialChain] = None,
                   truth: Optional[Mapping[str, float]] = None, delta: Optional[np.ndarray] = None,
                   margin: float = 0.03) -> tuple[list[Contact], np.ndarray]:
    """Return a simulated session: joint zeros drawn once from their prior, random faces/points/distances.

    Returns ``(contacts, delta)``; faces cycle through the five faces; distances are
    half-Gaussian (``sigma_c``); points uniform on each face, ``margin`` from its edges.
    """
    arm = arm or calibration_arm()
    truth = truth or TRUTH
    if delta is None:
        delta = rng.normal(0.0, ZERO_SIGMA, arm.n)
    faces = [FACES[k % len(FACES)] for k in range(n_contacts)]
    dists = np.abs(rng.normal(0.0, SIGMA_C, n_contacts))
    pts = []
    for f in faces:
        _, half = face_to_world(truth, f)
        pts.append((rng.uniform(-half[0] + margin, half[0] - margin), rng.uniform(-half[1] + margin, half[1] - margin)))
    return synthesize_contacts(truth, faces, dists, pts, arm=arm, delta=delta, rng=rng), delta


# ---------------------------------------------------------------------- baseline
def least_squares_fit(contacts: Sequence[Contact], arm: Optional[SerialChain] = None,
                      x0: Optional[Sequence[float] | np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """Plain least-squares fit: nominal arm, point-to-face-plane distances (scipy).

    Returns ``(x, std)``: the estimate and the usual ``s^2 (J^T J)^-1`` standard errors.
    """
    arm = arm or calibration_arm()
    tips = np.array([arm.fk(c.reading(arm.joint_names))[:3, 3] for c in contacts])
    faces = [c.face for c in contacts]
    x0 = np.array([np.mean(PRIOR_BOX[n]) for n in NAMES]) if x0 is None else np.asarray(x0, dtype=float)

    def res(x: np.ndarray) -> np.ndarray:
        out = []
        for p, f in zip(tips, faces):
            F2W, _ = face_to_world(x, f)
            out.append(F2W[:3, 2] @ (p - F2W[:3, 3]))
        return np.array(out)

    from scipy.optimize import least_squares     # lazy: `bayes-cad check` never needs it
    sol = least_squares(res, x0, x_scale=np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.01]))
    dof = max(len(contacts) - len(NAMES), 1)
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        std = np.full(len(NAMES), np.inf)
    return sol.x, std


def write_paper_contacts(path: str) -> None:
    """Generate and write ``msg_examples/paper_contacts.yaml``."""
    from .contacts import save_contacts_yaml
    comment = ("The paper's ten contacts (Mekhnacha et al. 2001, section 7, Table 3), generated by\n"
               "bayes_cad_ros.problems.calibration.write_paper_contacts: nominal RX90 (joint zeros 0),\n"
               "box truth (0.900, -0.900, 0.7854, 0.300, 0.300, 0.300), probe tips at the Table 3\n"
               "distances (mm) outside the faces, at the face points PAPER_POINTS.\n"
               "Layout: one sensor_msgs/JointState per contact; header.frame_id is the touched face,\n"
               "position the joint readings (rad).")
    save_contacts_yaml(path, paper_contacts(), comment)
