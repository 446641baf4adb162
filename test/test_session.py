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


# ---------------------------------------------------------------------- bounded buffer, future stamps
def test_joint_buffer_keeps_the_newest_samples_sorted_as_a_plain_list_would():
    import bisect
    rng = np.random.default_rng(3)
    for _ in range(50):
        maxlen = int(rng.integers(2, 30))
        b, ref = JointBuffer(maxlen), {}
        t = 0.0
        for _ in range(int(rng.integers(1, 200))):
            t += rng.uniform(-0.02, 0.05)                 # out of order now and then
            names = list(rng.choice(NAMES[:3], size=int(rng.integers(1, 4)), replace=False))
            vals = rng.normal(size=len(names))
            assert b.add(names, vals, t) is None
            for n, v in zip(names, vals):
                ts, qs = ref.setdefault(n, ([], []))
                i = bisect.bisect_right(ts, t)
                ts.insert(i, t)
                qs.insert(i, v)
                del ts[:-maxlen], qs[:-maxlen]
        for n, (ts, qs) in ref.items():
            for k in range(len(ts)):                      # every kept sample is found exactly
                q, bad = b.at([n], ts[k], 1e-9)
                assert bad is None and q[0] == qs[k]
            older = ts[0] - 1e-6
            assert b.at([n], older, 1.0)[1].category == Rejection.OUTSIDE_BUFFER


def test_joint_buffer_bounds_the_joint_names_and_keeps_the_published_ones():
    b = JointBuffer(50, max_joints=16)
    for k in range(5000):                                 # a flood of new names between arm messages
        assert b.add([f"flood_{3 * k + i}" for i in range(3)], [0.0, 0.0, 0.0], 0.001 * k) is None
        if k % 2 == 0:
            assert b.add(NAMES, np.full(6, 0.001 * k), 0.001 * k) is None
    assert b.n_joints == 16 and b.evicted == 15000 + 6 - 16
    q, bad = b.at(NAMES, 4.9975, 0.01)                    # the arm's joints were never forgotten
    assert bad is None and np.allclose(q, 4.9975)
    assert b.add([f"x{i}" for i in range(17)], np.zeros(17), 6.0).category == Rejection.TOO_MANY_JOINTS
    assert b.capacity_bytes() == 16 * (50 + 16) * 16
    b.set_max_joints(4)
    assert b.n_joints == 4


def test_a_joint_state_stamped_in_the_future_is_refused_and_does_not_poison_the_buffer(repo_root, paper_contacts):
    s = Session(load_scene(os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml")),
                time_tolerance=0.05, pending_timeout=1.0, clock=lambda: 1000.0, future_tolerance=5.0)
    c = paper_contacts[0]
    assert s.on_joint_state(NAMES, list(c.positions), 99.99) is None
    bad = s.on_joint_state(NAMES, list(c.positions), 2147483647.999999999)   # the largest ROS time
    assert bad.category == Rejection.FUTURE_STAMP and "ahead of the node's clock" in bad.reason
    out = s.on_contact(c.face, [], [], 100.0, now=0.0)
    assert out.status == "pending"                                            # waits for the sample after it
    assert s.on_joint_state(NAMES, list(c.positions), 100.01) is None
    outs = s.poll(now=0.1)
    assert [o.status for o in outs] == ["accepted"]
    assert s.on_joint_state(NAMES, list(c.positions), 1004.0) is None        # ahead, but within the tolerance
    st = s.status()
    assert st["joint_states_rejected"] == {"future_stamp": 1} and st["joint_states"] == 3
    s.reject("joint_states", type(bad)(Rejection.MALFORMED, "bad bytes"))
    s.reject("contacts", type(bad)(Rejection.MALFORMED, "bad bytes"))
    st = s.status()
    assert st["joint_states_rejected"]["malformed"] == 1 and st["contacts_rejected"] == {"malformed": 1}
    assert Session(s.scene, clock=lambda: 0.0).on_joint_state(NAMES, [0.0] * 6, 1e9) is None   # no clock yet


# ---------------------------------------------------------------------- the supervised solver process
@pytest.fixture()
def slow_worker_session(repo_root, paper_contacts):
    """A session solving in a real SolveWorker, with solves slowed (20 generations per temperature)."""
    from bayes_cad_ros.session.worker import SolveWorker
    path = os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml")
    worker = SolveWorker(path)
    s = Session(load_scene(path), worker=worker)
    for c in paper_contacts:
        assert s.on_contact(c.face, c.joint_names, list(c.positions), c.stamp).status == "accepted"
    yield s, worker
    worker.close()


def _slow(s):
    from dataclasses import replace
    fast = s.solver_options
    s.solver_options = replace(fast, ga_settle=False, ga=replace(fast.ga, nc1=50))    # no early stop: minutes
    return fast


def _wait_progress(s, timeout=120.0):
    import time
    end = time.monotonic() + timeout
    while s.progress is None and time.monotonic() < end:
        time.sleep(0.02)
    assert s.progress is not None and s.solving


def test_a_killed_solver_process_is_reported_at_once_and_replaced(slow_worker_session, paper_contacts):
    import signal
    import time
    s, worker = slow_worker_session
    fast = _slow(s)
    assert s.start_solve()[0]
    _wait_progress(s)
    pid = worker.pid
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    assert s.wait(10.0)
    assert time.monotonic() - t0 < 2.0                                   # detected at once, not at a timeout
    assert "solver process died (killed by SIGKILL)" in s.last_error and not s.solving
    assert worker.pid != pid and worker.state()["restarts"] == 1
    s.solver_options = fast
    assert s.start_solve()[0] and s.wait(120.0)
    assert s.last_error is None
    np.testing.assert_array_equal(s.last_result.x, solve_scene(s.scene, paper_contacts).x)


def test_abort_kills_a_solve_that_runs_too_long_and_an_idle_death_is_replaced(slow_worker_session):
    import signal
    s, worker = slow_worker_session
    fast = _slow(s)
    assert s.start_solve()[0]
    _wait_progress(s)
    assert s.abort("solve_timeout=1 s exceeded")
    assert s.last_error == "solve_timeout=1 s exceeded: the solver process was killed and restarted"
    assert worker.state()["restarts"] == 1 and worker.state()["last_death"] == "killed by SIGKILL"
    os.kill(worker.pid, signal.SIGKILL)                                  # dies while idle
    worker._proc.join(10)
    s.solver_options = fast
    assert s.start_solve()[0] and s.wait(120.0)
    assert s.last_error is None and worker.state()["restarts"] == 2
