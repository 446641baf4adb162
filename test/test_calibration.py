"""The paper's calibration example (section 7) end to end, and honest uncertainty."""

import numpy as np
import pytest

from bayes_cad_ros.bench import coverage_sessions
from bayes_cad_ros.core.poses import invert
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.problems.contacts import load_contacts_yaml, save_contacts_yaml


def test_shipped_contacts_realise_the_papers_protocol(paper_contacts):
    assert [c.face for c in paper_contacts] == list(cal.PAPER_FACES)
    arm = cal.calibration_arm()
    for c, d_mm, pt in zip(paper_contacts, cal.PAPER_DISTANCES_MM, cal.PAPER_POINTS):
        assert c.joint_names == ["j1", "j2", "j3", "j4", "j5", "j6"]
        tip = arm.fk(c.positions)[:3, 3]
        F2W, half = cal.face_to_world(cal.TRUTH, c.face)
        local = (invert(F2W) @ np.r_[tip, 1.0])[:3]
        assert local[2] == pytest.approx(d_mm * 1e-3, abs=1e-9)        # the Table 3 distance
        np.testing.assert_allclose(local[:2], pt, atol=1e-9)            # at the stated face point
        assert abs(local[0]) < half[0] and abs(local[1]) < half[1]
        assert all(abs(q) <= np.radians(170) for q in c.positions)


def test_contact_yaml_round_trip(tmp_path, paper_contacts):
    path = tmp_path / "c.yaml"
    save_contacts_yaml(path, paper_contacts, comment="test")
    back = load_contacts_yaml(path)
    for a, b in zip(paper_contacts, back):
        assert a.face == b.face and a.joint_names == b.joint_names and a.stamp == b.stamp
        np.testing.assert_array_equal(a.positions, b.positions)


@pytest.fixture(scope="module")
def example_result(paper_graph):
    return solve(paper_graph, SolverOptions(seed=0), problem="paper_calibration")


def test_example_estimates_are_in_their_intervals_and_near_the_truth(example_result, truth):
    r = example_result
    assert r.success
    assert np.all((r.ci95[:, 0] <= r.x) & (r.x <= r.ci95[:, 1]))
    assert np.all((r.ci95[:, 0] <= truth) & (truth <= r.ci95[:, 1]))
    err = np.abs(r.x - truth)
    for j, n in enumerate(cal.NAMES):
        assert err[j] < (5e-3 if cal.UNITS[n] == "rad" else 2e-3), (n, err[j])
    # a joint-1 zero error looks like a rotation of the box about the arm base: the box
    # position stays uncertain by several mm whatever the contacts (paper section 7.3)
    assert 2e-3 < r.std[0] < 8e-3 and 2e-3 < r.std[1] < 8e-3
    assert np.isfinite(r.log_posterior) and 0 < r.log_posterior_se < 0.2


def test_example_complexity_report_beside_the_paper(example_result):
    c = example_result.complexity
    assert (c["optimization_dim"], c["cycles"], c["inequality_constraints"]) == (6, 10, 40)
    assert c["integration_dim"] == 6 and c["frames"] == 78     # paper: 30 and 77, see README
    d = example_result.as_dict()
    assert set(d["complexity"]) >= {"integration_dim", "optimization_dim", "cycles", "frames",
                                    "inequality_constraints"}
    assert d["evaluations"] > 0 and d["solve_seconds"] > 0


def test_least_squares_baseline(paper_contacts, truth):
    x, std = cal.least_squares_fit(paper_contacts)
    assert np.all(np.abs(x - truth) < 3e-3) and np.all(std > 0)


@pytest.mark.slow
def test_intervals_are_honest_under_systematic_arm_errors():
    # joint zeros drawn once per session from their prior (one physical arm), contact
    # distances half-Gaussian: 20 sessions of 10 contacts and 3 of 100
    rows10 = coverage_sessions(20, 10, seed=0)
    rows100 = coverage_sessions(3, 100, seed=5)
    inside = np.array([r["inside"] for r in rows10 + rows100])
    assert inside.mean() >= 0.90, inside.mean(axis=0)
    for rows in (rows10, rows100):
        bayes = np.mean([r["pos_err_mm"] for r in rows])
        ls = np.mean([r["ls_pos_err_mm"] for r in rows])
        assert bayes <= ls, (bayes, ls)
    # the uncertainty does not shrink falsely with more contacts: the shared joint-1 zero
    # keeps the box position uncertain by millimetres
    assert np.median([r["std"][0] for r in rows100]) > 1.5
