"""Kinematics of a robot placement: closed-form IK, branches, centred yaw, manipulability.

Helpers of the design problem (:mod:`.design`), pure numpy on top of
:class:`~bayes_cad_ros.core.robots.SerialChain`:

* :func:`closed_form_ik`: the eight inverse-kinematics solutions of an RX90-type arm
  (standard DH with ``a1 = a3 = 0``, ``d2 = d3 = d5 = 0``, alphas ``-pi/2, 0, pi/2,
  -pi/2, pi/2``: a spherical wrist, no shoulder offset) for a tool on the flange z axis.
  The tool point and axis do not depend on joint 6 (the spin is free), which is set to 0.
* :func:`centred_yaw`: the base yaw that puts joint 1 mid-range for a set of targets.
  The base yaw and joint 1 turn about the same axis, so a yaw change is a joint-1 shift:
  it changes no lever arm and no joint-zero effect, only which joint-1 values the limits
  allow.
* :func:`manipulability`: Yoshikawa's ``sqrt(det(J J^T))`` of the 6 x 6 geometric
  Jacobian at the tool point.
"""

import math
from typing import Any

import numpy as np

from ..core.poses import invert, mat, wrap_angle

# branch index b = 4 * (shoulder == -1) + 2 * (elbow == -1) + (wrist == -1)
BRANCH_LABELS = [(s, e, f) for s in (1, -1) for e in (1, -1) for f in (1, -1)]
ARM_SETS = [(s, e) for s in (1, -1) for e in (1, -1)]          # shoulder x elbow, wrist chosen per set


def rx90_geometry(arm: Any) -> tuple[float, float, float, float, np.ndarray]:
    """Return ``(d1, a2, d4, tool_z, offsets)`` of an RX90-type chain, or raise ValueError.

    The chain's joint origins hold the DH rows shifted by one (see :mod:`..core.robots`):
    joint ``i + 1``'s origin is row ``i``'s ``(a, 0, d, alpha, 0, 0)``; the tool holds the
    last row and the tool offset.
    """
    if arm.n != 6 or any(j.kind != "revolute" for j in arm.joints) or len(arm.all_joints) != 6:
        raise ValueError(f"robot {arm.name!r}: the closed-form IK needs six revolute joints")
    o = [np.asarray(j.origin, dtype=float) for j in arm.joints] + [np.asarray(arm.tool, dtype=float)]
    want = [(None, 0, None, -math.pi / 2), (None, 0, 0, 0), (0, 0, 0, math.pi / 2), (0, 0, None, -math.pi / 2),
            (0, 0, 0, math.pi / 2), (0, 0, None, 0)]
    ok = np.allclose(o[0], 0.0) and np.allclose(o[6][[0, 1, 3, 4]], 0.0)
    for row, (a, ty, d, alpha) in zip(o[1:], want):
        ok &= abs(row[1]) < 1e-12 and abs(row[4]) < 1e-12 and abs(row[5]) < 1e-12 and abs(row[3] - alpha) < 1e-9
        ok &= (a is None or abs(row[0] - a) < 1e-12) and (d is None or abs(row[2] - d) < 1e-12)
    ok &= abs(o[1][0]) < 1e-12 and abs(o[3][0]) < 1e-12 and abs(o[5][0]) < 1e-12 and abs(o[6][0]) < 1e-12
    if not ok:
        raise ValueError(f"robot {arm.name!r}: the closed-form IK covers RX90-type arms (spherical wrist, "
                         "no shoulder offset, tool on the flange z axis); this chain is not one")
    return float(o[1][2]), float(o[2][0]), float(o[4][2]), float(o[6][2]), np.array([j.offset for j in arm.joints])


def wrist_centres(arm: Any, T: np.ndarray) -> np.ndarray:
    """Wrist centres (..., 3) of tool targets T (..., 4, 4): the tool point minus the wrist-tool length."""
    _, _, _, dt, _ = rx90_geometry(arm)
    return T[..., :3, 3] - dt * T[..., :3, 2]


