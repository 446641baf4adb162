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
