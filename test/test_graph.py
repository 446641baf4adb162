"""The kinematic graph: fundamental cycles, closing links, complexity, errors."""

import numpy as np
import pytest

from bayes_cad_ros.core.distributions import Fixed, Gaussian, HalfGaussian, Uniform
from bayes_cad_ros.core.geometry import Face, Vertex
from bayes_cad_ros.core.graph import GraphError, KinematicGraph, Link

FREE = Uniform(-np.pi, np.pi)


def full_laws(**over):
    laws = {"tx": Gaussian(0, 1e-3), "ty": Gaussian(0, 1e-3), "tz": Gaussian(0, 1e-3),
            "rx": FREE, "ry": FREE, "rz": FREE}
    laws.update(over)
    return laws


def test_cycle_count_is_m_minus_n_plus_one():
    g = KinematicGraph()
    g.add_unknown("x", Uniform(-1, 1))
    g.attach("world", "a", Link("wa", pose={"tx": "x"}))
    g.attach("a", "b", Link("ab", pose={"ty": 0.1}))
    g.attach("world", "c", Link("wc", pose={"tz": 0.2}))
    g.attach("b", "c", Link("bc", laws=full_laws()))
    g.attach("a", "c", Link("ac", laws=full_laws()))
    s = g.compile()
    n, m = len(g.frames), len(g.links)
    assert len(s.closing) == m - n + 1 == 2
    assert {lk.name for lk in s.closing} == {"bc", "ac"}
    for lk, cyc in zip(s.closing, s.cycles):
        assert cyc[0] == lk.name and len(cyc) >= 3


def test_paper_graph_counts(paper_graph):
    c = paper_graph.complexity()
    assert c["cycles"] == len(paper_graph.links) - len(paper_graph.frames) + 1 == 10
    assert c["optimization_dim"] == 6
    # the joint zeros are one arm's: shared by the ten cycles, not one copy per contact
    assert c["integration_dim"] == 6
    assert c["inequality_constraints"] == 40          # four polygon edges per contact
    assert c["frames"] == 78


def test_closing_link_is_never_one_with_unknowns_or_shared_variables(paper_graph):
    s = paper_graph.compile()
    for lk in s.closing:
        assert lk.name.endswith("/contact")
        assert lk.relation.kind == "point_on_face"


def test_from_status_is_the_papers_new_link():
    g = KinematicGraph()
    lk = Link.from_status("box", "XXFFFX", [Uniform(0.8, 1.0), Uniform(-1, -0.8), 0.0, 0.0, 0.0, Uniform(0, 1.5)])
    g.attach("world", "box", lk)
    assert set(g.variables) == {"box.tx", "box.ty", "box.rz"}
    assert g.variables["box.rz"].unit == "rad" and g.variables["box.tx"].unit == "m"


def test_status_vector_of_wrong_length_names_the_link():
    with pytest.raises(GraphError, match=r"link 'j1'.*3 entries, expected 6"):
        Link.from_status("j1", "XXF", [Uniform(0, 1)] * 3)


def test_unconnected_frame_is_an_error():
    g = KinematicGraph()
    g.attach("world", "a", Link("wa"))
    g.attach("island", "b", Link("ib"))
    with pytest.raises(GraphError, match=r"frame 'island' is not connected to the root frame 'world'"):
        g.compile()


def test_cycle_that_cannot_be_closed_names_a_link():
    g = KinematicGraph()
    g.add_unknown("x", Uniform(-1, 1))
    g.add_unknown("y", Uniform(-1, 1))
    g.attach("world", "a", Link("wa", pose={"tx": "x"}))
    g.attach("world", "b", Link("wb", pose={"tx": "y"}))
    g.attach("a", "b", Link("ab", pose={"ty": "x"}))
    with pytest.raises(GraphError, match=r"cycle through link '(wa|wb|ab)' cannot be closed"):
        g.compile()


def test_shared_free_variable_link_cannot_close_a_cycle():
    g = KinematicGraph()
    g.add_free("zero", Gaussian(0, 0.01))
    g.attach("world", "a", Link("wa", pose={"rz": "zero"}))
    g.attach("world", "b", Link("wb", pose={"rz": "zero"}))
    g.attach("a", "b", Link("ab", pose={"tx": 0.1}))
    with pytest.raises(GraphError, match="cannot be closed"):
        g.compile()


def test_undeclared_variable_and_bad_parameters():
    g = KinematicGraph()
    g.attach("world", "a", Link("wa", pose={"tx": "nope"}))
    with pytest.raises(GraphError, match=r"link 'wa': parameter tx refers to undeclared variable 'nope'"):
        g.compile()
    with pytest.raises(GraphError, match=r"unknown pose parameter 'tw'"):
        Link("bad", pose={"tw": 1.0})
    with pytest.raises(GraphError, match="both a value and a law"):
        Link("bad", pose={"tx": 1.0}, laws={"tx": Gaussian(0, 1)})
    g2 = KinematicGraph()
    g2.attach("world", "a", Link("l1"))
    with pytest.raises(GraphError, match="attached twice"):
        g2.attach("world", "b", Link("l1"))


def test_relation_needs_its_laws():
    g = KinematicGraph()
    face = Face.rectangle("f", 0.1, 0.1)
    tip = Vertex("tip")
    g.attach("world", face, Link("place"))
    with pytest.raises(GraphError, match=r"link 'touch'.*needs laws \['tz'\]"):
        g.attach(face, tip, Link("touch"))
    lk = g.attach(face, tip, Link("touch2", laws={"tz": HalfGaussian(5e-4)}))
    assert lk.relation.kind == "point_on_face" and lk.relation.inequality_count() == 4


def test_fixed_law_and_plain_closing_link():
    g = KinematicGraph()
    g.attach("world", "a", Link("wa", pose={"tx": 0.5}))
    g.attach("world", "a2", Link("wa2", pose={"tx": 0.5}))
    g.attach("a", "a2", Link("close", laws=full_laws(ty=Fixed(0.0))))
    s = g.compile()
    assert s.closing[0].name == "close" and s.closing[0].relation.kind == "pose"


def test_expressions_pickle_for_process_pools():
    import pickle

    from bayes_cad_ros.core.expressions import Expr
    e = Expr(0.5, {"sx": 0.5, "delta_1": -1.0})
    back = pickle.loads(pickle.dumps(e))
    assert back == e and back.const == 0.5 and back.coefs == {"sx": 0.5, "delta_1": -1.0}
    with pytest.raises(AttributeError):
        back.const = 1.0
