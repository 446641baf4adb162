"""The node as a cell leaves it running: bad bytes, floods, 1 kHz joint states, dead workers, full disks, restarts.

The real bayes_cad_node as a subprocess on this run's own ROS domain (or the caller's
``ROS_DOMAIN_ID``), localhost discovery, bounded waits; each test stops what it starts.
The shared node runs in a namespace (``/cell``), so ``/diagnostics`` being absolute is tested
by every read of it.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ros_helpers import (ROOT, Client, NodeProcess, contact_msg, isolated_env, joint_msg, pick_domain, ros_context,
                         rss_mb, running_node)

pytestmark = pytest.mark.ros

ENV = isolated_env(pick_domain(offset=2))
NS = "/cell"
FUZZ_NS = "/fuzz"
NAMES = ["j1", "j2", "j3", "j4", "j5", "j6"]
SCENE = os.path.join(ROOT, "config", "scenes", "paper_calibration.yaml")


def test_the_callers_ros_domain_wins():
    assert pick_domain(caller="42") == 42 and pick_domain(offset=3, caller="42") == 42
    assert 1 <= pick_domain(caller="") <= 100 and pick_domain(offset=1, caller="") != pick_domain(caller="")
    assert isolated_env(42)["ROS_DOMAIN_ID"] == "42"


def test_the_ingestion_queue_keeps_order_survives_a_bad_message_and_counts_what_does_not_fit():
    from bayes_cad_ros.ros.ingest import IngestQueue
    seen, dropped, gate = [], [], threading.Event()

    def process(kind, data, t_ns):
        gate.wait(10)
        if data[0] == 1:
            raise ValueError("a message the handler chokes on")
        seen.append((kind, data[0], t_ns))
    q = IngestQueue(process, lambda kind, n: dropped.append((kind, n)), max_bytes=100)
    q.put([("joint_states", bytes([i]) * 30, i) for i in range(6)])    # 3 fit in 100 bytes, 3 do not
    assert dropped == [("joint_states", 3)] and q.state()["taken"] == {"joint_states": 3}
    q.put([("contacts", bytes([9]) * 10, 9)])
    gate.set()
    q.stop()
    assert seen == [("joint_states", 0, 0), ("joint_states", 2, 2), ("contacts", 9, 9)] and q.pending() == 0


@pytest.fixture(scope="module")
def ros():
    with ros_context(ENV) as rclpy:
        yield rclpy


def test_contacts_dds_acknowledged_are_kept_until_the_node_takes_them(ros):
    """The contacts QoS, on a reader nobody takes from while 1500 contacts arrive (the executor stalled)."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from bayes_cad_ros.ros.node import CONTACT_QOS
    tag = f"{os.getpid()}_{time.monotonic_ns() % 100000}"
    reader, writer = ros.create_node(f"contacts_reader_{tag}"), ros.create_node(f"contacts_writer_{tag}")
    try:
        got = []
        reader.create_subscription(JointState, f"qos_probe_{tag}", lambda m: got.append(m.header.stamp.sec), CONTACT_QOS)
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        pub = writer.create_publisher(JointState, f"qos_probe_{tag}", qos)
        end = time.time() + 20
        while pub.get_subscription_count() < 1 and time.time() < end:
            time.sleep(0.02)
        for k in range(1500):
            m = JointState()
            m.header.stamp.sec = k
            pub.publish(m)
        assert pub.wait_for_all_acked(Duration(seconds=20))        # DDS has acknowledged every one
        end = time.time() + 20
        while len(got) < 1500 and time.time() < end:                # only now does the node take them
            ros.spin_once(reader, timeout_sec=0.05)
        assert got == list(range(1500)), (len(got), got[:1])
    finally:
        reader.destroy_node()
        writer.destroy_node()


@pytest.fixture(scope="module")
def cell(ros, tmp_path_factory):
    d = tmp_path_factory.mktemp("cell")
    with running_node(ENV, str(d), {"recording_path": str(d / "cell.mcap"), "seed": 0, "pending_timeout": 3.0},
                      name="cell", namespace=NS) as (proc, client):
        yield proc, client, d


