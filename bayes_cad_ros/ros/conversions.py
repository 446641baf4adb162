"""The one place where ROS messages meet arrays and plain data."""

import json
import math

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, PoseWithCovarianceStamped, Quaternion, TransformStamped
from rclpy.serialization import deserialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from ..io.bag import stamp_parts

try:                                    # every apt Jazzy install has it; the PyPI wheels do not
    from tf2_msgs.msg import TFMessage
except ImportError:                     # pragma: no cover - exercised by a test that hides the module
    TFMessage = None

MAX_INPUT_BYTES = 1 << 20               # a JointState of 256 joints is ~25 KB; anything near 1 MiB is an attack


def stamp_to_sec(stamp):
    """builtin_interfaces/Time -> float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def sec_to_stamp(t):
    """Convert float seconds to builtin_interfaces/Time (clamped to its int32 seconds, as recorded)."""
    sec, ns = stamp_parts(t)
    return Time(sec=sec, nanosec=ns)


def parse_joint_state(data):
    """Deserialise a raw ``sensor_msgs/JointState``, refusing what is not one.

    Parameters
    ----------
    data : bytes
        CDR as received by a raw subscription.

    Returns
    -------
    msg : sensor_msgs/JointState or None
    reason : str or None
        Why the bytes were refused (not CDR of the type, truncated, a length past the end,
        more than ``MAX_INPUT_BYTES``, invalid UTF-8 in a string, ``nanosec`` >= 1e9).
    """
    if len(data) > MAX_INPUT_BYTES:
        return None, f"payload of {len(data)} bytes (more than {MAX_INPUT_BYTES} for one JointState)"
    try:
        msg = deserialize_message(data, JointState)
    except Exception as exc:   # noqa: B902 - rclpy raises RMWError (and others) on bad bytes
        return None, f"not a valid sensor_msgs/msg/JointState ({len(data)} bytes): {str(exc).splitlines()[0][:120]}"
    # rosidl decodes invalid UTF-8 with replacement characters: a string holding one was not valid text
    if "\ufffd" in msg.header.frame_id or any("\ufffd" in n for n in msg.name):
        return None, "invalid UTF-8 in header.frame_id or a joint name"
    if msg.header.stamp.nanosec >= 1_000_000_000:
        return None, f"header.stamp.nanosec {msg.header.stamp.nanosec} is not below 1e9"
    return msg, None


def joint_state_arrays(msg):
    """(names, positions, stamp seconds) of a JointState (positions as floats, may hold NaN)."""
    return list(msg.name), [float(v) for v in msg.position], stamp_to_sec(msg.header.stamp)


def contact_to_joint_state(contact):
    """Convert an accepted Contact to a JointState (frame_id: the face; readings used)."""
    m = JointState()
    m.header.stamp = sec_to_stamp(contact.stamp)
    m.header.frame_id = contact.face
    m.name = list(contact.joint_names)
    m.position = [float(v) for v in contact.positions]
    return m


def msg_to_dict(msg):
    """Convert a rosidl message to plain data (dicts, lists, numbers, strings), for recording."""
    if hasattr(msg, "get_fields_and_field_types"):
        out = {}
        for f, t in msg.get_fields_and_field_types().items():
            v = getattr(msg, f)
            if t in ("octet", "byte") and isinstance(v, (bytes, bytearray)):
                v = v[0]                      # a scalar byte field is a length-1 bytes object
            out[f] = msg_to_dict(v)
        return out
    if isinstance(msg, (list, tuple)):
        return [msg_to_dict(v) for v in msg]
    if hasattr(msg, "tolist"):
        return msg.tolist()
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    return msg


def matrix_to_pose(T):
    """Convert a pose matrix, shape (4, 4), to ``geometry_msgs/Pose`` (quaternion x, y, z, w)."""
    q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    return Pose(position=Point(x=float(T[0][3]), y=float(T[1][3]), z=float(T[2][3])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def estimate_to_msg(est, frame_id, stamp):
    """Convert a frame estimate to ``geometry_msgs/PoseWithCovarianceStamped``.

    Parameters
    ----------
    est : dict
        From :func:`~bayes_cad_ros.problems.estimates.frame_estimate`: ``matrix`` (4, 4) and
        ``covariance`` (36, REP 103 order).
    frame_id : str
        The scene's root frame.
    stamp : builtin_interfaces/Time

    Returns
    -------
    geometry_msgs/PoseWithCovarianceStamped
    """
    m = PoseWithCovarianceStamped()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.pose.pose = matrix_to_pose(np.asarray(est["matrix"]))
    m.pose.covariance = [float(v) for v in est["covariance"]]
    return m


def estimates_to_tf(estimates, frame_id, stamp):
    """Convert frame estimates to a ``tf2_msgs/TFMessage`` for ``/tf_static`` (None without tf2_msgs).

    Parameters
    ----------
    estimates : list of dict
        :func:`~bayes_cad_ros.problems.estimates.frame_estimate` outputs (``frame``, ``matrix``).
    frame_id : str
        The parent of every transform (the scene's root frame).
    stamp : builtin_interfaces/Time

    Returns
    -------
    tf2_msgs/TFMessage or None
    """
    if TFMessage is None:
        return None
    out = []
    for est in estimates:
        p = matrix_to_pose(np.asarray(est["matrix"]))
        t = TransformStamped()
        t.header.frame_id = frame_id
        t.header.stamp = stamp
        t.child_frame_id = est["frame"]
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = \
            p.position.x, p.position.y, p.position.z
        t.transform.rotation = p.orientation
        out.append(t)
    return TFMessage(transforms=out)


def poses_to_pose_array(Ts, frame_id, stamp):
    """Convert poses, shape (n, 4, 4), in ``frame_id`` at ``stamp`` to ``geometry_msgs/PoseArray``."""
    m = PoseArray()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.poses = [matrix_to_pose(T) for T in Ts]
    return m


def _pose_msg(d):
    """Convert ``{"position": [x, y, z], "orientation": [x, y, z, w]}`` (a suggestion's pose) to a Pose."""
    p, q = d["position"], d["orientation"]
    return Pose(position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def suggestions_to_pose_array(doc, frame_id, stamp):
    """Convert a suggestion document's approach (stand-off) tool poses, best first, to ``geometry_msgs/PoseArray``."""
    m = PoseArray()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.poses = [_pose_msg(s["standoff_pose"]) for s in doc.get("suggestions", [])]
    return m


def suggestion_markers(doc, frame_id, stamp, length=0.05):
    """Arrows along each suggested approach, ending at the touch point, and rank labels (``visualization_msgs/MarkerArray``).

    The first marker deletes the previous set; the best suggestion is green, the others fade to yellow.
    """
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id, clear.header.stamp, clear.ns = frame_id, stamp, "suggested_contacts"
    out = [clear]
    sugg = doc.get("suggestions", [])
    for k, s in enumerate(sugg):
        tip, axis = np.asarray(s["point"], dtype=float), np.asarray(s["approach_axis"], dtype=float)
        start = tip - (float(s.get("stand_off", 0.02)) + length) * axis
        colour = ColorRGBA(r=float(k / max(len(sugg) - 1, 1)), g=1.0, b=0.0, a=0.9)
        for mid, mtype in ((2 * k, Marker.ARROW), (2 * k + 1, Marker.TEXT_VIEW_FACING)):
            m = Marker(ns="suggested_contacts", id=mid, type=mtype, action=Marker.ADD, color=colour)
            m.header.frame_id, m.header.stamp = frame_id, stamp
            m.pose.orientation.w = 1.0
            if mtype == Marker.ARROW:
                m.points = [Point(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in (start, tip)]
                m.scale.x, m.scale.y, m.scale.z = 0.004, 0.008, 0.012     # shaft, head diameter, head length
            else:
                m.pose.position = Point(x=float(start[0]), y=float(start[1]), z=float(start[2]) + 0.01)
                m.scale.z = 0.02
                m.text = f"{s['rank']}: {s['artefact']}"
            out.append(m)
    return MarkerArray(markers=out)


def ik_solution_msg(names, values, stamp):
    """Convert named joint values (n names, n values: rad or m) at ``stamp`` to ``sensor_msgs/JointState``."""
    m = JointState()
    m.header.stamp = stamp
    m.name = list(names)
    m.position = [float(v) for v in values]
    return m


def json_msg(doc):
    """Return a JSON document as std_msgs/String."""
    return String(data=json.dumps(doc, allow_nan=False, default=_json_default))


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def dumps(doc):
    """JSON text (NaN/inf as null) for service responses."""
    return json.dumps(_clean(doc), default=_json_default)


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)) and not math.isfinite(float(v)):
        return None
    return v


def diagnostic_status(name, level, message, values, hardware_id="bayes_cad"):
    """Return a ``diagnostic_msgs/DiagnosticStatus``.

    Parameters
    ----------
    name, message, hardware_id : str
    level : int
        0 OK, 1 WARN, 2 ERROR, 3 STALE.
    values : dict
        Written as string key/value pairs.

    Returns
    -------
    diagnostic_msgs/DiagnosticStatus
    """
    st = DiagnosticStatus()
    st.name = name
    st.level = bytes([level]) if isinstance(DiagnosticStatus().level, bytes) else level
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return st


def diagnostic_array(statuses, stamp):
    """Return DiagnosticArray of statuses."""
    m = DiagnosticArray()
    m.header.stamp = stamp
    m.status = list(statuses)
    return m


def progress_status(p):
    """Solver Progress -> DiagnosticStatus."""
    return diagnostic_status("bayes_cad: solve", 0, p.phase, {
        "phase": p.phase, "generation": p.generation, "temperature": f"{p.temperature:.6g}",
        "n_samples": p.n_samples, "best_log_posterior": f"{p.best_log:.6g}", "best_log_se": f"{p.best_se:.3g}",
        "evaluations": p.evaluations, "sampler": p.sampler})
