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


# ---------------------------------------------------------------------- recordings never destroy data
def _bytes(path):
    with open(path, "rb") as f:
        return f.read()


def _stamped(c, stamp):
    return type(c)(c.face, list(c.joint_names), np.array(c.positions), stamp)


def test_a_new_recording_never_truncates_an_existing_file(tmp_path, paper_contacts):
    from bayes_cad_ros.io.recorder import session_file
    path = str(tmp_path / "cell.mcap")
    first = Recorder(session_file(path))
    for i, c in enumerate(paper_contacts[:3]):
        first.accepted_contact(c, i)
    first.finish()
    before = _bytes(path)
    again = session_file(path)                           # a restart with the same recording_path
    assert again == str(tmp_path / "cell.1.mcap")
    second = Recorder(path)                              # even given the existing name itself
    assert second.path == again
    second.accepted_contact(paper_contacts[5], 0)
    second.finish()
    assert _bytes(path) == before and len(read_contacts(path)) == 3
    assert len(read_contacts(again)) == 1
    with pytest.raises(FileExistsError):
        BagWriter(path)
    a, b = session_file(str(tmp_path / "dir")), session_file(str(tmp_path / "dir"))
    assert a == b and os.path.dirname(a) == str(tmp_path / "dir")    # nothing created yet: the same free name
    open(a, "wb").close()
    assert session_file(str(tmp_path / "dir")) == a[:-5] + ".1.mcap"