def status(client):
    return json.loads(client.call("status").message)


def counted(st, key):
    return sum(st[key].values())


# ---------------------------------------------------------------------- fuzz
def _valid_cdr(frame_id="+x", names=NAMES[:2], sec=1, nanosec=2):
    from bayes_cad_ros.io.msgdefs import encode
    return encode("sensor_msgs/msg/JointState", {"header": {"stamp": {"sec": sec, "nanosec": nanosec},
                                                            "frame_id": frame_id},
                                                 "name": list(names), "position": [0.1] * len(names)})


def fuzz_payloads(rng, n, huge=False):
    """``n`` payloads that are not a usable JointState: random, truncated, bad UTF-8, huge lengths, bad stamps.

    ``huge`` adds one of 1.5 MiB (delivered on a reliable topic; a best-effort one loses some of
    its fragments, so it would not be counted).  Empty payloads are sent apart (see the test).
    """
    import struct
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    def undeserialisable(data):
        try:   # as received: DDS pads a payload with zeros to a multiple of 4 bytes (a cut in the zeros of the
            # last, empty, sequence length is no cut on arrival)
            deserialize_message(data + bytes(-len(data) % 4), JointState)
        except Exception:   # noqa: B902 - the ROS deserialiser is the oracle
            return True
        return False
    out = [os.urandom(3 << 19)] if huge else []                       # 1.5 MiB
    good = _valid_cdr("+y", NAMES)
    while len(out) < n:
        kind = len(out) % 5
        if kind == 0:
            data = rng.bytes(int(rng.integers(1, 300)))
        elif kind == 1:
            data = good[:int(rng.integers(1, len(good)))]
        elif kind == 2:                                              # invalid UTF-8 in frame_id or a name
            bad = bytes([0xff, int(rng.integers(0, 256))])            # 0xff never occurs in UTF-8
            data = good.replace(b"+y", bad) if rng.random() < 0.5 else good.replace(b"j3", bad)
            out.append(data)
            continue
        elif kind == 3:                                              # a sequence longer than the payload
            off = 4 + 8 + 4 + 3 + 1                                  # header: stamp, frame_id length, '+y\0', pad
            data = good[:off] + struct.pack("<I", int(rng.choice([0xFFFFFFFF, 0x7FFFFFFF, 10 ** 6]))) + good[off + 4:]
        else:                                                        # nanosec >= 1e9
            out.append(_valid_cdr("+y", NAMES, 5, int(rng.integers(10 ** 9, 2 ** 32))))
            continue
        if undeserialisable(data):
            out.append(data)
    return out


@pytest.fixture()
def fuzz_cell(ros, tmp_path):
    """A node of its own, reliable on both inputs, with a fresh client (its writers' histories start empty).

    Reliable ``joint_states`` (the node's default is best effort): DDS drops best-effort samples while
    the receiving node is descheduled (measured with the node SIGSTOPped during the 1400-message burst:
    0.3 s lost none, 0.5 s ~185 of 700, 1 s 200-450; the subscription's ``message_lost`` event reported
    none of them), so only a reliable topic lets the test demand that every payload sent is counted.
    Its own namespace: the shared ``/cell`` node may be running.
    """
    with running_node(ENV, str(tmp_path), {"recording_path": str(tmp_path / "fuzz.mcap"), "seed": 0,
                                           "pending_timeout": 3.0, "joint_states_reliability": "reliable"},
                      name="fuzz", namespace=FUZZ_NS) as (proc, client):
        yield proc, client, tmp_path


def _stall(pid, after, seconds):
    """SIGSTOP a process ``after`` s from now for ``seconds`` (a node descheduled on a loaded host); returns the thread."""
    def run():
        time.sleep(after)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(seconds)
        finally:
            os.kill(pid, signal.SIGCONT)
    th = threading.Thread(target=run)
    th.start()
    return th


