"""Integration tests: the real bayes_cad_node as a subprocess, on its own ROS domain."""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from ros_helpers import ros_context, Client, NodeProcess, contact_msg, isolated_env, joint_msg, pick_domain, running_node

pytestmark = pytest.mark.ros

DOMAIN = pick_domain()
ENV = isolated_env(DOMAIN)


@pytest.fixture(scope="module")
def ros():
    with ros_context(ENV) as rclpy:
        yield rclpy


@pytest.fixture(scope="module")
def node(ros, tmp_path_factory):
    d = tmp_path_factory.mktemp("node")
    with running_node(ENV, str(d), {"recording_path": str(d / "session.mcap"), "seed": 0, "pending_timeout": 2.0},
                      log_tail=None) as (proc, client):
        yield proc, client, d


def status(client):
    return json.loads(client.call("status").message)


@pytest.fixture(scope="module")
def cli_result(paper_contacts, repo_root):
    from bayes_cad_ros.api import solve_scene
    from bayes_cad_ros.scene.loader import load_scene
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml"))
    return solve_scene(scene, paper_contacts).result


def test_contacts_with_readings_give_the_command_line_map(node, paper_contacts, cli_result):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    proc, client, _ = node
    est = client.subscribe(PoseWithCovarianceStamped, "/bayes_cad_node/estimate")
    for c in paper_contacts:
        client.pub_contacts.publish(contact_msg(c))
    assert client.wait_for(lambda: status(client)["contacts_accepted"] == 10, 20), proc.log()
    r = client.call("solve")
    assert r.success, r.message
    doc = json.loads(r.message)
    np.testing.assert_array_equal([p["map"] for p in doc["parameters"]], cli_result.x)
    assert doc["log_posterior"] == pytest.approx(cli_result.log_posterior)
    assert client.wait_for(lambda: len(est) > 0, 20)
    m = est[-1]
    assert m.header.frame_id == "world"
    assert (m.pose.pose.position.x, m.pose.pose.position.y) == pytest.approx(tuple(cli_result.x[:2]), abs=1e-12)
    cov = np.array(m.pose.covariance).reshape(6, 6)
    assert cov[0, 0] > 0 and cov[5, 5] > 0 and np.allclose(cov, cov.T)
    # a subscriber that connects after the solve still gets the latched estimate
    late = client.subscribe(PoseWithCovarianceStamped, "/bayes_cad_node/estimate")
    assert client.wait_for(lambda: len(late) > 0, 20)


def test_readings_from_joint_states_by_stamp_give_the_same_map(node, paper_contacts, cli_result):
    proc, client, _ = node
    assert client.call("clear_measurements").success
    assert status(client)["contacts_accepted"] == 0
    for k, c in enumerate(paper_contacts):
        t = 100.0 + k
        client.pub_joints.publish(joint_msg(c.joint_names, c.positions, t - 0.004))
        client.pub_contacts.publish(contact_msg(type(c)(c.face, [], np.zeros(0), t), with_readings=False))
        client.pub_joints.publish(joint_msg(c.joint_names, c.positions, t + 0.006))
    assert client.wait_for(lambda: status(client)["contacts_accepted"] == 10, 20), proc.log()
    r = client.call("solve")
    assert r.success, r.message
    np.testing.assert_allclose([p["map"] for p in json.loads(r.message)["parameters"]], cli_result.x, atol=1e-12)