def closed_form_ik(arm: Any, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All IK solutions of the tool point and axis for targets T (..., 4, 4) in the base's parent frame.

    Returns ``q`` (..., 8, 6) wrapped to [-pi, pi) in :data:`BRANCH_LABELS` order and
    ``reach`` (..., 8), False where the wrist centre is out of reach.  Joint limits are
    not applied.  ``q[..., 5] = 0``: the tool point and axis do not depend on joint 6.
    """
    d1, a2, d4, dt, offs = rx90_geometry(arm)
    T = np.asarray(T, dtype=float)
    z = T[..., :3, 2]                                             # the parent frame's, like fk's
    Tb = invert(mat(arm.base)) @ T
    w = Tb[..., :3, 3] - dt * Tb[..., :3, 2]                      # wrist centre in the base frame
    shape = T.shape[:-2]
    q_out = np.zeros(shape + (8, 6))
    reach = np.zeros(shape + (8,), dtype=bool)
    k = 0
    for s in (1, -1):
        rho = s * np.hypot(w[..., 0], w[..., 1])
        th1 = np.arctan2(s * w[..., 1], s * w[..., 0])
        h = d1 - w[..., 2]
        cg = (rho ** 2 + h ** 2 - a2 ** 2 - d4 ** 2) / (2 * a2 * d4)
        ok = np.abs(cg) <= 1.0
        gam = np.arccos(np.clip(cg, -1.0, 1.0))
        for e in (1, -1):
            # planar two-link: (rho, h) = a2 u + d4 v, v = u turned by e * gamma
            beta = np.arctan2(d4 * e * np.sin(gam), a2 + d4 * np.cos(gam))
            q = np.zeros(shape + (6,))
            q[..., 0] = th1 - offs[0]
            q[..., 1] = np.arctan2(h, rho) - beta - offs[1]
            q[..., 2] = e * gam + math.pi / 2 - offs[2]
            R3 = (arm.fk(q, upto=3) @ mat(arm.joints[3].origin))[..., :3, :3]
            z3 = np.einsum("...ji,...j->...i", R3, z)                 # tool axis in DH frame 3
            for f in (1, -1):
                qq = q.copy()
                qq[..., 3] = np.arctan2(f * z3[..., 1], f * z3[..., 0]) - offs[3]
                qq[..., 4] = f * np.arccos(np.clip(z3[..., 2], -1.0, 1.0)) - offs[4]
                qq[..., 5] = 0.0
                q_out[..., k, :] = wrap_angle(qq)
                reach[..., k] = ok
                k += 1
    return q_out, reach


def placement_matrix(x: Any, y: Any, yaw: Any, z: float = 0.0) -> np.ndarray:
    """Return base poses (..., 4, 4) on the floor: translation (x, y, z), rotation yaw about z."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, yaw)))
    v = np.zeros(x.shape + (6,))
    v[..., 0], v[..., 1], v[..., 2], v[..., 5] = x, y, z, yaw
    return mat(v)


def centred_yaw(wrist_world: np.ndarray, x: Any, y: Any, shoulder: int) -> np.ndarray:
    """Yaw (...,) that puts joint 1 mid-range for wrist centres (B, 3) seen from bases at (x, y).

    The circular mean of the wrist-centre bearings, plus pi for the back-reaching shoulder.
    """
    x = np.asarray(x, dtype=float)[..., None]
    y = np.asarray(y, dtype=float)[..., None]
    a = np.arctan2(wrist_world[:, 1] - y, wrist_world[:, 0] - x)
    mean = np.arctan2(np.sin(a).mean(axis=-1), np.cos(a).mean(axis=-1))
    return wrap_angle(mean + (0.0 if shoulder > 0 else math.pi))


def limit_margin(arm: Any, q: np.ndarray) -> np.ndarray:
    """Smallest distance (...,) of joints q (..., 6) to their limits (negative: outside)."""
    lo = np.array([j.limits[0] for j in arm.joints])
    hi = np.array([j.limits[1] for j in arm.joints])
    return np.min(np.minimum(q - lo, hi - q), axis=-1)


def geometric_jacobian(arm: Any, q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (..., 6, 6) at the tool point in the base's parent frame (rows v then w)."""
    q = np.asarray(q, dtype=float)
    p = arm.fk(q)[..., :3, 3]
    cols = []
    for i in range(1, arm.n + 1):
        Ti = arm.fk(q, upto=i)                  # after joint i: z is its axis, the origin is on it
        zi, oi = Ti[..., :3, 2], Ti[..., :3, 3]
        cols.append(np.concatenate([np.cross(zi, p - oi), zi], axis=-1))
    return np.stack(cols, axis=-1)


def manipulability(arm: Any, q: np.ndarray) -> np.ndarray:
    """Yoshikawa manipulability ``sqrt(det(J J^T))`` (...,) of joints q (..., 6)."""
    J = geometric_jacobian(arm, q)
    return np.sqrt(np.abs(np.linalg.det(J @ np.swapaxes(J, -1, -2))))
