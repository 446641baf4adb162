"""The in-place log kernels (rectangle inequality, half-Gaussian) equal their plain formulas bit for bit."""

import math

import numpy as np
import pytest

from bayes_cad_ros.core import distributions as D
from bayes_cad_ros.core.relations import _rectangle_log


def _plain_rectangle(x, y, half, scale, T):
    dx = np.abs(x) - half[..., 0]
    dy = np.abs(y) - half[..., 1]
    if T <= 0.0:
        return np.where((dx <= 0.0) & (dy <= 0.0), 0.0, -np.inf)
    dx = np.maximum(dx, 0.0)
    dy = np.maximum(dy, 0.0)
    w = np.asarray(scale, dtype=float).reshape((-1,) + (1,) * (np.ndim(dx) - 1)) * T
    return -0.5 * (dx * dx + dy * dy) / (w * w)


#: pose shapes (B, P, N) with half sizes (B, P', 1, 2): per individual, and broadcast both ways
SHAPES = [((10, 6, 16), (10, 6, 1, 2)), ((10, 1, 16), (10, 7, 1, 2)), ((10, 5, 4), (10, 1, 1, 2))]


def _poses(rng, shape):
    t = rng.normal(size=shape + (3,)) * 0.1
    t[0, 0, :4, 0] = [np.nan, np.inf, -0.0, 0.0]
    t[1, 0, :2, 2] = [np.nan, -0.0]
    return t


@pytest.mark.parametrize("T", [0.0, 0.5, 3.0])
@pytest.mark.parametrize("shape,half_shape", SHAPES)
def test_rectangle_log_is_the_plain_formula(T, shape, half_shape):
    rng = np.random.default_rng(3)
    t = _poses(rng, shape)
    half = np.abs(rng.normal(size=half_shape)) * 0.1
    scale = np.abs(rng.normal(size=10)) + 0.01
    got = _rectangle_log(t[..., 0], t[..., 1], half, scale, T)
    want = _plain_rectangle(t[..., 0], t[..., 1], half, scale, T)
    assert got.shape == want.shape
    assert np.array_equal(got, want, equal_nan=True)
    assert np.any(got < 0.0) and np.any(got == 0.0)          # both sides of the edges are exercised


@pytest.mark.parametrize("T", [0.0, 0.5, 3.0])
@pytest.mark.parametrize("shape", [s for s, _ in SHAPES])
def test_half_gaussian_log_kernel_is_the_plain_formula(T, shape):
    rng = np.random.default_rng(4)
    x = _poses(rng, shape)[..., 2]
    law = D.HalfGaussian.stack([D.HalfGaussian(abs(rng.normal()) + 0.1, rng.normal() * 0.01) for _ in range(10)])
    s = D._bc(law.sigma, x)
    d = x - D._bc(law.lower, x)
    s_pos = s * (1.0 + T)
    norm = math.log(2.0) - np.log(s_pos) - D._LOG_SQRT_2PI
    got = law.log_kernel(x, T)
    want = D.HalfGaussian._log_kernel_plain(d, s, s_pos, norm, T)
    assert got.shape == want.shape
    assert np.array_equal(got, want, equal_nan=True)
    assert np.any(d < 0.0) and np.any(d > 0.0)


def test_half_gaussian_scalar_is_the_density():
    law = D.HalfGaussian(0.5, 0.1)
    z = (0.4 - 0.1) / 0.5
    assert law.log_kernel(0.4) == pytest.approx(math.log(2.0) - math.log(0.5) - 0.5 * math.log(2 * math.pi) - 0.5 * z * z)
    assert law.log_kernel(0.0) == -np.inf


@pytest.mark.parametrize("P,N", [(5, 16), (5, 4), (1, 7), (5, 1)])
def test_rotate_back_matches_the_written_out_rotation(P, N):
    from bayes_cad_ros.core.model import _rotate_back, _rotate_back_plain
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(5)
    Ru = Rotation.random(10 * P, random_state=6).as_matrix().reshape(10, P, 1, 3, 3)
    d = rng.normal(size=(10, P, N, 3))
    got = _rotate_back(d, Ru)
    want = _rotate_back_plain(d, Ru)
    assert got.shape == want.shape == (10, P, N, 3)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    # Ru^T d: rotating back by Ru recovers d
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", Ru, got), d, atol=1e-13)


