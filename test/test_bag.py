"""MCAP session files: round trips (mcap and rosbags readers), recovery, bad files."""

import os
import shutil

import numpy as np
import pytest
import yaml

from bayes_cad_ros.io.bag import BagError, BagWriter, read_contacts, read_messages, recover, topics, write_contacts
from bayes_cad_ros.io.recorder import Recorder
from bayes_cad_ros.problems.contacts import contact_from_msg_dict


def rosbags_messages(path):
    """Every message of a bare .mcap through rosbags (an independent reader, strict CDR)."""
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    from pathlib import Path
    r = McapReader(Path(path))
    r.open()
    try:
        return [(c.topic, c.msgtype, t, ts.deserialize_cdr(raw, c.msgtype)) for c, t, raw in r.messages(r.connections)]
    finally:
        r.close()


POSE_COV = {"header": {"stamp": {"sec": 3, "nanosec": 5}, "frame_id": "world"},
            "pose": {"pose": {"position": {"x": 0.9, "y": -0.9, "z": 0.0},
                              "orientation": {"x": 0.0, "y": 0.0, "z": 0.38, "w": 0.92}},
                     "covariance": [float(i) * 1e-6 for i in range(36)]}}


def test_record_then_read_back_with_mcap_and_rosbags(tmp_path, paper_contacts):
    from rosbags.typesys import Stores, get_typestore
    path = str(tmp_path / "s.mcap")
    rec = Recorder(path)
    rec.session({"scene": "paper_calibration"})
    for i, c in enumerate(paper_contacts):
        rec.accepted_contact(c, i, t_ns=1000 + i)
    rec.rejected("/contacts", "unknown face 'bottom'", "unknown_face", 1.5, t_ns=2000)
    rec.write("/bayes_cad_node/estimate", "geometry_msgs/msg/PoseWithCovarianceStamped", POSE_COV, 3000)
    # raw CDR bytes (as a raw subscription receives them), serialised by an independent library
    ts = get_typestore(Stores.ROS2_JAZZY)
    JS = ts.types["sensor_msgs/msg/JointState"]
    Hdr, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    raw = ts.serialize_cdr(JS(header=Hdr(stamp=Time(sec=7, nanosec=8), frame_id=""), name=["j1", "j2"],
                              position=np.array([0.1, 0.2]), velocity=np.array([]), effort=np.array([])),
                           "sensor_msgs/msg/JointState")
    rec.write_raw("/joint_states", "sensor_msgs/msg/JointState", raw, 4000)
    rec.finish()

    ours = read_messages(path)
    theirs = rosbags_messages(path)
    assert len(ours) == len(theirs) == 14
    for (t1, d1, l1, m1), (t2, d2, l2, m2) in zip(ours, theirs):
        assert (t1, d1, l1) == (t2, d2, l2)
        if d1 == "sensor_msgs/msg/JointState":
            assert m1["header"]["frame_id"] == m2.header.frame_id and m1["name"] == list(m2.name)
            np.testing.assert_array_equal(m1["position"], m2.position)
            stamp = m1["header"]["stamp"]
            assert (stamp["sec"], stamp["nanosec"]) == (m2.header.stamp.sec, m2.header.stamp.nanosec)
        elif d1 == "geometry_msgs/msg/PoseWithCovarianceStamped":
            np.testing.assert_array_equal(m1["pose"]["covariance"], m2.pose.covariance)
            assert m1["pose"]["pose"]["orientation"]["z"] == m2.pose.pose.orientation.z == 0.38
        else:
            assert m1["data"] == m2.data
    back = read_contacts(path)
    assert len(back) == 10
    for a, b in zip(paper_contacts, back):
        assert a.face == b.face and a.stamp == b.stamp
        np.testing.assert_array_equal(a.positions, b.positions)


def test_every_contact_flushed_before_a_crash_is_recovered(tmp_path, paper_contacts):
    path = str(tmp_path / "live.mcap")
    rec = Recorder(path, flush_period=1e9)
    for i, c in enumerate(paper_contacts):
        for k in range(30):                           # joint states in between, not flushed on their own
            rec.write("/joint_states", "sensor_msgs/msg/JointState",
                      {"header": {"stamp": {"sec": i, "nanosec": k}, "frame_id": ""}, "name": ["j1"],
                       "position": [0.1 * k], "velocity": [], "effort": []}, i * 100 + k)
        rec.accepted_contact(c, i, t_ns=i * 100 + 50)
        cut = str(tmp_path / f"cut{i}.mcap")
        shutil.copy(path, cut)                        # what a kill -9 right after acceptance leaves
        with pytest.raises(BagError, match="truncated or corrupted"):
            read_contacts(cut)
        info = recover(cut, str(tmp_path / f"rec{i}.mcap"))
        assert not info["complete"]
        assert len(read_contacts(info["output"])) == i + 1
    rec.finish()
    assert recover(path, str(tmp_path / "whole.mcap"))["complete"]


def test_bad_files_give_clear_errors(tmp_path, paper_contacts):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world, not an mcap" * 10)
    foreign = str(tmp_path / "foreign.mcap")
    w = BagWriter(foreign)
    w.write("/chatter", "std_msgs/msg/String", {"data": "hi"}, 1)
    w.finish()
    good = str(tmp_path / "good.mcap")
    write_contacts(good, paper_contacts)
    cut = tmp_path / "cut.mcap"
    with open(good, "rb") as f:
        cut.write_bytes(f.read()[:200])
    for path, message in ((str(empty), "empty file"), (str(junk), "not an MCAP file"),
                          (foreign, r"no contact messages .*/chatter"), (str(cut), "truncated or corrupted"),
                          (str(tmp_path / "none.mcap"), "no such file")):
        with pytest.raises(BagError, match=message):
            read_contacts(path)
    with pytest.raises(BagError, match="not an MCAP file"):
        recover(str(junk), str(tmp_path / "o.mcap"))
    with pytest.raises(BagError, match="no complete chunk"):
        recover(str(cut), str(tmp_path / "o2.mcap"))
    assert recover(foreign, str(tmp_path / "o3.mcap"))["messages"] == 1
    assert topics(foreign) == {"/chatter": "std_msgs/msg/String"}


def test_shipped_message_examples(repo_root, paper_contacts):
    me = os.path.join(repo_root, "msg_examples")
    bag = read_contacts(os.path.join(me, "paper_contacts.mcap"))
    assert [c.face for c in bag] == [c.face for c in paper_contacts]
    for a, b in zip(bag, paper_contacts):
        np.testing.assert_array_equal(a.positions, b.positions)
    with open(os.path.join(me, "contact_with_readings.yaml")) as f:
        c = contact_from_msg_dict(yaml.safe_load(f))
    assert c.face == "+x" and len(c.positions) == 6
    with open(os.path.join(me, "contact_from_joint_states.yaml")) as f:
        d = yaml.safe_load(f)
    c = contact_from_msg_dict(d["contact"])
    assert c.joint_names == [] and c.stamp == 12.5
    stamps = [m["header"]["stamp"]["sec"] + 1e-9 * m["header"]["stamp"]["nanosec"] for m in d["joint_states"]]
    assert stamps[0] < c.stamp < stamps[1] and all(len(m["position"]) == 6 for m in d["joint_states"])