def test_fuzzed_payloads_never_stop_the_node_and_every_one_is_counted(fuzz_cell, paper_contacts):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy
    from sensor_msgs.msg import JointState
    from bayes_cad_ros.io.bag import ACCEPTED_TOPIC, iter_raw
    from bayes_cad_ros.ros.conversions import sec_to_stamp
    from bayes_cad_ros.ros.node import CONTACT_QOS, JOINT_STATE_DEPTH
    proc, client, d = fuzz_cell
    node = f"{FUZZ_NS}/bayes_cad_node"
    diag = client.subscribe(DiagnosticArray, "/diagnostics", latched=False)
    acks = client.subscribe(JointState, f"{node}/accepted_contacts", latched=False, depth=1000)   # they come in bursts
    rng = np.random.default_rng(15)
    bad_c, bad_j = fuzz_payloads(rng, 700, huge=True), fuzz_payloads(rng, 700)
    # an empty payload never reaches the node (Fast DDS drops it on a best-effort topic and stalls the sending
    # writer's own reliable stream): sent by another publisher, it must not disturb the valid contacts
    attacker = client.node.create_publisher(JointState, f"{FUZZ_NS}/contacts", 10)
    assert client.wait_for_subscribers(attacker, timeout=20)
    attacker.publish(b"")
    valid = [type(c)(c.face, c.joint_names, c.positions + 1e-6 * (i + 1), 3000.0 + i)
             for i, c in enumerate(paper_contacts * 3)]
    n_valid = len(valid) + 1 + 1
    # by construction nothing is dropped while the node is stopped: every message of a writer stays in its
    # history (depth 1000) until the node has acknowledged it, and fits in the node's reader history
    n_c, n_j = len(bad_c) + n_valid, len(bad_j) + 3
    assert max(n_c, n_j) <= 1000 and CONTACT_QOS.history == HistoryPolicy.KEEP_ALL and n_j <= JOINT_STATE_DEPTH
    top = contact_msg(paper_contacts[4])
    top.header.stamp.sec, top.header.stamp.nanosec = 2147483647, 999999999      # the largest ROS time
    stall = _stall(proc.proc.pid, 0.2, 1.0)        # the node stopped for 1 s in the middle of the burst
    for k in range(max(len(bad_c), len(bad_j))):
        for pub, bad in ((client.pub_contacts, bad_c), (client.pub_joints, bad_j)):
            if k < len(bad):
                pub.publish(bad[k])
        if k % 23 == 0 and valid:
            client.pub_contacts.publish(contact_msg(valid.pop()))
        time.sleep(0.001)
    stall.join()
    client.pub_contacts.publish(top)
    # a joint state from the far future, then a contact that takes its readings from joint_states
    now = time.time()
    client.pub_joints.publish(joint_msg(NAMES, np.zeros(6), 2147483647.0))
    client.pub_joints.publish(joint_msg(NAMES, paper_contacts[7].positions, now - 0.004))
    m = contact_msg(type(paper_contacts[7])(paper_contacts[7].face, [], np.zeros(0), now), with_readings=False)
    client.pub_contacts.publish(m)
    client.pub_joints.publish(joint_msg(NAMES, paper_contacts[7].positions, now + 0.006))
    # DDS has delivered every payload into the node's reader: from here on, a shortfall is the node's
    for pub in (client.pub_contacts, client.pub_joints):
        assert pub.wait_for_all_acked(Duration(seconds=30)), f"{pub.topic_name}: not acknowledged in 30 s"

    def counts():
        st = status(client)
        return {"contacts malformed": st["contacts_rejected"].get("malformed", 0),
                "joint_states malformed": st["joint_states_rejected"].get("malformed", 0),
                "contacts accepted": st["contacts_accepted_total"], "taken": st["ingest"]["taken"],
                "pending": st["ingest"]["pending"]}
    want = {"contacts malformed": len(bad_c), "joint_states malformed": len(bad_j), "contacts accepted": n_valid,
            "taken": {"contacts": n_c, "joint_states": n_j}, "pending": 0}
    assert client.wait_for(lambda: counts() == want, 60, period=0.5), (counts(), want, proc.log()[-3000:])
    st = status(client)
    assert st["joint_states_rejected"]["future_stamp"] == 1 and proc.proc.poll() is None
    assert client.wait_for(lambda: len(acks) == n_valid, 20), len(acks)
    stamps = {(a.header.stamp.sec, a.header.stamp.nanosec) for a in acks}
    assert (2147483647, 999999999) in stamps and (sec_to_stamp(now).sec, sec_to_stamp(now).nanosec) in stamps
    # every acknowledged contact is in the (live) recording; every malformed payload is recorded as rejected
    recorded, rejected = [], 0
    for _, channel, message in iter_raw(str(d / "fuzz.mcap"), tolerate_truncation=True):
        if channel.topic == ACCEPTED_TOPIC:
            recorded.append(message)
        elif channel.topic == "/bayes_cad/rejected" and b"malformed" in message.data:
            rejected += 1
    assert len(recorded) == st["contacts_accepted_total"] and rejected == len(bad_c) + len(bad_j)   # flushed by the last ack
    assert client.wait_for(lambda: any(s.name.startswith(node) and kv.key == "rejected.malformed"
                                       and int(kv.value) == len(bad_c)
                                       for a in diag for s in a.status for kv in s.values), 10)
    assert "Traceback" not in proc.log() and client.call("status").success