def test_bad_recording_paths_and_the_ros_home_default(tmp_path, monkeypatch):
    from bayes_cad_ros.io.recorder import DEFAULT_RECORDING_PATH, RecordingPathError, session_file
    afile = tmp_path / "afile"
    afile.write_text("x")
    (tmp_path / "looks.mcap").mkdir()
    for path, message in ((str(afile / "sub" / "s.mcap"), "is a file, not a directory"),
                          (str(afile / "sessions"), "is a file, not a directory"),
                          (str(tmp_path / "looks.mcap"), "is a directory")):
        with pytest.raises(RecordingPathError, match=message):
            session_file(path)
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "roshome"))
    f = session_file(DEFAULT_RECORDING_PATH)
    assert os.path.dirname(f) == str(tmp_path / "roshome" / "bayes_cad") and os.path.isdir(os.path.dirname(f))
    monkeypatch.delenv("ROS_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert session_file(DEFAULT_RECORDING_PATH).startswith(str(tmp_path / "home" / ".ros" / "bayes_cad") + os.sep)


def test_recover_never_replaces_its_input(tmp_path, paper_contacts):
    from bayes_cad_ros.cli import main
    path = str(tmp_path / "live.mcap")
    rec = Recorder(path)
    for i, c in enumerate(paper_contacts[:4]):
        rec.accepted_contact(c, i)
    cut = _bytes(path)                                   # as a kill -9 leaves it (no summary)
    rec.finish()
    with open(path, "wb") as f:
        f.write(cut)
    os.symlink(path, str(tmp_path / "link.mcap"))
    for out in (path, str(tmp_path / "link.mcap"), str(tmp_path / ".." / tmp_path.name / "live.mcap")):
        with pytest.raises(BagError, match="is the input file"):
            recover(path, out)
        assert main(["recover", path, "-o", out]) == 2
        assert _bytes(path) == cut
    with pytest.raises(BagError, match="is a directory"):
        recover(path, str(tmp_path))
    assert main(["recover", path]) == 0
    assert len(read_contacts(str(tmp_path / "live.recovered.mcap"))) == 4 and _bytes(path) == cut


def test_the_largest_ros_time_is_recorded_and_read_back(tmp_path, paper_contacts):
    path = str(tmp_path / "t.mcap")
    rec = Recorder(path)
    top = 2147483647 + 1e-9 * 999999999                  # float: 2147483648.0, one past int32 seconds
    assert rec.accepted_contact(_stamped(paper_contacts[0], top), 0)
    assert rec.accepted_contact(_stamped(paper_contacts[1], -5.25), 1)
    rec.finish()
    back = read_contacts(path)
    assert [c.stamp for c in back] == [top, -5.25] and rec.state()["encode_errors"] == 0
    stamp = read_messages(path)[-2][3]["header"]["stamp"]
    assert (stamp["sec"], stamp["nanosec"]) == (2147483647, 999999999)


def test_a_recorded_clear_drops_the_contacts_before_it(tmp_path, paper_contacts):
    path = str(tmp_path / "c.mcap")
    rec = Recorder(path)
    for i, c in enumerate(paper_contacts[:3]):
        rec.accepted_contact(_stamped(c, 100.0 + i), i)
    assert rec.cleared(3)
    for i, c in enumerate(paper_contacts[3:5]):
        rec.accepted_contact(c, i)
    rec.finish()
    back = read_contacts(path)
    assert [c.stamp for c in back] == [c.stamp for c in paper_contacts[3:5]]


def _bag_with(path, payloads, schema="sensor_msgs/msg/JointState", encoding="ros2msg", message_encoding="cdr",
              schema_data=None):
    from mcap.writer import Writer
    from bayes_cad_ros.io.msgdefs import schema_text
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        data = schema_text("sensor_msgs/msg/JointState").encode() if schema_data is None else schema_data
        cid = w.register_channel("/contacts", message_encoding, w.register_schema(schema, encoding, data))
        for i, p in enumerate(payloads):
            w.add_message(cid, i, p, i)
        w.finish()


def test_corrupt_or_foreign_cdr_in_a_bag_is_one_clear_error(tmp_path, repo_root, capsys):
    import struct
    from bayes_cad_ros.cli import main
    from bayes_cad_ros.io.msgdefs import encode
    good = encode("sensor_msgs/msg/JointState", {"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "+x"},
                                                 "name": ["j1", "j2"], "position": [0.1, 0.2]})
    cases = {"truncated": [good, good[:20]], "random": [bytes(range(60))], "empty": [b""],
             "huge_length": [good[:16] + struct.pack("<I", 0xFFFFFFF0) + good[20:]],
             "foreign": [encode("std_msgs/msg/String", {"data": "hello world"})],
             "bad_utf8": [good.replace(b"j1", b"\xff\xfe")]}
    paths = {}
    for name, payloads in cases.items():
        paths[name] = str(tmp_path / f"{name}.mcap")
        _bag_with(paths[name], payloads)
    paths["json"] = str(tmp_path / "json.mcap")
    _bag_with(paths["json"], [b'{"a": 1}'], encoding="jsonschema", message_encoding="json", schema_data=b"{}")
    paths["bad_schema"] = str(tmp_path / "bad_schema.mcap")
    _bag_with(paths["bad_schema"], [good], schema_data=b"this is not ( a schema")
    scene = os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml")
    for name, path in paths.items():
        with pytest.raises(BagError) as err:
            read_contacts(path)
        assert "/contacts" in str(err.value) and path in str(err.value), (name, err.value)
        if name == "truncated":
            assert "message 1 is not a valid sensor_msgs/msg/JointState" in str(err.value)
        capsys.readouterr()
        for argv in (["solve", scene, "--contacts", path, "--quiet"], ["check", scene, "--contacts", path]):
            assert main(argv) == 2, (name, argv)
            err_text = capsys.readouterr().err
            assert err_text.count("bayes-cad: error:") == 1 and "Traceback" not in err_text, (name, err_text)
        assert main(["recover", path, "-o", str(tmp_path / f"{name}.out.mcap")]) == 0   # bytes copied, never decoded


@pytest.fixture()
def small_disk(tmp_path):
    """A directory on a 192 KiB tmpfs (the tests run as root, as CI does); unmounted afterwards."""
    import subprocess
    d = tmp_path / "small"
    d.mkdir()
    out = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=192k", "tmpfs", str(d)], capture_output=True, text=True)
    assert out.returncode == 0, f"a small tmpfs is needed to test a full disk (run as root): {out.stderr}"
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_a_full_disk_stops_the_recording_and_keeps_what_was_flushed(small_disk, paper_contacts):
    path = str(small_disk / "s.mcap")
    errors = []
    rec = Recorder(path, flush_period=0.0, chunk_size=4096, on_error=errors.append)
    for i, c in enumerate(paper_contacts[:5]):
        assert rec.accepted_contact(c, i)
    raw = bytes(range(256)) * 4
    n = 0
    while rec.write_raw("/joint_states", "sensor_msgs/msg/JointState", raw) and n < 10000:
        n += 1
    assert 10 < n < 10000 and len(errors) == 1 and "No space left on device" in errors[0]
    st = rec.state()
    assert not st["ok"] and st["error"] == errors[0] and rec.closed
    assert not rec.accepted_contact(paper_contacts[5], 5) and not rec.flush()   # no exception, nothing written
    rec.finish()
    assert rec.state()["lost"] == 2
    info = recover(path, str(small_disk.parent / "rec.mcap"))
    assert info["topics"]["/joint_states"] == n               # flush_period 0: every message written was flushed
    assert len(read_contacts(info["output"])) == 5
