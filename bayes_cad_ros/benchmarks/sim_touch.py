"""A touch-probe simulator for the paper's box cell, independent of the solver's code.

Nothing here imports the package: its own standard-DH forward kinematics of the RX90
(the paper's table, section 7), its own box, its own controller.  A touch starts at a
commanded stand-off configuration; the controller (which believes the *nominal* arm:
joint zeros 0) moves the tool in a straight line along its z axis, keeping its
orientation; the *true* arm (joint zeros ``delta``) carries the probe tip into the true
box.  The contact registers when the tip is ``d ~ |N(0, sigma_c)|`` outside the box (the
paper's non-overlap law, sigma_c = 0.5 mm); the readings are the controller's joint
values at that instant, and the touched face is whichever face the tip reached.
"""

import math
from dataclasses import dataclass

import numpy as np

from .sim_selfcal import dh_matrix  # one standard-DH matrix for both simulators

# d, a, alpha, offset of the RX90 (paper section 7: j2 offset -pi/2, j3 +pi/2)
RX90 = ((0.42, 0.0, -math.pi / 2, 0.0), (0.0, 0.45, 0.0, -math.pi / 2), (0.0, 0.0, math.pi / 2, math.pi / 2),
        (0.45, 0.0, -math.pi / 2, 0.0), (0.0, 0.0, math.pi / 2, 0.0), (0.085, 0.0, 0.0, 0.0))
BASE = (0.55, -0.55, 0.0)
PROBE = 0.10
SIGMA_C = 0.5e-3
BOX = {"x": 0.900, "y": -0.900, "alpha": 0.7854, "sx": 0.300, "sy": 0.300, "sz": 0.300}


class Arm:
    """An RX90 with given joint-zero errors (``zeros``; all 0 for the nominal arm)."""

    def __init__(self, zeros=(0.0,) * 6, dh=RX90, base=BASE, probe=PROBE):
        self.zeros = np.asarray(zeros, dtype=float)
        self.dh = dh
        self.base = np.asarray(base, dtype=float)
        self.probe = float(probe)

    def fk(self, q):
        """Probe-tip pose (4, 4) in the world for joint readings q (6,)."""
        T = np.eye(4)
        T[:3, 3] = self.base
        for qi, zi, (d, a, alpha, off) in zip(q, self.zeros, self.dh):
            T = T @ dh_matrix(qi + off + zi, d, a, alpha)
        tool = np.eye(4)
        tool[2, 3] = self.probe
        return T @ tool


class Box:
    """The true box on the table: faces ``+x -x +y -y top`` as planes (outward normal, point)."""

    def __init__(self, params=None):
        p = dict(BOX, **(params or {}))
        c, s = math.cos(p["alpha"]), math.sin(p["alpha"])
        ex, ey, ez = np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])
        centre = np.array([p["x"], p["y"], 0.5 * p["sz"]])
        self.faces = ("+x", "-x", "+y", "-y", "top")
        self.normals = np.stack([ex, -ex, ey, -ey, ez])
        half = np.array([p["sx"], p["sx"], p["sy"], p["sy"], p["sz"]]) * 0.5
        self.points = centre + self.normals * half[:, None]

    def distances(self, p):
        """Signed distances of point p to the five face planes (5,); the box is where all are <= 0."""
        return np.sum(self.normals * (p - self.points), axis=1)


@dataclass
class Touch:
    """Outcome of one simulated touch."""

    ok: bool
    face: str = ""
    q: np.ndarray = None             # joint readings at contact (what the controller reports)
    distance: float = float("nan")   # true tip distance outside the face at contact
    travel: float = float("nan")     # distance moved from the stand-off
    reason: str = ""


def _pose_error(T, target):
    """Position and orientation error (6,) of pose T from the target."""
    rot = 0.5 * sum(np.cross(T[:3, i], target[:3, i]) for i in range(3))
    return np.concatenate([target[:3, 3] - T[:3, 3], rot])


