"""Shared fixtures: the shipped example data and the paper's calibration graph."""

import os

import numpy as np
import pytest

from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.problems.contacts import load_contacts_yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="session")
def repo_root():
    """Return the repository root (config/, msg_examples/)."""
    return ROOT


@pytest.fixture(scope="session")
def paper_contacts():
    """Return the ten contacts shipped in msg_examples/paper_contacts.yaml."""
    return load_contacts_yaml(os.path.join(ROOT, "msg_examples", "paper_contacts.yaml"))


@pytest.fixture(scope="session")
def paper_graph(paper_contacts):
    """Return the calibration graph of the paper's example."""
    return cal.build_graph(paper_contacts)


@pytest.fixture(scope="session")
def truth():
    """Return the box's true parameters in NAMES order."""
    return np.array([cal.TRUTH[n] for n in cal.NAMES])


@pytest.fixture
def fused_closing(paper_graph, truth):
    """Return a builder of one fused arc-model batch of the paper's graph: (poly, model, batch, store).

    ``build(pl, n)``: three individuals near the truth, free values (pl, n, 6) of 0.01 rad.
    """
    from bayes_cad_ros.core.arcs import ArcModel
    from bayes_cad_ros.core.model import Model

    def build(pl, n):
        model = Model(paper_graph)
        arc = ArcModel(model, np.random.default_rng(0))
        rng = np.random.default_rng(3)
        X = truth + rng.normal(0, 0.002, (3, 6))
        L = rng.normal(0, 0.01, (pl, n, 6))
        poly = arc.evaluate(L)
        store = model.frames_modelled(X, L, poly)
        return poly, model, next(b for b in model.batches if arc.fusable(b)), store
    return build
