"""Poses of estimated frames at the MAP, with covariances from the posterior samples.

Covariances are in REP 103 / ``geometry_msgs/PoseWithCovariance`` order: position x, y,
z, then rotation about the fixed X, Y, Z axes, the rotation deviation of a sample being
the rotation vector of ``R_sample R_map^T``.
"""

from typing import Any

import numpy as np

from ..core.model import Model


def frame_poses_at(model: Model, frame: str, X: np.ndarray) -> np.ndarray:
    """Return the poses of one frame in the root frame, free variables at their means.

    Parameters
    ----------
    model : Model
        Compiled with ``frame`` among its frames.
    frame : str
    X : ndarray, shape (P, dx) or (dx,)
        Unknowns.

    Returns
    -------
    ndarray, shape (P, 4, 4)
    """
    X = np.atleast_2d(X)
    L = model.l_moments()[0][None, None, :] if model.dl else np.zeros((1, 1, 0))
    T = model.frame_poses([frame], X, L)[0]               # (P?, 1, 4, 4)
    return np.broadcast_to(T, (X.shape[0], 1, 4, 4))[:, 0]


def frame_estimate(model: Model, frame: str, x_map: np.ndarray, samples: np.ndarray) -> dict[str, Any]:
    """Return the MAP pose of ``frame`` and its 6x6 covariance over the posterior samples.

    Parameters
    ----------
    model : Model
    frame : str
    x_map : ndarray, shape (dx,)
    samples : ndarray, shape (S, dx)
        Equally weighted posterior samples of the unknowns.

    Returns
    -------
    dict
        ``frame``, ``position`` (3), ``orientation_xyzw`` (4), ``covariance`` (36, REP 103
        order: x y z then rotations about X Y Z) and ``matrix`` (4x4), as plain lists.
    """
    from scipy.spatial.transform import Rotation      # lazy: scipy.spatial costs ~0.1 s to import
    T = frame_poses_at(model, frame, x_map[None])[0]
    S = frame_poses_at(model, frame, samples)
    dp = S[:, :3, 3] - T[:3, 3]
    dr = Rotation.from_matrix(np.einsum("nij,kj->nik", S[:, :3, :3], T[:3, :3])).as_rotvec()
    D = np.concatenate([dp, dr], axis=1)
    cov = np.cov(D, rowvar=False) if len(D) > 1 else np.zeros((6, 6))
    q = Rotation.from_matrix(T[:3, :3]).as_quat()            # x, y, z, w
    return {"frame": frame, "position": T[:3, 3].tolist(), "orientation_xyzw": q.tolist(),
            "covariance": cov.reshape(-1).tolist(), "matrix": T.tolist()}