@pytest.mark.parametrize("T", [0.0, 0.5, 3.0])
@pytest.mark.parametrize("shape,half_shape", SHAPES)
@pytest.mark.parametrize("strided", [False, True])
def test_compiled_contact_sum_equals_the_numpy_terms(T, shape, half_shape, strided):
    """The fused point-on-rectangle + half-Gaussian kernel equals batch_log_terms summed over the batch."""
    from bayes_cad_ros.core import kernels
    from bayes_cad_ros.core.geometry import Face
    from bayes_cad_ros.core.relations import PointOnFace
    assert kernels.available()
    rng = np.random.default_rng(7)
    t = _poses(rng, shape)
    half = np.abs(rng.normal(size=half_shape)) * 0.1 + 0.05
    law = D.HalfGaussian.stack([D.HalfGaussian(abs(rng.normal()) * 0.05 + 0.01, rng.normal() * 0.01)
                                for _ in range(10)])
    # most samples feasible (inside every rectangle, above every contact's edge), some not
    feasible = rng.uniform(size=t.shape[1:3]) < 0.7
    t[..., :2] = np.where(feasible[None, ..., None], 0.04 * np.tanh(t[..., :2]), t[..., :2])
    t[..., 2] = np.where(feasible[None], law.lower[:, None, None] + np.abs(t[..., 2]), t[..., 2])
    if strided:                          # the arc kernel's component-major layout
        t = np.moveaxis(np.ascontiguousarray(np.moveaxis(t, -1, 0)), 0, -1)
    scale = np.abs(rng.normal(size=10)) + 0.01
    face = Face.rectangle("f", 0.1, 0.05)
    rel = PointOnFace(face, D.HalfGaussian(0.5))
    assert face.half_sizes is not None
    want = rel.batch_log_terms(t, None, half, [law], scale, T).sum(axis=0)
    got = rel.batch_log_sum(t, None, half, [law], scale, T, kernels=kernels)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_array_equal(np.isneginf(got), np.isneginf(want))
    ok = np.isfinite(want)
    assert ok.sum() > 0 and (T > 0 or (~ok).sum() > 0)
    np.testing.assert_allclose(got[ok], want[ok], rtol=1e-14, atol=0)
    assert rel.batch_log_sum(t, None, half, [law], scale, T) is not got
    np.testing.assert_array_equal(rel.batch_log_sum(t, None, half, [law], scale, T), want)


@pytest.mark.parametrize("T", [0.0, 0.5])
def test_compiled_contact_sum_of_a_zero_size_face_is_the_numpy_one(T):
    """A zero face scale (a degenerate face) divides by zero at T > 0: -inf or NaN as numpy, never an exception."""
    from bayes_cad_ros.core import kernels
    from bayes_cad_ros.core.geometry import Face
    from bayes_cad_ros.core.relations import PointOnFace
    assert kernels.available()
    rng = np.random.default_rng(3)
    t = _poses(rng, (3, 2, 4))
    t[0, :, :2] = 0.0                    # on the face's centre: 0 / 0 at T > 0
    half = np.zeros((3, 1, 1, 2))
    law = D.HalfGaussian.stack([D.HalfGaussian(0.01, -1.0) for _ in range(3)])
    scale = np.array([0.0, 0.0, 0.02])
    rel = PointOnFace(Face.rectangle("f", 0.1, 0.05), D.HalfGaussian(0.5))   # the sizes come as half, scale
    with np.errstate(divide="ignore", invalid="ignore"):
        want = rel.batch_log_terms(t, None, half, [law], scale, T).sum(axis=0)
    got = rel.batch_log_sum(t, None, half, [law], scale, T, kernels=kernels)
    assert T == 0 or np.isnan(want).any()
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_array_equal(got[~np.isnan(want)], want[~np.isnan(want)])