# ---------------------------------------------------------------------- rate and memory
def _publish_at(client, rate, seconds, make):
    period, n = 1.0 / rate, int(round(rate * seconds))
    t0 = time.perf_counter()
    for k in range(n):
        delay = t0 + k * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        client.pub_joints.publish(make(k))
    return n


def test_joint_states_at_1khz_for_30s_during_solves_are_all_counted(cell, paper_contacts):
    proc, client, _ = cell
    assert client.call("clear_measurements").success
    for c in paper_contacts:
        client.pub_contacts.publish(contact_msg(c))
    assert client.wait_for(lambda: status(client)["contacts_accepted"] == 10, 20)
    before = status(client)
    c0 = before["joint_states"] + counted(before, "joint_states_rejected")
    done, solves, rss = threading.Event(), [], []

    def solve_loop():
        while not done.is_set():
            solves.append(client.call("solve", timeout=300))

    def sample():
        while not done.is_set():
            rss.append((time.monotonic(), rss_mb(proc.proc.pid)))
            time.sleep(0.5)
    threads = [threading.Thread(target=solve_loop), threading.Thread(target=sample)]
    for th in threads:
        th.start()
    t0 = time.monotonic()
    try:
        sent = _publish_at(client, 1000.0, 30.0, lambda k: joint_msg(NAMES, np.full(6, 1e-4 * k), 20000.0 + 1e-3 * k))
    finally:
        done.set()
        for th in threads:
            th.join(300)

    def drained():
        st = status(client)
        return st["joint_states"] + counted(st, "joint_states_rejected") - c0 >= sent
    assert client.wait_for(drained, 30, period=0.5)
    st = status(client)
    assert st["joint_states"] + counted(st, "joint_states_rejected") - c0 == sent == 30000     # 0 dropped
    assert counted(st, "joint_states_rejected") == counted(before, "joint_states_rejected")
    assert solves and all(r.success for r in solves), [r.message[:200] for r in solves if not r.success]
    early = max(m for t, m in rss if t - t0 < 8.0)
    late = max(m for t, m in rss)
    assert late - early < 40.0 and late < 400.0, rss                 # bounded: the buffer is full after 2 s


def test_a_flood_of_distinct_joint_names_stays_under_the_memory_cap(cell):
    proc, client, _ = cell
    before, rss0 = status(client), rss_mb(proc.proc.pid)
    names = 100

    def flood(k):
        return joint_msg([f"flood_{names * k + i}" for i in range(names)], np.zeros(names), 30000.0 + 1e-3 * k)
    sent = _publish_at(client, 500.0, 2.0, flood)                      # 1000 messages: 100000 distinct names
    assert client.wait_for(lambda: status(client)["joint_states"] - before["joint_states"] == sent, 30)
    st = status(client)
    assert st["joint_names"] == 256 and st["joint_names_evicted"] - before["joint_names_evicted"] >= 100000 - 256
    grown = rss_mb(proc.proc.pid) - rss0
    assert grown < 40.0 and rss_mb(proc.proc.pid) < 300.0, (rss0, grown)   # README: joint buffer <= 10 MB


