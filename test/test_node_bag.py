"""Recording, kill -9 recovery, resume and replay with the real node (own ROS domain)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ros_helpers import ros_context, ROOT, Client, NodeProcess, contact_msg, isolated_env, pick_domain

pytestmark = pytest.mark.ros

ENV = isolated_env(pick_domain(offset=1))


@pytest.fixture(scope="module")
def ros():
    with ros_context(ENV) as rclpy:
        yield rclpy


@pytest.fixture(scope="module")
def cli_map(paper_contacts, repo_root):
    from bayes_cad_ros.api import solve_scene
    from bayes_cad_ros.scene.loader import load_scene
    scene = load_scene(os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml"))
    return solve_scene(scene, paper_contacts).x


def clean_shm():
    """Remove the shared-memory segments a SIGKILLed Fast DDS participant leaves (zombies only)."""
    tool = os.path.join(os.path.dirname(sys.executable), "fastdds")
    if os.path.exists(tool):
        subprocess.run([tool, "shm", "clean"], env=ENV, capture_output=True, timeout=30)


def start(tmp, name, **params):
    proc = NodeProcess(ENV, str(tmp), params, name=name, node_name=name)
    client = Client(node_name=name)
    if not client.wait_for_services(20):
        client.close()
        proc.stop()
        raise AssertionError(proc.log())
    assert client.wait_for_subscribers(client.pub_contacts, timeout=20)
    return proc, client


def accepted(client):
    return json.loads(client.call("status").message)["contacts_accepted"]


def test_kill_9_then_recover_then_resume_and_replay(ros, tmp_path, paper_contacts, cli_map):
    from sensor_msgs.msg import JointState
    bag = tmp_path / "a.mcap"
    proc, client = start(tmp_path, "rec_a", recording_path=str(bag))
    acks = client.subscribe(JointState, "/rec_a/accepted_contacts", latched=False)
    time.sleep(0.5)
    try:
        for k, c in enumerate(paper_contacts[:6]):
            client.pub_contacts.publish(contact_msg(c))
            assert client.wait_for(lambda: len(acks) == k + 1, 10), proc.log()
        # the node has acknowledged six contacts: kill it without warning
        proc.proc.send_signal(signal.SIGKILL)
        proc.proc.wait(10)
    finally:
        client.close()
        proc.stop()
        clean_shm()
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "recover", str(bag)], env=ENV, cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    recovered = str(bag)[:-5] + ".recovered.mcap"
    from bayes_cad_ros.io.bag import read_contacts
    got = read_contacts(recovered)
    assert len(got) == 6                                       # every acknowledged contact survived
    for a, b in zip(got, paper_contacts):
        np.testing.assert_array_equal(a.positions, b.positions)

    # a restarted node resumes the calibration from the recovered file and finishes it
    bag_b = tmp_path / "b.mcap"
    proc, client = start(tmp_path, "rec_b", resume_from=recovered, recording_path=str(bag_b))
    try:
        assert accepted(client) == 6
        for c in paper_contacts[6:]:
            client.pub_contacts.publish(contact_msg(c))
        assert client.wait_for(lambda: accepted(client) == 10, 20)
        r = client.call("solve")
        assert r.success, r.message
        live = [p["map"] for p in json.loads(r.message)["parameters"]]
    finally:
        client.close()
        assert proc.stop(signal.SIGTERM) == 0
    np.testing.assert_array_equal(live, cli_map)

    # offline replay of the live session's bag: the same result with the same seed
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "solve",
                          os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml"), "--contacts", str(bag_b),
                          "--seed", "0", "--json", str(tmp_path / "replay.json"), "--quiet"],
                         env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    replay = [p["map"] for p in json.loads((tmp_path / "replay.json").read_text())["parameters"]]
    np.testing.assert_array_equal(replay, live)


def test_play_a_bag_into_a_live_node(ros, tmp_path, cli_map):
    # the node without tf2_msgs (a venv without the built message): everything but /tf_static works
    proc = NodeProcess(ENV, str(tmp_path), {"recording_path": ""}, name="play_node", node_name="play_node",
                       hide=("tf2_msgs",))
    client = Client(node_name="play_node")
    try:
        assert client.wait_for_services(20) and client.wait_for_subscribers(client.pub_contacts, timeout=20), proc.log()
        assert "tf2_msgs is not importable" in proc.log()
        bag = os.path.join(ROOT, "msg_examples", "paper_contacts.mcap")
        out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "play", bag, "--remap",
                              "/contacts:=/contacts"], env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert client.wait_for(lambda: accepted(client) == 10, 20), proc.log()
        r = client.call("solve")
        assert r.success
        np.testing.assert_array_equal([p["map"] for p in json.loads(r.message)["parameters"]], cli_map)
    finally:
        client.close()
        assert proc.stop() == 0


@pytest.mark.parametrize("content", [b"", b"garbage bytes", None, "corrupt CDR"])
def test_bad_resume_bag_is_a_clear_error(ros, tmp_path, content):
    bad = tmp_path / "bad.mcap"
    if content is None:
        with open(os.path.join(ROOT, "msg_examples", "paper_contacts.mcap"), "rb") as f:
            bad.write_bytes(f.read()[:150])                       # truncated
    elif content == "corrupt CDR":                                 # a valid MCAP, a JointState cut short inside
        from bayes_cad_ros.io.bag import BagWriter, JOINT_STATE
        from bayes_cad_ros.io.msgdefs import encode
        w = BagWriter(str(bad))
        w.write_raw("/contacts", JOINT_STATE, encode(JOINT_STATE, {"header": {"frame_id": "+x"}})[:9], 1)
        w.finish()
    else:
        bad.write_bytes(content)
    proc = NodeProcess(ENV, str(tmp_path), {"resume_from": str(bad), "recording_path": ""}, name="bad",
                       node_name="bad_resume")
    try:
        proc.proc.wait(30)
    except subprocess.TimeoutExpired:
        pass
    code = proc.stop()
    log = proc.log()
    assert code == 2 and log.count("bayes_cad_node: error: parameter resume_from:") == 1, log
    assert "Traceback" not in log
