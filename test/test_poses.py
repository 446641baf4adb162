"""Pose 6-vectors and transforms: conventions, batching, inverses."""

import numpy as np
from scipy.spatial.transform import Rotation

from bayes_cad_ros.core import poses


def random_vectors(rng, shape):
    v = rng.normal(size=shape + (6,))
    v[..., 4] = rng.uniform(-1.2, 1.2, size=shape)    # stay away from the ry = +-pi/2 singularity
    return v


def test_rotation_is_intrinsic_xyz():
    rng = np.random.default_rng(0)
    v = random_vectors(rng, (20,))
    R = poses.mat(v)[:, :3, :3]
    ref = Rotation.from_euler("XYZ", v[:, 3:]).as_matrix()
    np.testing.assert_allclose(R, ref, atol=1e-12)


def test_mat_vect_round_trip_batched():
    rng = np.random.default_rng(1)
    v = random_vectors(rng, (4, 5))
    v[..., 3:] = (v[..., 3:] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(poses.vect(poses.mat(v)), v, atol=1e-10)


def test_batch_equals_loop():
    rng = np.random.default_rng(2)
    v = random_vectors(rng, (3, 7))
    M = poses.mat(v)
    for i in range(3):
        for j in range(7):
            np.testing.assert_array_equal(M[i, j], poses.mat(v[i, j]))
    Minv = poses.invert(M)
    for i in range(3):
        for j in range(7):
            np.testing.assert_allclose(Minv[i, j], np.linalg.inv(M[i, j]), atol=1e-12)


def test_relative_and_compose():
    rng = np.random.default_rng(3)
    A2W = poses.mat(random_vectors(rng, (5,)))
    B2W = poses.mat(random_vectors(rng, (5,)))
    B2A = poses.relative(A2W, B2W)
    np.testing.assert_allclose(poses.compose(A2W, B2A), B2W, atol=1e-12)
    np.testing.assert_allclose(B2A, np.linalg.inv(A2W) @ B2W, atol=1e-12)


def test_one_link_is_one_modified_dh_step():
    # Tz(d) Tx(a) Rx(alpha) Rz(theta) == mat(a, 0, d, alpha, 0, theta)
    d, a, alpha, theta = 0.42, 0.45, -np.pi / 2, 0.3
    Tz = poses.mat([0, 0, d, 0, 0, 0])
    Tx = poses.mat([a, 0, 0, 0, 0, 0])
    Rx = poses.mat([0, 0, 0, alpha, 0, 0])
    Rz = poses.mat([0, 0, 0, 0, 0, theta])
    np.testing.assert_allclose(Tz @ Tx @ Rx @ Rz, poses.mat([a, 0, d, alpha, 0, theta]), atol=1e-14)


def test_transform_points():
    rng = np.random.default_rng(4)
    T = poses.mat(random_vectors(rng, (6,)))
    p = rng.normal(size=(6, 3))
    expected = np.einsum("nij,nj->ni", T, np.c_[p, np.ones(6)])[:, :3]
    np.testing.assert_allclose(poses.transform_points(T, p), expected, atol=1e-12)
