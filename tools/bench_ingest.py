#!/usr/bin/env python3
"""Joint-state ingestion bench: the real node, a paced publisher, counts and memory.

    .venv/bin/python tools/bench_ingest.py --rate 1000 --seconds 30 --solve
    .venv/bin/python tools/bench_ingest.py --rate 1000 --seconds 12 --distinct-names 100000
    .venv/bin/python tools/bench_ingest.py --rate 1000 --seconds 600 --solve   # a soak run
    .venv/bin/python tools/bench_ingest.py --play 20000     # `bayes-cad play` of a bag of 20000 joint states

Starts ``bayes_cad_node`` (own ROS domain, localhost discovery, no recording unless
``--record``), publishes ``sensor_msgs/JointState`` on ``joint_states`` at ``--rate`` Hz
(6 joints; with ``--distinct-names N`` each message carries new names, N in all), runs
solves back to back meanwhile with ``--solve``, then compares what the node counted
(``~/status``: accepted + rejected joint states) with what was sent, and reports the
node's resident memory (sampled every 0.5 s) and the solver process's.  One JSON line
per run on stdout.  Speed goals live here, not in the tests.
"""

import argparse
import json
import os
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "test"))

from ros_helpers import (Client, NodeProcess, children, isolated_env, joint_msg, pick_domain, ros_context,  # noqa: E402
                         rss_mb)


def publish(client, rate, seconds, distinct, sent):
    """Paced publisher: ``rate`` messages per second for ``seconds`` (catching up when late)."""
    names = [f"j{i}" for i in range(1, 7)]
    period = 1.0 / rate
    n_total = int(round(rate * seconds))
    t0 = time.perf_counter()
    for k in range(n_total):
        due = t0 + k * period
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        if distinct:
            names = [f"flood_{(6 * k + i) % distinct}" for i in range(6)]
        client.pub_joints.publish(joint_msg(names, [0.001 * k] * 6, 5000.0 + k * period))
        sent["n"] += 1
    sent["seconds"] = time.perf_counter() - t0


def run(args):
    import tempfile
    env = isolated_env(pick_domain() if args.domain is None else args.domain)
    tmp = tempfile.mkdtemp(prefix="bench_ingest_")
    params = {"recording_path": os.path.join(tmp, "bench.mcap") if args.record else "", "seed": 0}
    for kv in args.param:
        k, _, v = kv.partition("=")
        params[k] = v
    args.env = env
    with ros_context(env):
        proc = NodeProcess(env, tmp, params, name="bench")
        client = Client()
        try:
            if not client.wait_for_services(30) or not client.wait_for_subscribers(client.pub_joints, timeout=30):
                raise SystemExit(f"node did not come up:\n{proc.log()[-3000:]}")
            return play(args, proc, client, tmp) if args.play else measure(args, proc, client, tmp)
        finally:
            client.close()
            proc.stop()


def play(args, proc, client, tmp):
    """Write a bag of ``args.play`` joint states (1 kHz stamps), ``bayes-cad play`` it, count what the node took."""
    import subprocess
    from bayes_cad_ros.io.bag import JOINT_STATE, BagWriter
    from bayes_cad_ros.io.msgdefs import encode
    bag = os.path.join(tmp, "play.mcap")
    w = BagWriter(bag, chunk_size=1 << 20)
    for k in range(args.play):
        stamp = {"sec": 100 + k // 1000, "nanosec": (k % 1000) * 1_000_000}
        msg = {"header": {"stamp": stamp}, "name": [f"j{i}" for i in range(1, 7)], "position": [0.1] * 6}
        w.write_raw("/joint_states", JOINT_STATE, encode(JOINT_STATE, msg), k)
    w.finish()
    before = status(client)["joint_states"]
    t0 = time.time()
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "play", bag], env=args.env, capture_output=True,
                         text=True, timeout=600)
    seconds = time.time() - t0
    client.wait_for(lambda: status(client)["joint_states"] - before >= args.play, 10, period=0.5)
    n = status(client)["joint_states"] - before
    return {"play": args.play, "counted": n, "dropped": args.play - n, "play_seconds": round(seconds, 1),
            "play_exit": out.returncode, "params": args.param}


def status(client):
    return json.loads(client.call("status", timeout=60).message)


def measure(args, proc, client, tmp):
    if args.solve:
        from ros_helpers import contact_msg
        from bayes_cad_ros.problems.contacts import load_contacts_yaml
        for c in load_contacts_yaml(os.path.join(ROOT, "msg_examples", "paper_contacts.yaml")):
            client.pub_contacts.publish(contact_msg(c))
        client.wait_for(lambda: status(client)["contacts_accepted"] == 10, 20)
    base = status(client)
    before = base["joint_states"] + sum(base["joint_states_rejected"].values())
    sent, peak, solves = {"n": 0}, {"node": 0.0, "worker": 0.0}, {"n": 0, "ok": 0}
    done = threading.Event()

    def sampler():
        while not done.is_set():
            peak["node"] = max(peak["node"], rss_mb(proc.proc.pid))
            peak["worker"] = max([peak["worker"]] + [rss_mb(c) for c in children(proc.proc.pid)])
            time.sleep(0.5)

    def solver():
        while not done.is_set():
            r = client.call("solve", timeout=600)
            solves["n"] += 1
            solves["ok"] += int(r.success)
    threads = [threading.Thread(target=sampler, daemon=True)]
    if args.solve:
        threads.append(threading.Thread(target=solver, daemon=True))
    for th in threads:
        th.start()
    publish(client, args.rate, args.seconds, args.distinct_names, sent)
    # let the node drain what is queued, then count
    last, end = -1, time.time() + 30
    while time.time() < end:
        st = status(client)
        counted = st["joint_states"] + sum(st["joint_states_rejected"].values()) - before
        if counted >= sent["n"] or counted == last:
            break
        last = counted
        time.sleep(1.0)
    done.set()
    for th in threads:
        th.join(610 if th.name != "sampler" else 5)
    return {"rate": args.rate, "seconds": round(sent["seconds"], 2), "sent": sent["n"], "counted": counted,
            "dropped": sent["n"] - counted, "drop_pct": round(100.0 * (sent["n"] - counted) / max(1, sent["n"]), 3),
            "rejected": st["joint_states_rejected"], "solves": solves, "node_rss_peak_mb": round(peak["node"], 1),
            "worker_rss_peak_mb": round(peak["worker"], 1), "params": args.param, "record": args.record,
            "distinct_names": args.distinct_names, "joint_names_buffered": st.get("joint_names")}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--solve", action="store_true", help="run solves back to back while publishing")
    p.add_argument("--record", action="store_true", help="record the session (default: recording off)")
    p.add_argument("--distinct-names", type=int, default=0, help="flood with this many distinct joint names")
    p.add_argument("--param", action="append", default=[], help="node parameter name=value (repeatable)")
    p.add_argument("--domain", type=int, default=None)
    p.add_argument("--play", type=int, default=0, help="play a bag of this many joint states instead of publishing")
    print(json.dumps(run(p.parse_args(argv))), flush=True)


if __name__ == "__main__":
    main()
