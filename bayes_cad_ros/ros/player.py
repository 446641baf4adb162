"""``bayes-cad play``: publish recorded contacts and joint states into a live ROS graph.

The recorded CDR bytes are published as they are (rclpy publishes serialized messages),
in log-time order, at the recorded timing (``--realtime``) or else as fast as the node is
specified to take them: at most ``MAX_RATE`` messages a second (measured: 20000 joint states
published back to back reached a node 70 % complete, best effort or reliable, because the
writer's history and the sockets overflow; at 1 kHz all arrive).
Outputs and the node's own ``accepted_contacts`` are not replayed by default, so a live
node is fed exactly its inputs.
"""

import time

from ..io.bag import ACCEPTED_TOPIC, JOINT_STATE, BagError, iter_raw, topics

MAX_RATE = 1000.0        # messages per second when not --realtime


def input_topics(path):
    """Return the JointState input topics of a bag: ``*contacts`` and ``*joint_states``."""
    tp = topics(path)
    return sorted(t for t, d in tp.items() if d == JOINT_STATE and t != ACCEPTED_TOPIC
                  and (t.rstrip("/").endswith("contacts") or t.rstrip("/").endswith("joint_states"))
                  and "/bayes_cad" not in t)


def play(path, realtime=False, rate=1.0, topics=None, wait=10.0, remap=(), log=print):
    """Publish; returns the exit status (0 when everything was published)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    chosen = topics or input_topics(path)
    if not chosen:
        raise BagError(f"{path}: no contact or joint-state topics to play")
    mapping = dict(r.split(":=", 1) for r in remap)
    records = sorted(iter_raw(path, chosen), key=lambda r: r[2].log_time)
    if not records:
        raise BagError(f"{path}: the topics {chosen} hold no messages")
    rclpy.init()
    node = rclpy.create_node("bayes_cad_player")
    try:
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {t: node.create_publisher(JointState, mapping.get(t, t), qos) for t in chosen}
        end = time.time() + wait
        while time.time() < end and any(p.get_subscription_count() == 0 for p in pubs.values()):
            rclpy.spin_once(node, timeout_sec=0.05)
        missing = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
        if missing:
            log(f"warning: no subscriber on {missing} after {wait:g} s; publishing anyway")
        t0_bag, t0 = records[0][2].log_time, time.time()
        for i, (schema, channel, message) in enumerate(records):
            due = t0 + ((message.log_time - t0_bag) * 1e-9 / max(rate, 1e-9) if realtime else i / MAX_RATE)
            delay = due - time.time()
            if delay > 0:
                time.sleep(delay)
            pubs[channel.topic].publish(bytes(message.data))
        # let reliable writers deliver before shutting down
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        log(f"published {len(records)} messages from {path} on {', '.join(mapping.get(t, t) for t in chosen)}")
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