def test_streaming_during_a_solve_loses_nothing_and_busy_is_immediate(node, paper_contacts):
    proc, client, _ = node
    n0 = status(client)["contacts_accepted"]
    if n0 < len(paper_contacts):            # run alone (-k): give the solve something to chew on
        for k, c in enumerate(paper_contacts):
            client.pub_contacts.publish(contact_msg(type(c)(c.face, c.joint_names, c.positions, 300.0 + k)))
        assert client.wait_for(lambda: status(client)["contacts_accepted"] == n0 + len(paper_contacts), 20)
    st0 = status(client)
    before, before_js = st0["contacts_accepted"], st0["joint_states"]
    stop = threading.Event()
    sent = {"n": 0}

    def stream():
        t0 = 1000.0
        while not stop.is_set():
            client.pub_joints.publish(joint_msg(["j1", "j2", "j3", "j4", "j5", "j6"], np.zeros(6), t0 + 0.002 * sent["n"]))
            sent["n"] += 1
            time.sleep(0.002)
    th = threading.Thread(target=stream, daemon=True)
    th.start()
    from std_srvs.srv import Trigger
    fut = client.srv["solve"].call_async(Trigger.Request())
    assert client.wait_for(lambda: status(client)["solving"], 10)
    t = time.time()
    busy = client.call("solve", timeout=10)
    assert not busy.success and "busy" in busy.message and time.time() - t < 2.0
    extra = [type(c)(c.face, c.joint_names, c.positions + 1e-5 * (i + 1), 500.0 + i)
             for i, c in enumerate(paper_contacts[:5])]
    for c in extra:
        client.pub_contacts.publish(contact_msg(c))
    assert client.wait_for(fut.done, 120)
    stop.set()
    th.join(5)
    assert fut.result().success
    st = status(client)
    assert st["contacts_accepted"] == before + 5                          # none lost during the solve
    # the stream kept flowing into the node during the solve; the ingestion thread may still hold a
    # backlog when the solve returns (CI: 52 of 136 counted at that instant), so wait for it, bounded
    assert client.wait_for(lambda: status(client)["joint_states"] - before_js >= 0.9 * sent["n"], 20), \
        (status(client)["joint_states"] - before_js, sent["n"])


def test_bad_inputs_are_rejected_counted_and_the_node_keeps_answering(node, paper_contacts):
    proc, client, _ = node
    c = paper_contacts[2]
    before = status(client)["contacts_rejected"]
    bad = {
        "non_finite": type(c)(c.face, c.joint_names, np.r_[np.nan, c.positions[1:]], 700.0),
        "length_mismatch": None,
        "unknown_joint": type(c)(c.face, c.joint_names[:5] + ["wrist_x"], c.positions, 702.0),
        "missing_joint": type(c)(c.face, c.joint_names[:5], c.positions[:5], 703.0),
        "unknown_face": type(c)("bottom", c.joint_names, c.positions, 704.0),
        "duplicate": paper_contacts[2],
    }
    for cat, bc in bad.items():
        if cat == "length_mismatch":
            m = contact_msg(c)
            m.position = [0.1, 0.2]
            client.pub_contacts.publish(m)
        else:
            if cat == "duplicate":
                client.pub_contacts.publish(contact_msg(bc))        # accepted once ...
                time.sleep(0.3)
            client.pub_contacts.publish(contact_msg(bc))
    stale = contact_msg(type(c)(c.face, [], np.zeros(0), 1.0), with_readings=False)   # older than the buffer
    client.pub_contacts.publish(stale)
    want = {k: before.get(k, 0) + 1 for k in list(bad) + ["outside_buffer"]}
    assert client.wait_for(lambda: all(status(client)["contacts_rejected"].get(k, 0) >= v for k, v in want.items()), 20), \
        (status(client), proc.log()[-3000:])
    assert proc.proc.poll() is None and client.call("status").success
    assert "rejected" in proc.log()


def test_markers_are_latched_and_everything_is_recorded(node):
    from visualization_msgs.msg import MarkerArray
    from bayes_cad_ros.io.bag import iter_raw
    proc, client, d = node
    markers = client.subscribe(MarkerArray, "/bayes_cad_node/markers")
    assert client.wait_for(lambda: len(markers) > 0, 20)
    ma = markers[-1]
    assert {"geometry", "ghosts", "contacts"} <= {m.ns for m in ma.markers}
    assert all(m.header.frame_id == "world" for m in ma.markers)
    seen = {}
    for _, channel, _ in iter_raw(str(d / "session.mcap"), tolerate_truncation=True):   # live file, flushed
        seen[channel.topic] = seen.get(channel.topic, 0) + 1
    for topic in ("/contacts", "/joint_states", "/bayes_cad/accepted_contacts", "/bayes_cad/rejected",
                  "/bayes_cad_node/estimate", "/bayes_cad_node/uncertainty_samples", "/bayes_cad_node/result",
                  "/bayes_cad_node/markers", "/bayes_cad_node/progress"):
        assert seen.get(topic, 0) > 0, (topic, seen)


