"""Relations between entities: the laws and inequalities an attachment adds (paper 5.1.3)."""

import numpy as np
import pytest

from bayes_cad_ros.core.distributions import Gaussian, HalfGaussian
from bayes_cad_ros.core.geometry import Cylinder, Face, Sphere, Vertex
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.poses import mat
from bayes_cad_ros.core.relations import FaceOnFace, PointOnFace, polygon_inequalities


def closing_log(parent_entity, child_entity, laws, child_pose, parent_pose=(0, 0, 0, 0, 0, 0), T=0.0):
    """Log terms of one relation closing the cycle world->parent, world->child."""
    g = KinematicGraph()
    keys = ("tx", "ty", "tz", "rx", "ry", "rz")
    g.attach("world", parent_entity, Link("p", pose=dict(zip(keys, parent_pose))))
    g.attach("world", child_entity, Link("c", pose=dict(zip(keys, child_pose))))
    g.attach(parent_entity, child_entity, Link("rel", laws=laws))
    m = Model(g)
    return float(m.log_integrand(np.zeros((1, 0)), np.zeros((1, 1, 0)), T)[0, 0]), m


def test_point_on_face_distance_law_and_polygon():
    law = HalfGaussian(5e-4)
    face = Face.rectangle("f", 0.1, 0.05)
    inside, m = closing_log(face, Vertex("p"), {"tz": law}, (0.02, -0.01, 3e-4, 0, 0, 0))
    assert inside == pytest.approx(float(law.log_pdf(np.array(3e-4))))
    assert m.graph.complexity()["inequality_constraints"] == 4
    outside, _ = closing_log(face, Vertex("p"), {"tz": law}, (0.12, 0.0, 3e-4, 0, 0, 0))
    assert outside == -np.inf                                        # off the polygon
    behind, _ = closing_log(face, Vertex("p"), {"tz": law}, (0.0, 0.0, -1e-4, 0, 0, 0))
    assert behind == -np.inf                                         # inside the part
    relaxed, _ = closing_log(face, Vertex("p"), {"tz": law}, (0.12, 0.0, 3e-4, 0, 0, 0), T=1.0)
    assert np.isfinite(relaxed) and relaxed < inside                 # Fig. 4: relaxed, not removed


def test_general_polygon_equals_rectangle_fast_path():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.15, 0.15, (50, 2))
    rect = Face.rectangle("r", 0.1, 0.05)
    poly = Face("q", [(-0.1, -0.05), (0.1, -0.05), (0.1, 0.05), (-0.1, 0.05)])
    law = Gaussian(0, 1e-3)
    for T in (0.0, 0.5):
        for p in pts[:10]:
            a, _ = closing_log(rect, Vertex("v"), {"tz": law}, (p[0], p[1], 0, 0, 0, 0), T=T)
            b, _ = closing_log(poly, Vertex("v"), {"tz": law}, (p[0], p[1], 0, 0, 0, 0), T=T)
            assert a == pytest.approx(b, abs=1e-12) or (a == b == -np.inf)
    tri = np.array([[0, 0], [1, 0], [0, 1]], dtype=float)
    c = polygon_inequalities(np.array([0.2, 2.0]), np.array([0.2, 0.1]), tri)
    assert np.all(c[0] <= 0) and np.any(c[1] > 0)


def test_face_on_face_uses_the_mating_frame():
    laws = {"tz": Gaussian(0, 5e-4), "rx": Gaussian(0, 0.01), "ry": Gaussian(0, 0.01)}
    a, b = Face.rectangle("a", 0.05, 0.05), Face.rectangle("b", 0.05, 0.05)
    # B facing A: turned by pi about x, 0.2 mm away, spun by 0.3 rad about the normal
    v, m = closing_log(a, b, laws, (0.01, 0.0, 2e-4, np.pi, 0.0, 0.3))
    expected = (Gaussian(0, 5e-4).log_pdf(np.array(2e-4)) + 2 * Gaussian(0, 0.01).log_pdf(np.array(0.0)))
    assert v == pytest.approx(float(expected), abs=1e-9)
    assert isinstance(m.structure.closing[0].relation, FaceOnFace)
    same_dir, _ = closing_log(a, b, laws, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))   # normals not opposite
    assert same_dir < v - 1000
    off, _ = closing_log(a, b, laws, (0.2, 0.0, 2e-4, np.pi, 0.0, 0.0))     # no overlap
    assert off == -np.inf


def test_point_on_sphere_and_cylinder():
    law = Gaussian(0, 1e-3)
    s, _ = closing_log(Sphere("s", 0.1), Vertex("p"), {"distance": law}, (0.0, 0.06, 0.08 + 5e-4, 0, 0, 0))
    d = np.hypot(0.06, 0.08 + 5e-4) - 0.1
    assert s == pytest.approx(float(law.log_pdf(np.array(d))))
    c, m = closing_log(Cylinder("c", 0.05, 0.2), Vertex("p"), {"distance": law}, (0.03, 0.04, 0.09, 0, 0, 0))
    assert c == pytest.approx(float(law.log_pdf(np.array(0.0))), abs=1e-9)
    assert m.graph.complexity()["inequality_constraints"] == 2
    beyond, _ = closing_log(Cylinder("c", 0.05, 0.2), Vertex("p"), {"distance": law}, (0.03, 0.04, 0.11, 0, 0, 0))
    assert beyond == -np.inf


def test_face_from_points_is_the_papers_new_face():
    face, placement = Face.from_points("f", [[0, 0, 0], [0.2, 0, 0], [0.2, 0.1, 0], [0, 0.1, 0]])
    np.testing.assert_allclose(placement[:3], [0.1, 0.05, 0.0])
    T = mat(placement)
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)          # right-hand rule normal
    assert len(face.vertices) == 4
    with pytest.raises(ValueError, match="convex"):
        Face("bad", [(0, 0), (1, 1), (1, 0), (0, 1)])
    assert isinstance(PointOnFace(face, Gaussian(0, 1)).inequality_count(), int)
