"""Pose 6-vectors and 4x4 homogeneous transforms, batched over leading axes.

Convention (used everywhere in the package):

* A pose 6-vector is ``(tx, ty, tz, rx, ry, rz)`` in metres and radians.
* The rotation is the intrinsic X-Y-Z Euler sequence, ``R = Rx(rx) @ Ry(ry) @ Rz(rz)``
  (``scipy.spatial.transform.Rotation.from_euler("XYZ", ...)``).  With this order the
  z axis of the child frame is ``Rx(rx) Ry(ry) e_z``: the tilt of a face normal depends
  on ``rx, ry`` only, and ``rz`` is the free spin about the normal.  This is what makes
  the paper's face-on-face law "Gaussians on tz, rx, ry; tx, ty, rz free" separable.
  It is also exactly one (modified) DH step: ``Tz(d) Tx(a) Rx(alpha) Rz(theta)`` is the
  pose ``(a, 0, d, alpha, 0, theta)``.
* ``mat(v)`` is the transform ``A2B`` that maps coordinates in the child frame ``A`` to
  the parent frame ``B`` (the pose of ``A`` expressed in ``B``, pytransform3d's naming).
  Composition is plain matrix product: ``C2A = B2A @ C2B``.
* ``vect`` is singular at ``ry = +-pi/2`` (gimbal lock), like any Euler sequence.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

PARAMS = ("tx", "ty", "tz", "rx", "ry", "rz")
UNITS = ("m", "m", "m", "rad", "rad", "rad")


def rotation_matrix(rx: ArrayLike, ry: ArrayLike, rz: ArrayLike) -> np.ndarray:
    """Return ``Rx(rx) @ Ry(ry) @ Rz(rz)`` for broadcastable angle arrays.

    Parameters
    ----------
    rx, ry, rz : array_like (...,)
        Angles (rad) about the fixed x, y and z axes, broadcast against each other.

    Returns
    -------
    R : (..., 3, 3) array
        Rotation matrices.
    """
    rx, ry, rz = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (rx, ry, rz)))
    ca, sa = np.cos(rx), np.sin(rx)
    cb, sb = np.cos(ry), np.sin(ry)
    cc, sc = np.cos(rz), np.sin(rz)
    R = np.empty(rx.shape + (3, 3))
    R[..., 0, 0] = cb * cc
    R[..., 0, 1] = -cb * sc
    R[..., 0, 2] = sb
    R[..., 1, 0] = ca * sc + sa * sb * cc
    R[..., 1, 1] = ca * cc - sa * sb * sc
    R[..., 1, 2] = -sa * cb
    R[..., 2, 0] = sa * sc - ca * sb * cc
    R[..., 2, 1] = sa * cc + ca * sb * sc
    R[..., 2, 2] = ca * cb
    return R


def euler_from_matrix(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`rotation_matrix`.

    Parameters
    ----------
    R : (..., 3, 3) array
        Rotation matrices.

    Returns
    -------
    rx, ry, rz : (...,) arrays
        Angles (rad), ``ry`` in [-pi/2, pi/2].
    """
    rx = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    ry = np.arctan2(R[..., 0, 2], np.hypot(R[..., 0, 0], R[..., 0, 1]))
    rz = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    return rx, ry, rz


def mat(v: ArrayLike) -> np.ndarray:
    """Pose 6-vector(s) to homogeneous transform(s).

    Parameters
    ----------
    v : array_like (..., 6)
        ``(tx, ty, tz, rx, ry, rz)``: translation (m), then angles as in :func:`rotation_matrix`.

    Returns
    -------
    T : (..., 4, 4) array
    """
    v = np.asarray(v, dtype=float)
    if v.shape[-1] != 6:
        raise ValueError(f"a pose vector has 6 components, got shape {v.shape}")
    T = np.zeros(v.shape[:-1] + (4, 4))
    T[..., :3, :3] = rotation_matrix(v[..., 3], v[..., 4], v[..., 5])
    T[..., :3, 3] = v[..., :3]
    T[..., 3, 3] = 1.0
    return T


def vect(T: np.ndarray) -> np.ndarray:
    """Homogeneous transform(s) to pose 6-vector(s) (inverse of :func:`mat`).

    Parameters
    ----------
    T : (..., 4, 4) array

    Returns
    -------
    v : (..., 6) array
        ``(tx, ty, tz, rx, ry, rz)``.
    """
    T = np.asarray(T, dtype=float)
    rx, ry, rz = euler_from_matrix(T[..., :3, :3])
    return np.concatenate([T[..., :3, 3], np.stack([rx, ry, rz], axis=-1)], axis=-1)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s), using ``R^T`` rather than a general inverse.

    Parameters
    ----------
    T : (..., 4, 4) array
        Rigid transforms.

    Returns
    -------
    (..., 4, 4) array
    """
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(np.broadcast_shapes(T.shape))
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Multiply broadcastable transform stacks left to right (B2A then C2B gives C2A).

    Parameters
    ----------
    *transforms : (..., 4, 4) arrays
        At least one, broadcast against each other.

    Returns
    -------
    (..., 4, 4) array
    """
    out = np.asarray(transforms[0], dtype=float)
    for T in transforms[1:]:
        out = np.matmul(out, T)
    return out


def transform_points(A2B: np.ndarray, points_A: np.ndarray) -> np.ndarray:
    """Map points given in frame A to frame B.

    Parameters
    ----------
    A2B : (..., 4, 4) array
        Pose of A in B.
    points_A : (..., 3) array
        Points in A, broadcast against ``A2B``.

    Returns
    -------
    (..., 3) array
        The points in B.
    """
    A2B = np.asarray(A2B, dtype=float)
    return np.einsum("...ij,...j->...i", A2B[..., :3, :3], points_A) + A2B[..., :3, 3]


def relative(A2W: np.ndarray, B2W: np.ndarray) -> np.ndarray:
    """Pose of B in A, ``B2A = inv(A2W) @ B2W``, for broadcastable stacks.

    Parameters
    ----------
    A2W, B2W : (..., 4, 4) arrays
        Rigid poses of A and B in a common frame W.

    Returns
    -------
    B2A : (..., 4, 4) array
    """
    A2W = np.asarray(A2W, dtype=float)
    B2W = np.asarray(B2W, dtype=float)
    Rt = np.swapaxes(A2W[..., :3, :3], -1, -2)
    shape = np.broadcast_shapes(A2W.shape, B2W.shape)
    out = np.zeros(shape)
    out[..., :3, :3] = np.matmul(Rt, B2W[..., :3, :3])
    out[..., :3, 3] = np.einsum("...ij,...j->...i", Rt, B2W[..., :3, 3] - A2W[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def wrap_angle(a: ArrayLike) -> np.ndarray:
    """Wrap angles to [-pi, pi).

    Parameters
    ----------
    a : array_like (...,)
        Angles (rad).

    Returns
    -------
    (...,) array
    """
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
