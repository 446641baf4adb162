"""The node's ~/suggest_contacts service, the latched ~/suggested_contacts PoseArray and markers, ~/status."""

import json

import numpy as np
import pytest

from ros_helpers import Client, NodeProcess, contact_msg, isolated_env, pick_domain, ros_context

pytestmark = pytest.mark.ros

ENV = isolated_env(pick_domain(offset=41))


@pytest.fixture(scope="module")
def ros():
    with ros_context(ENV) as rclpy:
        yield rclpy


def test_suggest_service_ranks_touches_and_latches_the_approach_poses(ros, tmp_path, paper_contacts):
    from geometry_msgs.msg import PoseArray
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import Marker, MarkerArray
    proc = NodeProcess(ENV, str(tmp_path), {"recording_path": str(tmp_path / "s.mcap"), "seed": 0})
    client = Client()
    client.srv["suggest_contacts"] = client.node.create_client(Trigger, "/bayes_cad_node/suggest_contacts")
    try:
        assert client.wait_for_services(30), proc.log()
        assert client.wait_for_subscribers(client.pub_contacts, timeout=20)
        early = client.call("suggest_contacts", timeout=20)
        assert not early.success and "no measurements" in early.message
        for c in paper_contacts:
            client.pub_contacts.publish(contact_msg(c))
        assert client.wait_for(lambda: json.loads(client.call("status").message)["contacts_accepted"] == 10, 20)
        fut = client.srv["suggest_contacts"].call_async(Trigger.Request())
        # the suggestion runs on the solver process: the node keeps answering meanwhile
        assert client.wait_for(lambda: json.loads(client.call("status", timeout=5).message)["solving"], 30)
        busy = client.call("solve", timeout=5)
        assert not busy.success and "busy" in busy.message
        assert client.wait_for(fut.done, 300), proc.log()
        r = fut.result()
        assert r.success, r.message + proc.log()
        doc = json.loads(r.message)
        assert doc["contacts"] == 10 and [s["rank"] for s in doc["suggestions"]] == [1, 2, 3, 4, 5]
        # latched: a subscriber that connects after the answer still gets the poses and the arrows
        poses = client.subscribe(PoseArray, "/bayes_cad_node/suggested_contacts")
        markers = client.subscribe(MarkerArray, "/bayes_cad_node/suggested_contacts/markers")
        assert client.wait_for(lambda: poses and markers, 20), proc.log()
        pa = poses[-1]
        assert pa.header.frame_id == "world" and len(pa.poses) == 5
        for p, s in zip(pa.poses, doc["suggestions"]):
            np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], s["standoff_pose"]["position"])
            q = [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
            np.testing.assert_allclose(q, s["standoff_pose"]["orientation"])
        arrows = [m for m in markers[-1].markers if m.type == Marker.ARROW and m.action == Marker.ADD]
        assert markers[-1].markers[0].action == Marker.DELETEALL and len(arrows) == 5
        tip = arrows[0].points[1]
        np.testing.assert_allclose([tip.x, tip.y, tip.z], doc["suggestions"][0]["point"])
        st = json.loads(client.call("status").message)
        stop = st["suggest"]
        assert stop["current"] and stop["contacts"] == 10 and st["solves"] == 1 and not st["solving"]
        q = {e["name"]: e for e in stop["quantities"]}
        assert q["x"]["reachable"] is False and "joint-zero" in q["x"]["floor_cause"]
        # the second suggestion reuses the solve of the same contacts
        again = client.call("suggest_contacts", timeout=120)
        assert again.success and json.loads(client.call("status").message)["solves"] == 1
        assert json.loads(again.message)["suggestions"][0]["point"] == doc["suggestions"][0]["point"]
    finally:
        client.close()
        assert proc.stop() == 0, proc.log()
