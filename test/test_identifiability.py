"""Identifiability: SVD of the prior-scaled, whitened measurement Jacobian; weak directions."""

import numpy as np
import pytest

from bayes_cad_ros.core.distributions import Gaussian
from bayes_cad_ros.core.geometry import Face, Vertex
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.identifiability import analyse, identifiability, measurement_jacobian
from bayes_cad_ros.core.model import Model


def test_linear_toy_with_a_known_null_direction():
    # a and b enter only through a + b: the direction (1, -1, 0) is unobservable
    J = np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
    r = analyse(J, [1.0, 1.0, 1.0], ["a", "b", "c"])
    np.testing.assert_allclose(r["singular_values"], [np.sqrt(10.0), 3.0, 0.0], atol=1e-12)
    assert r["rank"] == 2 and r["condition_number"] == float("inf") and r["observability_index_o1"] == 0.0
    (weak,) = r["weak_directions"]
    assert [p["name"] for p in weak["parameters"]] == ["a", "b"] or [p["name"] for p in weak["parameters"]] == ["b", "a"]
    for p in weak["parameters"]:
        assert p["weight"] == pytest.approx(0.5, abs=1e-12)
    assert weak["parameters"][0]["component"] == pytest.approx(-weak["parameters"][1]["component"])
    assert weak["predicted_posterior_to_prior_std"] == pytest.approx(1.0)
    assert "is not determined by the data" in weak["message"]
    assert [d["weak"] for d in r["directions"]] == [False, False, True]


def test_prior_scaling_moves_the_weights():
    # prior std of a twice b's: in prior-scaled units u_a = a / 2, the null vector is (1, -2)/sqrt(5)
    J = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 3.0]])
    r = analyse(J, [2.0, 1.0, 1.0], ["a", "b", "c"])
    w = {p["name"]: p["weight"] for p in r["weak_directions"][0]["parameters"]}
    assert w == pytest.approx({"b": 0.8, "a": 0.2}, abs=1e-12)


def test_full_rank_indices_and_noise_whitening():
    J = np.diag([1.0, 2.0, 4.0])
    r = analyse(J, [1.0, 1.0, 1.0], ["a", "b", "c"])
    assert r["condition_number"] == pytest.approx(4.0)
    assert r["observability_index_o1"] == pytest.approx(2.0 / np.sqrt(3.0))          # (1 2 4)^(1/3) / sqrt(3)
    assert [d["weak"] for d in r["directions"]] == [False, False, False]
    half = analyse(J, [1.0, 1.0, 1.0], ["a", "b", "c"], noise_cov=np.full(3, 4.0))   # noise std 2
    np.testing.assert_allclose(half["singular_values"], [2.0, 1.0, 0.5])
    assert [d["weak"] for d in half["directions"]] == [False, False, True]
    full = analyse(J, [1.0, 1.0, 1.0], ["a", "b", "c"], noise_cov=4.0 * np.eye(3))
    np.testing.assert_allclose(full["singular_values"], half["singular_values"])


def test_measured_ratios_from_a_posterior_covariance():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(6, 4))
    J[:, 3] = J[:, 2]                      # c and d enter together
    D = np.array([0.5, 2.0, 1.0, 1.0])
    Jt = J * D
    post = np.diag(D) @ np.linalg.inv(np.eye(4) + Jt.T @ Jt) @ np.diag(D)      # exact linear-Gaussian posterior
    r = analyse(J, D, list("abcd"), posterior_cov=post)
    for d in r["directions"]:
        assert d["posterior_to_prior_std"] == pytest.approx(d["predicted_posterior_to_prior_std"], rel=1e-9)
    assert r["weak_directions"][0]["posterior_to_prior_std"] == pytest.approx(1.0, rel=1e-9)
    ratios = {p["name"]: p["posterior_to_prior_std"] for p in r["parameters"]}
    np.testing.assert_allclose([ratios[n] for n in "abcd"], np.sqrt(np.diag(post)) / D)
    prior = analyse(J, D, list("abcd"), posterior_cov=np.diag(D ** 2))
    assert all(d["posterior_to_prior_std"] == pytest.approx(1.0) for d in prior["directions"])


def _point_graph(sigma=1e-4, floor_sigma=3e-4):
    """A point (px, py, pz) touched on a floor (normal z, height free) and on a wall (normal x)."""
    g = KinematicGraph("world")
    for n in ("px", "py", "pz"):
        g.add_unknown(n, Gaussian(0.0, 0.01))
    h = g.add_free("floor_h", Gaussian(0.0, floor_sigma), unit="m")
    floor, wall = Face.rectangle("floor", 1.0, 1.0), Face.rectangle("wall", 1.0, 1.0)
    g.attach("world", floor, Link("floor/place", pose={"tz": h}))
    g.attach("world", wall, Link("wall/place", pose={"ry": np.pi / 2}))    # normal +x
    for k in range(2):
        tip = Vertex(f"p{k}")
        g.attach("world", tip, Link(f"p{k}/place", pose={"tx": "px", "ty": "py", "tz": "pz"}))
        g.attach(floor if k == 0 else wall, tip, Link(f"p{k}/touch", laws={"tz": Gaussian(0.0, sigma)}))
    return g


def test_model_jacobian_and_free_variables_as_noise():
    sigma, floor_sigma = 1e-4, 3e-4
    m = Model(_point_graph(sigma, floor_sigma))
    x = np.array([0.001, -0.002, 0.0005])
    J, JL, sd = measurement_jacobian(m, x)
    order = [m.x_names.index(n) for n in ("px", "py", "pz")]
    np.testing.assert_allclose(np.abs(J[:, order]), [[0, 0, 1], [1, 0, 0]], atol=1e-9)
    np.testing.assert_allclose(np.abs(JL[:, 0]), [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(sd, [sigma, sigma])
    r = identifiability(m, x)
    (weak,) = r["weak_directions"]
    assert weak["parameters"][0]["name"] == "py" and weak["parameters"][0]["weight"] == pytest.approx(1.0)
    # pz is seen through the floor, whose height is uncertain: its noise is sqrt(sigma^2 + floor_sigma^2)
    np.testing.assert_allclose(sorted(r["singular_values"], reverse=True)[:2],
                               [0.01 / sigma, 0.01 / np.hypot(sigma, floor_sigma)], rtol=1e-6)
