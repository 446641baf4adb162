#!/usr/bin/env python3
"""Which joint-state ingestion keeps up at 1 kHz: executor, work placement, batching, QoS (stand-alone).

    .venv/bin/python tools/bench_ingest_variants.py mt,full,rel,1000 mt,batch,be,5000 --rounds 2
    .venv/bin/python tools/bench_ingest_variants.py mt,batch,be,5000 --hogs 2      # with two CPU hogs beside it

A variant is ``executor,work,reliability,depth``: executor ``mt`` (MultiThreadedExecutor, 4
threads, as the node) or ``st`` (SingleThreadedExecutor); work ``none`` (count only),
``full`` (deserialise and buffer in the callback), ``thread`` (the callback queues the
bytes, a thread does the work), ``batch`` (the callback also takes every further waiting
message, a thread does the work: what the node does); reliability ``rel`` or ``be``; the
subscription's depth.  For each variant a subscriber process and a paced publisher process
(RELIABLE, depth 1000, 6 joints, ``--rate`` Hz for ``--seconds``) run on their own domain;
one JSON line per run: messages sent and counted.  Variants run interleaved, round by round.
"""

import argparse
import json
import os
import queue
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "test"))


def _env(domain):
    env = os.environ.copy()
    env.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "PYTHONPATH": ROOT + os.pathsep + env.get("PYTHONPATH", "")})
    return env


def publisher(rate, seconds):
    """Publish paced joint states once a subscriber matched; print how many."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from ros_helpers import joint_msg
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    pub = node.create_publisher(JointState, "bench_joint_states", QoSProfile(depth=1000,
                                                                             reliability=ReliabilityPolicy.RELIABLE))
    end = time.time() + 30
    while pub.get_subscription_count() == 0 and time.time() < end:
        time.sleep(0.05)
    time.sleep(1.0)
    names, period, n = [f"j{i}" for i in range(1, 7)], 1.0 / rate, int(rate * seconds)
    t0 = time.perf_counter()
    for k in range(n):
        delay = t0 + k * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        pub.publish(joint_msg(names, [0.0] * 6, 100.0 + k * period))
    print(json.dumps({"sent": n, "seconds": round(time.perf_counter() - t0, 2)}), flush=True)
    time.sleep(3)


def subscriber(variant, listen):
    """Count what one variant takes in ``listen`` seconds; print it."""
    import rclpy
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from bayes_cad_ros.session.joint_buffer import JointBuffer
    kind, work, rel, depth = variant.split(",")
    rclpy.init()
    node = rclpy.create_node("bench_subscriber")
    count, q, buf, box = [0], queue.SimpleQueue(), JointBuffer(2000), []

    def process(data):
        m = deserialize_message(data, JointState)
        buf.add(list(m.name), [float(v) for v in m.position], m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)

    def callback(data):
        if work == "none":
            count[0] += 1
        elif work == "full":
            process(data)
            count[0] += 1
        else:
            q.put(data)
            if work == "batch":
                sub = box[0]
                with sub.handle:
                    while (taken := sub.handle.take_message(JointState, True)) is not None:
                        q.put(taken[0])

    def drain():
        while True:
            process(q.get())
            count[0] += 1
    threading.Thread(target=drain, daemon=True).start()
    qos = QoSProfile(depth=int(depth), history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE if rel == "rel" else ReliabilityPolicy.BEST_EFFORT)
    box.append(node.create_subscription(JointState, "bench_joint_states", callback, qos, raw=True,
                                        callback_group=MutuallyExclusiveCallbackGroup()))
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    ex = MultiThreadedExecutor(num_threads=4) if kind == "mt" else SingleThreadedExecutor()
    ex.add_node(node)
    sys.setswitchinterval(0.001)                      # as the node
    threading.Thread(target=ex.spin, daemon=True).start()
    time.sleep(listen)
    print(json.dumps({"variant": variant, "counted": count[0]}), flush=True)
    os._exit(0)


def hog(seconds):
    """Keep one core busy with numpy for ``seconds``."""
    import numpy as np
    end = time.time() + seconds
    while time.time() < end:
        np.linalg.svd(np.random.rand(200, 200))


def run_one(variant, rate, seconds, domain):
    me = [sys.executable, os.path.abspath(__file__)]
    env = _env(domain)
    sub = subprocess.Popen(me + ["--role", "sub", variant, "--listen", str(seconds + 8)], env=env,
                           stdout=subprocess.PIPE, text=True)
    time.sleep(2.0)
    pub = subprocess.run(me + ["--role", "pub", "--rate", str(rate), "--seconds", str(seconds)], env=env,
                         capture_output=True, text=True, timeout=seconds + 60)
    out = json.loads(sub.communicate(timeout=seconds + 60)[0].strip().splitlines()[-1])
    out.update(json.loads(pub.stdout.strip().splitlines()[-1]))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("variants", nargs="*", default=["mt,full,rel,1000", "mt,batch,be,5000"])
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--hogs", type=int, default=0, help="CPU-bound processes to run beside")
    p.add_argument("--domain", type=int, default=90)
    p.add_argument("--role", choices=["sub", "pub", "hog"], help=argparse.SUPPRESS)
    p.add_argument("--listen", type=float, default=18.0, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.role == "pub":
        return publisher(a.rate, a.seconds)
    if a.role == "sub":
        return subscriber(a.variants[0], a.listen)
    if a.role == "hog":
        return hog(a.seconds)
    total = a.rounds * len(a.variants) * (a.seconds + 12) + 30
    hogs = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--role", "hog", "--seconds", str(total)])
            for _ in range(a.hogs)]
    try:
        for r in range(a.rounds):
            for v in a.variants:
                out = run_one(v, a.rate, a.seconds, a.domain)
                out.update(round=r, load=os.getloadavg()[0])
                print(json.dumps(out), flush=True)
    finally:
        for h in hogs:
            h.kill()
            h.wait()


if __name__ == "__main__":
    main()
