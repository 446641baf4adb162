"""The node's pure core: validation, joint-state buffer, deferred contacts, counts, solves."""

import json
import os

import numpy as np
import pytest

from bayes_cad_ros.api import solve_scene
from bayes_cad_ros.problems.contacts import Rejection
from bayes_cad_ros.scene.loader import load_scene
from bayes_cad_ros.session.joint_buffer import JointBuffer
from bayes_cad_ros.session.session import Session


@pytest.fixture()
def session(repo_root):
    return Session(load_scene(os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml")),
                   time_tolerance=0.05, pending_timeout=1.0)


NAMES = ["j1", "j2", "j3", "j4", "j5", "j6"]


def test_joint_buffer_merges_publishers_and_interpolates():
    b = JointBuffer(100)
    for k in range(10):
        t = 0.01 * k
        assert b.add(NAMES[:3], [t, 2 * t, 3 * t], t) is None          # one controller
        assert b.add(NAMES[3:], [-t, -2 * t, -3 * t], t + 0.001) is None  # another, offset in time
    q, reason = b.at(NAMES, 0.0455, 0.05)
    assert reason is None
    np.testing.assert_allclose(q[:3], [0.0455, 0.091, 0.1365], atol=1e-12)
    np.testing.assert_allclose(q[3:], [-0.0445, -0.089, -0.1335], atol=1e-12)
    assert b.at(NAMES, -1.0, 0.05)[1].category == Rejection.OUTSIDE_BUFFER
    assert "after the stamp" in b.at(NAMES, 1.0, 0.05)[1].reason
    assert "within 0.001 s" in b.at(NAMES, 0.0455, 0.001)[1].reason
    assert b.add(["j1"], [1.0, 2.0], 0.5).category == Rejection.LENGTH_MISMATCH
    assert b.add(["j1"], [np.nan], 0.5).category == Rejection.NON_FINITE
    assert b.add(["j1", "j1"], [1.0, 2.0], 0.5).category == Rejection.DUPLICATE_JOINT
    b.add(["j1"], [5.0], 0.015)                                       # out of order: inserted in place
    assert b.at(["j1"], 0.015, 0.05)[0][0] == 5.0


def test_contacts_with_readings_are_accepted_and_bad_ones_rejected(session, paper_contacts):
    c = paper_contacts[0]
    out = session.on_contact(c.face, c.joint_names, list(c.positions), c.stamp)
    assert out.status == "accepted" and out.index == 0
    assert session.graph.complexity()["cycles"] == 1                    # the cycle exists at once
    bad = [
        (("+x", NAMES, [np.nan] + list(c.positions[1:]), 1.0), "non_finite"),
        (("+x", NAMES, list(c.positions[:5]), 1.0), "length_mismatch"),
        (("+x", NAMES[:5] + ["gripper"], list(c.positions), 1.0), "unknown_joint"),
        (("+x", NAMES[:5], list(c.positions[:5]), 1.0), "missing_joint"),
        (("bottom", NAMES, list(c.positions), 1.0), "unknown_face"),
        (("+x", NAMES[:5] + ["j1"], list(c.positions), 1.0), "duplicate_joint"),
        ((c.face, c.joint_names, list(c.positions), c.stamp), "duplicate"),
        (("+x", [], [], -100.0), None),
    ]
    for args, cat in bad[:-1]:
        out = session.on_contact(*args)
        assert out.status == "rejected" and out.category == cat, (args, out)
    assert len(session.contacts) == 1
    st = session.status()
    assert st["contacts_rejected_total"] == 7 and st["contacts_rejected"]["duplicate"] == 1
    assert json.loads(json.dumps(st))["contacts_rejected"] == {c: 1 for _, c in bad[:-1]}   # categories as plain text


def test_contact_without_readings_takes_the_joint_states_at_its_stamp(session, paper_contacts):
    c = paper_contacts[3]
    t = 10.0
    q_before, q_after = c.positions - 0.01, c.positions + 0.01
    out = session.on_contact(c.face, [], [], t, now=0.0)
    assert out.status == "pending"
    session.on_joint_state(NAMES, list(q_before), t - 0.01)
    assert session.poll(now=0.1) == []                                   # no sample after the stamp yet
    session.on_joint_state(NAMES, list(q_after), t + 0.01)
    outs = session.poll(now=0.2)
    assert len(outs) == 1 and outs[0].status == "accepted"
    np.testing.assert_allclose(outs[0].contact.positions, c.positions, atol=1e-12)
    # outside the buffer, no bracket within tolerance, and a timeout
    assert session.on_contact(c.face, [], [], 1.0, now=1.0).category == "outside_buffer"
    session.on_joint_state(NAMES, list(q_after), t + 1.0)
    assert session.on_contact(c.face, [], [], t + 0.5, now=1.0).category == "no_joint_state_bracket"
    assert session.on_contact(c.face, [], [], t + 5.0, now=2.0).status == "pending"
    outs = session.poll(now=4.0)
    assert len(outs) == 1 and outs[0].category == "no_joint_state_bracket" and "within 1 s" in outs[0].reason


def test_solve_runs_in_a_worker_and_refuses_when_it_cannot(session, paper_contacts):
    ok, msg = session.start_solve()
    assert not ok and "no measurements" in msg
    for c in paper_contacts[:3]:
        session.on_contact(c.face, c.joint_names, list(c.positions), c.stamp)
    ok, msg = session.start_solve()
    assert not ok and "too few" in msg
    for c in paper_contacts[3:]:
        session.on_contact(c.face, c.joint_names, list(c.positions), c.stamp)
    seen = []
    ok, _ = session.start_solve(on_progress=seen.append)
    assert ok
    busy, msg = session.start_solve()
    assert not busy and "busy" in msg
    # measurements keep coming during a solve, and are kept for the next one
    extra = paper_contacts[0]
    assert session.on_contact(extra.face, extra.joint_names, list(extra.positions + 1e-4), 42.0).status == "accepted"
    assert session.wait(120)
    assert session.last_error is None and seen
    out = session.last_result
    assert out.as_dict()["contacts"] == 10 and len(session.contacts) == 11
    assert out.estimates[0]["frame"] == "box" and len(out.estimates[0]["covariance"]) == 36
    assert out.frame_samples["box"].shape == (len(out.result.samples), 4, 4)
    # the thread solve is the library's: the same result as solve_scene on the same contacts
    np.testing.assert_array_equal(out.x, solve_scene(session.scene, paper_contacts).x)
