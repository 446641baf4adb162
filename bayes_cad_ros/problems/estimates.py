"""Poses of estimated frames at the MAP, with covariances from the posterior samples.

Covariances are in REP 103 / ``geometry_msgs/PoseWithCovariance`` order: position x, y,
z, then rotation about the fixed X, Y, Z axes, the rotation deviation of a sample being
the rotation vector of ``R_sample R_map^T``.
"""

import numpy as np
from scipy.spatial.transform import Rotation


def frame_poses_at(model, frame, X):
    """Poses (P, 4, 4) of one frame in the root frame for unknowns X (P, dx), nominal free values."""
    X = np.atleast_2d(X)
    L = model.l_moments()[0][None, None, :] if model.dl else np.zeros((1, 1, 0))
    T = model.frame_poses([frame], X, L)[0]               # (P?, 1, 4, 4)
    return np.broadcast_to(T, (X.shape[0], 1, 4, 4))[:, 0]


def frame_estimate(model, frame, x_map, samples):
    """MAP pose and 6x6 covariance of ``frame`` (dict of plain lists)."""
    T = frame_poses_at(model, frame, x_map[None])[0]
    S = frame_poses_at(model, frame, samples)
    dp = S[:, :3, 3] - T[:3, 3]
    dr = Rotation.from_matrix(np.einsum("nij,kj->nik", S[:, :3, :3], T[:3, :3])).as_rotvec()
    D = np.concatenate([dp, dr], axis=1)
    cov = np.cov(D, rowvar=False) if len(D) > 1 else np.zeros((6, 6))
    q = Rotation.from_matrix(T[:3, :3]).as_quat()            # x, y, z, w
    return {"frame": frame, "position": T[:3, 3].tolist(), "orientation_xyzw": q.tolist(),
            "covariance": cov.reshape(-1).tolist(), "matrix": T.tolist()}