def follow(controller, q, target, iterations=20, tol=1e-12):
    """Joint values (6,) that put the controller's model at ``target`` (4, 4): Newton from q."""
    q = np.array(q, dtype=float)
    for _ in range(iterations):
        e = _pose_error(controller.fk(q), target)
        if e @ e < tol * tol:
            break
        J = np.empty((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = 1e-7
            J[:, i] = _pose_error(controller.fk(q - dq), target) - _pose_error(controller.fk(q + dq), target)
        J /= 2e-7
        q = q + np.linalg.lstsq(J, e, rcond=None)[0]
    return q


def straight_path(controller, q_standoff, gap):
    """Return ``at(s, q0) -> (q, gap(q))``: the joints that put the controller's tip ``s`` along its tool axis.

    The path starts at the stand-off pose (tool axis fixed); ``q0`` seeds the controller's
    IK; ``gap(q)`` is the true tip's signed distance to contact (positive outside).
    """
    start = controller.fk(q_standoff)
    axis = start[:3, 2]

    def at(s, q0):
        target = start.copy()
        target[:3, 3] = start[:3, 3] + s * axis
        q = follow(controller, q0, target)
        return q, gap(q)
    return at


def touch(true_arm, box, q_standoff, rng, sigma=SIGMA_C, max_travel=0.06, controller=None):
    """Advance from the stand-off along the tool axis until the true tip touches the true box.

    Along the (nearly straight) path the tip's largest face-plane distance is a convex
    function of the travel ``s`` (a maximum of linear functions), so Newton steps from
    the stand-off approach the first contact from outside and never step through it.
    """
    controller = controller or Arm()
    d = abs(rng.normal(0.0, sigma))
    at = straight_path(controller, q_standoff, lambda q: float(np.max(box.distances(true_arm.fk(q)[:3, 3]))) - d)

    s, (q, g) = 0.0, at(0.0, q_standoff)
    if g <= 0:
        return Touch(False, reason="the probe is already in the box at the stand-off")
    lo = (s, q, g)                              # last point outside
    for _ in range(60):
        if abs(g) < 1e-12:
            dist = box.distances(true_arm.fk(q)[:3, 3])
            return Touch(True, box.faces[int(np.argmax(dist))], q, float(np.max(dist)), s)
        if g < 0:                               # the path bent a little: secant back from inside
            s_new = lo[0] + (s - lo[0]) * lo[2] / (lo[2] - g)
        else:
            lo = (s, q, g)
            slope = (at(s + 1e-5, q)[1] - g) / 1e-5
            if slope > -1e-3 or s - g / slope > max_travel:
                break
            s_new = s - g / slope
        s = s_new
        q, g = at(s, lo[1])
    return Touch(False, reason=f"no contact within {max_travel * 1e3:.0f} mm of travel")


# ---------------------------------------------------------------------- datum spheres (self-calibration)
class TipArm:
    """An arm of :mod:`.sim_selfcal` (its own DH and tool) as a controller: ``fk(q)`` is the probe-tip pose."""

    def __init__(self, truth):
        self.truth = truth

    def fk(self, q):
        """Probe-tip pose (4, 4): the flange's orientation at the tip point."""
        from . import sim_selfcal
        T = sim_selfcal.flange(q, self.truth).copy()
        T[:3, 3] = T[:3, :3] @ self.truth.tool + T[:3, 3]
        return T


def touch_sphere(true_arm, centre, radius, q_standoff, rng, controller, sigma=5e-5, max_travel=0.06):
    """Advance from the stand-off along the controller's tool axis until the true tip is at the sphere's surface.

    The controller (the model the robot believes, e.g. the nominal arm) moves its tip in a
    straight line; the true arm (:class:`TipArm`) carries the true tip, which touches when
    its distance to the true ``centre`` is ``radius + N(0, sigma)``.  The distance to a
    centre along a line is convex in the travel, so Newton steps from outside approach the
    first contact without stepping through it.  Returns a :class:`Touch` (``face`` empty).
    """
    trigger = radius + rng.normal(0.0, sigma)
    at = straight_path(controller, q_standoff, lambda q: float(np.linalg.norm(true_arm.fk(q)[:3, 3] - centre)) - trigger)

    s, (q, g) = 0.0, at(0.0, q_standoff)
    if g <= 0:
        return Touch(False, reason="the probe is already in the sphere at the stand-off")
    for _ in range(60):
        if abs(g) < 1e-12:
            return Touch(True, "", q, g + trigger - radius, s)
        slope = (at(s + 1e-5, q)[1] - g) / 1e-5
        if slope > -1e-3 or s - g / slope > max_travel:
            break
        s = s - g / slope
        q, g = at(s, q)
    return Touch(False, reason=f"no contact within {max_travel * 1e3:.0f} mm of travel")