# ---------------------------------------------------------------------- the supervised solver process
def test_a_killed_solver_is_answered_within_2s_and_a_slow_one_is_killed_at_solve_timeout(cell, paper_contacts):
    from std_srvs.srv import Trigger
    proc, client, _ = cell
    assert client.call("clear_measurements").success          # its own contacts: it must not rely on test order
    for c in paper_contacts:
        client.pub_contacts.publish(contact_msg(c))
    assert client.wait_for(lambda: status(client)["contacts_accepted"] == 10, 20)
    # solves of minutes: 50 generations without improvement, and no early stop once the best settles
    assert all(r.successful for r in client.set_parameters(solver__ga__nc1=50, solver__ga_settle=False))
    pid = status(client)["worker"]["pid"]
    fut = client.srv["solve"].call_async(Trigger.Request())
    assert client.wait_for(lambda: (status(client)["progress"] or {}).get("generation", 0) > 0, 60)
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    assert client.wait_for(fut.done, 10)
    assert time.monotonic() - t0 < 2.0
    r = fut.result()
    assert not r.success and "solver process died (killed by SIGKILL)" in r.message, r.message
    st = status(client)
    assert not st["solving"] and st["worker"]["restarts"] == 1 and st["worker"]["pid"] != pid
    assert all(r.successful for r in client.set_parameters(solve_timeout=1.0))
    t0 = time.monotonic()
    r = client.call("solve", timeout=60)
    assert not r.success and "solve_timeout=1 s exceeded: the solver process was killed and restarted" in r.message
    assert time.monotonic() - t0 < 15.0 and status(client)["worker"]["restarts"] == 2
    assert all(r.successful for r in client.set_parameters(solve_timeout=600.0, solver__ga__nc1=1, solver__ga_settle=True))
    r = client.call("solve", timeout=300)
    assert r.success, r.message                                                        # the next solve works


# ---------------------------------------------------------------------- recordings that never destroy data
def _start(tmp, name, **params):
    proc = NodeProcess(ENV, str(tmp), params, name=name, node_name=name)
    client = Client(node_name=name)
    if not client.wait_for_services(20) or not client.wait_for_subscribers(client.pub_contacts, timeout=20):
        client.close()
        proc.stop()
        raise AssertionError(proc.log())
    return proc, client


def _acked(client, name, contacts):
    from sensor_msgs.msg import JointState
    acks = client.subscribe(JointState, f"/{name}/accepted_contacts", latched=False)
    time.sleep(0.3)
    for c in contacts:
        client.pub_contacts.publish(contact_msg(c))
    assert client.wait_for(lambda: len(acks) == len(contacts), 20)


def _map(r):
    assert r.success, r.message
    return [p["map"] for p in json.loads(r.message)["parameters"]]


def _bytes(path):
    with open(path, "rb") as f:
        return f.read()