def test_estimated_frames_are_on_tf_static(node, cli_result):
    from tf2_msgs.msg import TFMessage
    proc, client, _ = node
    tf = client.subscribe(TFMessage, "/tf_static")                   # latched, as tf2's static broadcaster
    assert client.wait_for(lambda: len(tf) > 0, 20), proc.log()[-2000:]       # from an earlier solve
    n = len(tf)
    est = json.loads(client.call("solve").message)["frames"][0]
    assert client.wait_for(lambda: len(tf) > n, 20)
    (t,) = tf[-1].transforms
    assert (t.header.frame_id, t.child_frame_id) == ("world", "box")
    assert (t.transform.translation.x, t.transform.translation.y) == pytest.approx(tuple(est["position"][:2]), abs=1e-12)
    q = t.transform.rotation
    assert (q.x, q.y, q.z, q.w) == pytest.approx(tuple(est["orientation_xyzw"]), abs=1e-12)


def _rate(box, seconds):
    n0 = len(box)
    time.sleep(seconds)
    return (len(box) - n0) / seconds


def test_diagnostics_period_and_ghost_rate_apply_at_runtime(node):
    from diagnostic_msgs.msg import DiagnosticArray
    from visualization_msgs.msg import MarkerArray
    proc, client, _ = node
    diag = client.subscribe(DiagnosticArray, "/diagnostics", latched=False)
    ghosts = client.subscribe(MarkerArray, "/bayes_cad_node/ghosts", latched=False)
    assert client.wait_for(lambda: len(diag) > 0, 10)
    assert _rate(diag, 2.0) <= 1.5                                      # the start-up period: 1 s
    assert all(r.successful for r in client.set_parameters(diagnostics_period=0.1))
    assert _rate(diag, 1.5) >= 4.0                                      # nominal 10 Hz; a loaded host lags
    assert all(r.successful for r in client.set_parameters(ghost_mode="cycle", ghost_rate=2.0))
    assert client.call("solve").success                                 # markers, then one ghost set at a time
    assert client.wait_for(lambda: len(ghosts) > 0, 10)
    slow = _rate(ghosts, 2.0)
    assert all(r.successful for r in client.set_parameters(ghost_rate=25.0))
    fast = _rate(ghosts, 2.0)
    assert slow <= 3.0 and fast >= 8.0, (slow, fast)                    # nominal 2 Hz, then 25 Hz (10 Hz before)
    assert all(r.successful for r in client.set_parameters(diagnostics_period=1.0, ghost_mode="all"))


def test_invalid_parameters_are_refused_with_a_reason(node):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    proc, client, _ = node
    cli = client.node.create_client(SetParameters, "/bayes_cad_node/set_parameters")
    assert cli.wait_for_service(timeout_sec=10)
    bad = Parameter(name="time_tolerance", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=-1.0))
    ro = Parameter(name="scene_file", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="x.yaml"))
    pop = Parameter(name="solver.ga.population", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                                      integer_value=2))
    mode = Parameter(name="ghost_mode", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="sideways"))
    for p, why in ((bad, "time_tolerance"), (ro, "read-only"), (pop, "population"), (mode, "ghost_mode")):
        fut = cli.call_async(SetParameters.Request(parameters=[p]))
        assert client.wait_for(fut.done, 10)
        res = fut.result().results[0]
        assert not res.successful and why in res.reason
    ok = Parameter(name="time_tolerance", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.1))
    ok2 = Parameter(name="solver.n_refine", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=96))
    seed = Parameter(name="seed", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=7))
    fut = cli.call_async(SetParameters.Request(parameters=[ok, ok2, seed]))
    assert client.wait_for(fut.done, 10) and all(r.successful for r in fut.result().results)
    assert status(client)["seed"] == 7                                    # applied by the post-set callback


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_exit_on_signals(ros, tmp_path, sig):
    name = f"sig{int(sig)}_node"
    proc = NodeProcess(ENV, str(tmp_path), {"recording_path": str(tmp_path / "s.mcap")}, name=name, node_name=name)
    client = Client(node_name=name)
    try:
        assert client.wait_for_services(20), proc.log()
    finally:
        client.close()
    assert proc.stop(sig) == 0, proc.log()
    from bayes_cad_ros.io.bag import topics
    assert "/bayes_cad/session" in topics(str(tmp_path / "s.mcap"))          # finished, readable file