def test_restart_resume_and_clear_keep_every_file_and_replay_the_live_map(ros, tmp_path, paper_contacts):
    path = tmp_path / "cell.mcap"
    first = [type(c)(c.face, c.joint_names, c.positions + 2e-3, 50.0 + i) for i, c in enumerate(paper_contacts)]
    proc, client = _start(tmp_path, "rec_one", recording_path=str(path))
    try:
        _acked(client, "rec_one", first)
        assert json.loads(client.call("clear_measurements").message) == {"cleared": 10, "recorded": True}
        _acked(client, "rec_one", paper_contacts)
        live = _map(client.call("solve"))
    finally:
        client.close()
        assert proc.stop() == 0
    kept = _bytes(path)
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "solve", SCENE, "--contacts", str(path), "--seed", "0",
                          "--json", str(tmp_path / "replay.json"), "--quiet"], env=ENV, cwd=ROOT, capture_output=True,
                         text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    assert [p["map"] for p in json.loads((tmp_path / "replay.json").read_text())["parameters"]] == live
    # a restart with the same recording_path, resuming from that very file
    proc, client = _start(tmp_path, "rec_two", recording_path=str(path), resume_from=str(path))
    try:
        st = json.loads(client.call("status").message)
        assert st["contacts_accepted"] == 10 and st["recording"]["path"] == str(tmp_path / "cell.1.mcap")
        assert _map(client.call("solve")) == live
    finally:
        client.close()
        assert proc.stop() == 0
    from bayes_cad_ros.io.bag import read_contacts
    assert _bytes(path) == kept and len(read_contacts(str(tmp_path / "cell.1.mcap"))) == 10
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "recover", str(path), "-o", str(path)], env=ENV,
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "is the input file" in out.stderr and _bytes(path) == kept


@pytest.fixture()
def small_disk(tmp_path):
    """A directory on a 128 KiB tmpfs (the tests run as root, as CI does); unmounted afterwards."""
    d = tmp_path / "small"
    d.mkdir()
    out = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=128k", "tmpfs", str(d)], capture_output=True, text=True)
    assert out.returncode == 0, f"a small tmpfs is needed to test a full disk (run as root): {out.stderr}"
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_a_full_disk_stops_the_recording_not_the_node(ros, small_disk, paper_contacts):
    from diagnostic_msgs.msg import DiagnosticArray
    from bayes_cad_ros.io.bag import read_contacts, recover
    path = small_disk / "s.mcap"
    proc, client = _start(small_disk.parent, "full_disk", recording_path=str(path), diagnostics_period=0.2)
    diag = client.subscribe(DiagnosticArray, "/diagnostics", latched=False)
    rng = np.random.default_rng(0)
    try:
        _acked(client, "full_disk", paper_contacts)
        k = 0
        while json.loads(client.call("status").message)["recording"]["ok"] and k < 60000:
            _publish_at(client, 1000.0, 0.5, lambda j: joint_msg(NAMES, rng.normal(size=6), 40000.0 + 1e-3 * (k + j)))
            k += 500
        st = json.loads(client.call("status").message)
        assert not st["recording"]["ok"] and "No space left on device" in st["recording"]["error"], st
        assert client.wait_for(lambda: any(s.name.endswith("recording") and s.level in (2, b"\x02")
                                           and "No space left" in s.message for a in diag for s in a.status), 10)
        extra = type(paper_contacts[0])(paper_contacts[0].face, paper_contacts[0].joint_names,
                                        paper_contacts[0].positions + 1e-5, 77.0)
        _acked(client, "full_disk", [extra])                          # still accepted, said not recorded
        r = client.call("solve")                                      # services answer, solves work
        assert r.success, r.message
    finally:
        client.close()
        assert proc.stop() == 0, proc.log()[-3000:]
    assert "accepted but not recorded" in proc.log()
    info = recover(str(path), str(small_disk.parent / "recovered.mcap"))
    assert len(read_contacts(info["output"])) == 10                   # what was acknowledged before the disk filled


@pytest.mark.parametrize("bad", ["under_a_file", "directory.mcap"])
def test_a_bad_recording_path_is_one_message_and_exit_2(ros, tmp_path, bad):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "directory.mcap").mkdir()
    path = tmp_path / "afile" / "s.mcap" if bad == "under_a_file" else tmp_path / "directory.mcap"
    proc = NodeProcess(ENV, str(tmp_path), {"recording_path": str(path)}, name=bad, node_name=f"bad_{bad[:5]}")
    try:
        proc.proc.wait(60)
    except subprocess.TimeoutExpired:
        pass
    code, log = proc.stop(), proc.log()
    assert code == 2 and log.count("bayes_cad_node: error: parameter recording_path:") == 1, log
    assert "Traceback" not in log and ("is a file" in log or "is a directory" in log)
