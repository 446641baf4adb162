"""``bayes_cad_node``: the ROS 2 shell around a :class:`~bayes_cad_ros.session.session.Session`.

Inputs: ``joint_states`` and ``contacts`` (``sensor_msgs/JointState``; a contact's
``header.frame_id`` is the touched face).  Services (``std_srvs/Trigger``, JSON in
``message``): ``~/solve``, ``~/suggest_contacts`` (where to touch next: ranked JSON),
``~/clear_measurements``, ``~/status``.  Latched outputs
(``transient_local``): ``~/estimate`` (and ``~/estimate/<frame>``), ``~/uncertainty_samples``,
``~/ik_solution``, ``~/result``, ``~/markers``, ``~/suggested_contacts`` (approach poses) and
``~/suggested_contacts/markers`` (arrows at the suggested touches); ``~/progress``; ``/diagnostics`` and (with
tf2_msgs) the estimated frames on ``/tf_static``.  Everything is recorded to an MCAP session
file.  All other names are relative, so they remap and namespace.

Robustness: input bytes are taken off the executor in batches and processed by one thread
(:mod:`~bayes_cad_ros.ros.ingest`); every payload is deserialised under a guard (bad
bytes are rejected ``malformed``, counted and recorded); the solver runs in a supervised
process (:mod:`~bayes_cad_ros.session.worker`); a recording that fails stops with an error
on ``/diagnostics`` while the node keeps serving.
"""

import json
import os
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..api import write_calibration
from ..errors import BayesCadError
from ..io.bag import BagError, read_contacts
from ..io.recorder import DEFAULT_RECORDING_PATH, Recorder, RecordingPathError, expand_path, session_file
from ..problems.contacts import Rejected, Rejection
from ..resources import find
from ..scene.loader import load_scene
from ..scene.schema import SceneError
from ..session.session import Session
from ..session.worker import SolveWorker
from . import conversions as cv
from .ingest import IngestQueue

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
# contacts: every one must arrive (reliable), and keep-all: a keep-last reader acknowledges a sample, then discards
# it when more than `depth` wait untaken (measured: 1500 sent while the reader was not taken from, all
# acknowledged, 1000 kept); a keep-all reader stops acknowledging at its resource limit (Fast DDS: 5000 samples)
# and the writer keeps and re-sends the rest (measured: 7000 sent, all taken).  joint_states: best effort matches
# sensor-data publishers as well as reliable ones, with a depth for 5 s at 1 kHz if the executor stalls
# (measured: README "Joint-state rate")
CONTACT_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
JOINT_STATE_DEPTH = 5000
RELIABILITY = {"best_effort": ReliabilityPolicy.BEST_EFFORT, "reliable": ReliabilityPolicy.RELIABLE}
GHOST_MODES = ("all", "cycle")
# session attribute (and its type) each runtime-changeable parameter sets; the descriptors check the values
SESSION_PARAMETERS = {"seed": ("seed", int), "time_tolerance": ("time_tolerance", float),
                      "pending_timeout": ("pending_timeout", float), "uncertainty_samples": ("uncertainty_samples", int),
                      "future_tolerance": ("future_tolerance", float)}


class NodeConfigError(BayesCadError, RuntimeError):
    """A start-up parameter or file the node cannot work with (exit status 2, one message)."""


def _desc(text, read_only=False, int_range=None, float_range=None):
    d = ParameterDescriptor(description=text, read_only=read_only)
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float_range[0], to_value=float_range[1], step=0.0)]
    return d


# name, default, descriptor: ranges and read_only are enforced by rclpy before any callback runs
PARAMETERS = (
    ("scene_file", "config/scenes/paper_calibration.yaml",
     _desc("scene YAML (a path; shipped scenes are found in the package share)", read_only=True)),
    ("seed", 0, _desc("random seed of every solve", int_range=(0, 2 ** 31 - 1))),
    ("joint_state_buffer", 2000, _desc("joint-state samples kept per joint", int_range=(2, 1_000_000))),
    ("max_joints", 256, _desc("joint names kept in the joint-state buffer (the least recently updated is "
                              "forgotten first)", int_range=(1, 100_000))),
    ("future_tolerance", 5.0, _desc("joint states stamped more than this (s) ahead of the node's clock are "
                                    "rejected (future_stamp)", float_range=(0.0, 1e9))),
    ("joint_states_reliability", "best_effort",
     _desc("QoS reliability of the joint_states subscription: best_effort (matches sensor-data and reliable "
           "publishers) or reliable", read_only=True)),
    ("time_tolerance", 0.05, _desc("max distance (s) from a contact's stamp to the bracketing joint states",
                                   float_range=(1e-6, 60.0))),
    ("pending_timeout", 1.0, _desc("how long (s, wall) a contact without readings waits for its bracketing joint "
                                   "states", float_range=(0.0, 600.0))),
    ("uncertainty_samples", 50, _desc("poses published on ~/uncertainty_samples", int_range=(0, 1000))),
    ("recording_path", DEFAULT_RECORDING_PATH,
     _desc("directory (one file per session) or .mcap file of the session recording ($ROS_HOME and ~ expanded; "
           "an existing file is never overwritten); empty: no recording", read_only=True)),
    ("resume_from", "", _desc("MCAP bag whose accepted contacts are reloaded at start", read_only=True)),
    ("solve_timeout", 600.0, _desc("max seconds a solve may take: then its process is killed and restarted",
                                   float_range=(1.0, 1e6))),
    ("diagnostics_period", 1.0, _desc("seconds between diagnostics", float_range=(0.05, 3600.0))),
    ("ghost_count", 30, _desc("uncertainty ghosts drawn on ~/markers", int_range=(0, 500))),
    ("ghost_mode", "all", _desc("'all': every ghost at once on ~/markers; 'cycle': one ghost set at a time on "
                                "~/ghosts at ghost_rate (the paper's display)")),
    ("ghost_rate", 10.0, _desc("ghost sets per second in cycle mode", float_range=(0.1, 100.0))),
    ("calibration_output", "", _desc("self-calibration scenes: after each solve write the calibrated URDF here (a .urdf "
                                     "file or a directory) and calibration.yaml beside it; empty: not written")),
)


class BayesCadNode(Node):
    """Measurements in, solves on request, estimates with their uncertainty out."""

    def __init__(self, **kwargs):
        super().__init__("bayes_cad_node", **kwargs)
        for name, default, desc in PARAMETERS:
            self.declare_parameter(name, default, desc)
        path = self.get_parameter("scene_file").value
        try:
            self.scene = load_scene(find(path))
        except (SceneError, FileNotFoundError) as exc:
            raise NodeConfigError(f"parameter scene_file: {exc}") from None
        self._declare_solver_parameters(self.scene.solver)
        bad = self._refusal(self.get_parameters([name for name, _, _ in PARAMETERS] + self._solver_names))
        if bad:
            raise NodeConfigError(f"parameters: {bad}")
        self.add_on_set_parameters_callback(self._on_set_parameters)
        p = self._params()
        # the resumed contacts are read, and the recording's file name chosen, before anything is written
        resumed = self._read_resume(self.get_parameter("resume_from").value)
        record_to = self._recording_file(self.get_parameter("recording_path").value)
        # solves run in a separate, supervised process: ingestion at hundreds of Hz keeps the GIL here
        self.worker = SolveWorker(find(path))
        self.session = Session(self.scene, seed=p["seed"], buffer_len=p["joint_state_buffer"],
                               time_tolerance=p["time_tolerance"], pending_timeout=p["pending_timeout"],
                               uncertainty_samples=p["uncertainty_samples"], worker=self.worker,
                               max_joints=p["max_joints"], future_tolerance=p["future_tolerance"],
                               clock=lambda: self.get_clock().now().nanoseconds * 1e-9)
        self.session.solver_options = self._solver_options()
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._events = threading.RLock()          # a measurement event and its recording happen together
        self.recorder = None
        self.ingest = None
        try:
            self.recorder = self._open_recorder(record_to)
            self._setup(path)
            self._resume(self.get_parameter("resume_from").value, resumed)
        except BaseException:
            # interrupted or failed half-way (SIGINT during start-up, a bad resume bag):
            # still stop the solver process and finish the recording
            self.shutdown()
            raise

    def _setup(self, path):
        ingest = MutuallyExclusiveCallbackGroup()
        services = ReentrantCallbackGroup()
        timers = MutuallyExclusiveCallbackGroup()
        self._topic_js = self._topic("joint_states")
        self._topic_contacts = self._topic("contacts")
        # raw subscriptions: the CDR bytes are recorded as received (exact CDR, no Python re-serialisation);
        # the callbacks only take them (in batches) for the ingestion thread
        self.ingest = IngestQueue(self._ingest, self._overflow)
        js_qos = QoSProfile(depth=JOINT_STATE_DEPTH, history=HistoryPolicy.KEEP_LAST,
                            reliability=RELIABILITY[self.get_parameter("joint_states_reliability").value])
        for kind, qos in (("joint_states", js_qos), ("contacts", CONTACT_QOS)):
            box = []
            box.append(self.create_subscription(JointState, kind, self.ingest.callback(kind, box), qos,
                                                callback_group=ingest, raw=True))
        self._create_publishers()
        self.create_service(Trigger, "~/solve", self._srv_solve, callback_group=services)
        self.create_service(Trigger, "~/clear_measurements", self._srv_clear, callback_group=services)
        self.create_service(Trigger, "~/status", self._srv_status, callback_group=services)
        self.create_service(Trigger, "~/suggest_contacts", self._srv_suggest, callback_group=services)
        self._diag_timer = self.create_timer(self.get_parameter("diagnostics_period").value, self._on_timer,
                                             callback_group=timers)
        self._ghosts = None
        self._ghost_i = 0
        self._ghost_timer = self.create_timer(1.0 / float(self.get_parameter("ghost_rate").value),
                                              self._on_ghost_timer, callback_group=timers)
        self.get_logger().info(f"scene {self.scene.name!r} ({self.scene.problem.kind}) from {path}; "
                               f"recording to {self.recorder.path if self.recorder else 'nothing'}")

    def _create_publishers(self):
        self.pub_estimate = self.create_publisher(PoseWithCovarianceStamped, "~/estimate", LATCHED)
        self.pub_estimates = {f: self.create_publisher(PoseWithCovarianceStamped, f"~/estimate/{_topic_name(f)}", LATCHED)
                              for f in self.scene.problem.estimate}
        self.pub_samples = self.create_publisher(PoseArray, "~/uncertainty_samples", LATCHED)
        self.pub_ik = self.create_publisher(JointState, "~/ik_solution", LATCHED)
        self.pub_result = self.create_publisher(String, "~/result", LATCHED)
        self.pub_markers = self.create_publisher(MarkerArray, "~/markers", LATCHED)
        self.pub_accepted = self.create_publisher(JointState, "~/accepted_contacts", 100)
        self.pub_progress = self.create_publisher(DiagnosticArray, "~/progress", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.pub_ghosts = self.create_publisher(MarkerArray, "~/ghosts", 10)
        self.pub_suggested = self.create_publisher(PoseArray, "~/suggested_contacts", LATCHED)
        self.pub_suggested_markers = self.create_publisher(MarkerArray, "~/suggested_contacts/markers", LATCHED)
        # tf2's static broadcaster QoS: a late listener gets the estimated frames
        self.pub_tf = None if cv.TFMessage is None else self.create_publisher(cv.TFMessage, "/tf_static", LATCHED)
        if self.pub_tf is None:
            self.get_logger().info("tf2_msgs is not importable: estimated frames are not published on /tf_static")

    # ------------------------------------------------------------------ parameters
    def _declare_solver_parameters(self, opts):
        """``solver.<option>`` and ``solver.ga.<option>``, defaulting to the scene's solver block."""
        from dataclasses import fields
        self._solver_names = []
        for prefix, obj in (("solver.", opts), ("solver.ga.", opts.ga)):
            for f in fields(obj):
                if f.name in ("ga", "seed"):
                    continue
                v = getattr(obj, f.name)
                v = float(v) if f.type in (float, "float") else v
                self.declare_parameter(prefix + f.name, v, _desc(f"solver option {f.name} (see config/solver.yaml)"))
                self._solver_names.append(prefix + f.name)

    def _solver_options(self, changes=None):
        """Return SolverOptions from the solver.* parameters (``changes``: candidate values); ValueError if bad."""
        from ..core.solver import SolverOptions
        values = {name: self.get_parameter(name).value for name in self._solver_names + ["seed"]}
        values.update(changes or {})
        d = {name[len("solver."):]: v for name, v in values.items() if name.startswith("solver.")
             and not name.startswith("solver.ga.")}
        d["ga"] = {name[len("solver.ga."):]: v for name, v in values.items() if name.startswith("solver.ga.")}
        d["seed"] = int(values["seed"])
        return SolverOptions.from_dict(d, where="solver")

    def _params(self):
        return {n: self.get_parameter(n).value for n in ("seed", "joint_state_buffer", "time_tolerance",
                                                         "pending_timeout", "uncertainty_samples", "max_joints",
                                                         "future_tolerance")}

    def _refusal(self, params):
        """Why a set of parameter values is refused, beyond what the descriptors check (None: accepted)."""
        for prm in params:
            if prm.name == "ghost_mode" and prm.value not in GHOST_MODES:
                return f"ghost_mode must be one of {list(GHOST_MODES)}, got {prm.value!r}"
            if prm.name == "joint_states_reliability" and prm.value not in RELIABILITY:
                return f"joint_states_reliability must be one of {list(RELIABILITY)}, got {prm.value!r}"
        solver = {prm.name: prm.value for prm in params if prm.name.startswith("solver.")}
        if solver:
            try:
                self._solver_options(solver)
            except (TypeError, ValueError) as exc:
                return str(exc)
        return None

    def _on_set_parameters(self, params):
        bad = self._refusal(params)
        return SetParametersResult(successful=bad is None, reason=bad or "")

    def _apply_parameters(self, params):
        """Apply accepted changes (rclpy calls this once per successful set)."""
        s = self.session
        with s.lock:
            for prm in params:
                if prm.name in SESSION_PARAMETERS:
                    attr, kind = SESSION_PARAMETERS[prm.name]
                    setattr(s, attr, kind(prm.value))
                elif prm.name == "joint_state_buffer":
                    s.buffer.resize(int(prm.value))
                elif prm.name == "max_joints":
                    s.buffer.set_max_joints(int(prm.value))
            if any(prm.name.startswith("solver.") for prm in params):
                s.solver_options = self._solver_options()
        for prm in params:
            if prm.name == "diagnostics_period":
                _set_period(self._diag_timer, float(prm.value))
            elif prm.name == "ghost_rate":
                _set_period(self._ghost_timer, 1.0 / float(prm.value))

    # ------------------------------------------------------------------ recording
    def _recording_file(self, path):
        """Return the new session file of ``recording_path`` (None: no recording); NodeConfigError if it cannot be."""
        if not path:
            return None
        try:
            file = session_file(path)
        except RecordingPathError as exc:
            raise NodeConfigError(f"parameter recording_path: {exc}") from None
        if path.endswith(".mcap") and os.path.abspath(file) != os.path.abspath(expand_path(path)):
            self.get_logger().warning(f"recording_path {path} exists: this session records to {file} "
                                      f"(the earlier file is kept)")
        return file

    def _open_recorder(self, file):
        if file is None:
            return None
        try:
            rec = Recorder(file, on_error=self._recording_failed)
        except OSError as exc:
            raise NodeConfigError(f"parameter recording_path: {file}: cannot create the session file "
                                  f"({exc.strerror})") from None
        rec.session({"scene": self.scene.name, "scene_file": self.get_parameter("scene_file").value,
                     "node": self.get_fully_qualified_name(), "parameters": self._params(),
                     "resume_from": self.get_parameter("resume_from").value, "started": time.time()})
        return rec

    def _recording_failed(self, error):
        self.get_logger().error(f"{error}; the node keeps serving without recording")

    def _record(self, topic, datatype, msg):
        if self.recorder is not None:
            self.recorder.write(topic, datatype, cv.msg_to_dict(msg))

    def _read_resume(self, bag):
        """Read the contacts to resume before anything is recorded (the bag may be the recording's path)."""
        if not bag:
            return []
        try:
            return read_contacts(bag)
        except BagError as exc:
            raise NodeConfigError(f"parameter resume_from: {exc}") from None

    def _resume(self, bag, contacts):
        if not bag:
            return
        n = 0
        with self._events:
            for c in contacts:
                out = self.session.on_contact(c.face, c.joint_names, list(c.positions), c.stamp)
                if out.status == "accepted":
                    n += 1
                    self._accepted(out, log=False)
                else:
                    self.get_logger().warning(f"resume_from {bag}: contact at {c.stamp:.6f} not reloaded: {out.reason}")
        self.get_logger().info(f"resumed {n} of {len(contacts)} contacts from {bag}")

    # ------------------------------------------------------------------ inputs
    def _ingest(self, kind, data, t_ns):
        """Process one raw message (the ingestion thread): parse, record, hand to the session."""
        msg, why = cv.parse_joint_state(data)
        if msg is None:
            self._malformed(kind, why, data, t_ns)
            return
        if self.recorder is not None:
            self.recorder.write_raw(self._topic_js if kind == "joint_states" else self._topic_contacts,
                                    "sensor_msgs/msg/JointState", data, t_ns)
        names, pos, stamp = cv.joint_state_arrays(msg)
        with self._events:
            if kind == "joint_states":
                bad = self.session.on_joint_state(names, pos, stamp)
                if bad is not None:
                    self._rejected("joint_states", bad.reason, bad.category, stamp)
                for out in self.session.poll():
                    self._handle(out)
            else:
                self._handle(self.session.on_contact(msg.header.frame_id, names, pos, stamp))

    def _malformed(self, kind, why, data, t_ns):
        self.session.reject(kind, Rejected(Rejection.MALFORMED, why))
        if self.recorder is not None:
            self.recorder.rejected(self._topic(kind), why, Rejection.MALFORMED, None, t_ns, bytes=len(data),
                                   head=bytes(data[:64]).hex())
        self.get_logger().warning(f"{kind} message rejected: {why}", throttle_duration_sec=1.0)

    def _overflow(self, kind, n):
        for _ in range(n):
            self.session.reject(kind, Rejected(Rejection.OVERFLOW, "ingestion queue full"))
        self.get_logger().error(f"{n} {kind} messages dropped: the ingestion queue is full",
                                throttle_duration_sec=1.0)

    def _handle(self, out):
        if out is None or out.status == "pending":
            return
        if out.status == "accepted":
            self._accepted(out)
        else:
            self._rejected("contacts", out.reason, out.category, out.contact.stamp if out.contact else None)

    def _accepted(self, out, log=True):
        if self.recorder is not None and not self.recorder.accepted_contact(out.contact, out.index):
            # durable before it is acknowledged, unless the recording has stopped (said on /diagnostics)
            self.get_logger().error(f"contact {out.index} accepted but not recorded: "
                                    f"{self.recorder.error or self.recorder.state()['last_encode_error']}")
        try:
            self.pub_accepted.publish(cv.contact_to_joint_state(out.contact))
        except Exception:   # noqa: B902 - the context shut down while the queue drains: recorded is what counts
            if rclpy.ok():
                raise
        if log:
            src = " (joints from joint_states)" if out.contact.meta.get("from") == "joint_states" else ""
            self.get_logger().info(f"contact {out.index} accepted on face {out.contact.face!r} at "
                                   f"t={out.contact.stamp:.6f}{src}")

    def _rejected(self, topic, reason, category, stamp=None):
        if self.recorder is not None:
            self.recorder.rejected(self._topic(topic), reason, category, stamp)
        self.get_logger().warning(f"{topic} message rejected: {reason}", throttle_duration_sec=1.0)

    def _topic(self, name):
        return self.resolve_topic_name(name)

    # ------------------------------------------------------------------ services
    def _srv_solve(self, request, response):
        ok, msg = self.session.start_solve(on_progress=self._on_progress, on_done=self._on_done)
        if not ok:
            response.success, response.message = False, msg
            return response
        self.get_logger().info(msg)
        if self._timed_out("solve", response):
            return response
        if self.session.last_error:
            response.success, response.message = False, f"solve failed: {self.session.last_error}"
            return response
        response.success = True
        response.message = cv.dumps(self.session.last_result.as_dict())
        return response

    def _timed_out(self, what: str, response) -> bool:
        """Wait up to ``solve_timeout`` for the running job; past it, abort it (kill and respawn the worker).

        Returns True, with ``response`` filled in, when the job is still running after the abort.
        """
        timeout = float(self.get_parameter("solve_timeout").value)
        if self.session.wait(timeout):
            return False
        reason = f"solve_timeout={timeout:g} s exceeded"
        if self.session.abort(reason):
            return False
        response.success, response.message = False, f"{reason}; the {what} has not ended yet"
        return True

    def _srv_suggest(self, request, response):
        """Where to touch next: runs on the solver process like ~/solve (this callback group is reentrant)."""
        done = {}
        ok, msg = self.session.start_suggest(on_done=lambda doc, error: done.update(doc=doc, error=error))
        if not ok:
            response.success, response.message = False, msg
            return response
        self.get_logger().info(msg)
        if self._timed_out("suggestion", response):
            return response
        doc, error = done.get("doc"), done.get("error", self.session.last_error)
        if doc is None:
            response.success, response.message = False, f"suggest failed: {error}"
            return response
        self._publish_suggestions(doc)
        response.success, response.message = bool(doc.get("success")), cv.dumps(doc)
        return response

    def _publish_suggestions(self, doc):
        stamp = self.get_clock().now().to_msg()
        pa = cv.suggestions_to_pose_array(doc, self.scene.root, stamp)
        ma = cv.suggestion_markers(doc, self.scene.root, stamp)
        self.pub_suggested.publish(pa)
        self.pub_suggested_markers.publish(ma)
        self._record(self._topic("~/suggested_contacts"), "geometry_msgs/msg/PoseArray", pa)
        self.get_logger().info(f"suggested {len(pa.poses)} touches: {doc.get('stop', {}).get('message', '')}")

    def _srv_clear(self, request, response):
        with self._events:
            n = self.session.clear_measurements()
            recorded = self.recorder.cleared(n) if self.recorder is not None else True
        response.success, response.message = True, json.dumps({"cleared": n, "recorded": recorded})
        self.get_logger().info(f"cleared {n} measurements")
        return response

    def _srv_status(self, request, response):
        doc = self.session.status()
        doc["recording"] = self.recorder.state() if self.recorder is not None else None
        doc["ingest"] = self.ingest.state() if self.ingest is not None else None
        response.success, response.message = True, cv.dumps(doc)
        return response

    # ------------------------------------------------------------------ outputs
    def _on_progress(self, p):
        msg = cv.diagnostic_array([cv.progress_status(p)], self.get_clock().now().to_msg())
        self.pub_progress.publish(msg)
        self._record(self._topic("~/progress"), "diagnostic_msgs/msg/DiagnosticArray", msg)

    def _on_done(self, out, error):
        stamp = self.get_clock().now().to_msg()
        if out is None:
            st = cv.diagnostic_status("bayes_cad: solve", 2, f"failed: {error}", {"error": error})
            self.pub_progress.publish(cv.diagnostic_array([st], stamp))
            self.get_logger().error(f"solve failed: {error}")
            return
        res = out.result
        where = self.get_parameter("calibration_output").value
        if where and self.scene.problem.kind == "self_calibration":
            ok, text = write_calibration(self.scene, out, where)      # never raises
            (self.get_logger().info if ok else self.get_logger().error)(text)
        self._publish_estimates(out, stamp)
        if self.scene.problem.kind == "ik":
            js = cv.ik_solution_msg(res.names, res.x, stamp)
            self.pub_ik.publish(js)
            self._record(self._topic("~/ik_solution"), "sensor_msgs/msg/JointState", js)
        doc = cv.json_msg(_finite(out.as_dict()))
        self.pub_result.publish(doc)
        self._record(self._topic("~/result"), "std_msgs/msg/String", doc)
        try:
            self._publish_markers(out)
        except Exception as exc:      # a display problem must not lose the result
            self.get_logger().error(f"markers: {type(exc).__name__}: {exc}")
        st = cv.diagnostic_status("bayes_cad: solve", 0, "done", {
            "log_posterior": res.log_posterior, "log_posterior_se": res.log_posterior_se,
            "solve_seconds": f"{res.solve_seconds:.3f}", "contacts": len(out.contacts)})
        self.pub_progress.publish(cv.diagnostic_array([st], stamp))
        if self.recorder is not None:
            self.recorder.flush()
        self.get_logger().info(f"solve done in {res.solve_seconds:.2f} s: log posterior {res.log_posterior:.3f}")

    def _publish_estimates(self, out, stamp):
        root = self.scene.root
        tf = cv.estimates_to_tf(out.estimates, root, stamp) if self.pub_tf is not None and out.estimates else None
        if tf is not None:
            self.pub_tf.publish(tf)
            self._record("/tf_static", "tf2_msgs/msg/TFMessage", tf)
        for i, est in enumerate(out.estimates):
            m = cv.estimate_to_msg(est, root, stamp)
            if i == 0:
                self.pub_estimate.publish(m)
                self._record(self._topic("~/estimate"), "geometry_msgs/msg/PoseWithCovarianceStamped", m)
            self.pub_estimates[est["frame"]].publish(m)
        if out.frame_samples:
            first = next(iter(out.frame_samples.values()))[:self.session.uncertainty_samples]
            pa = cv.poses_to_pose_array(first, root, stamp)
            self.pub_samples.publish(pa)
            self._record(self._topic("~/uncertainty_samples"), "geometry_msgs/msg/PoseArray", pa)

    def _publish_markers(self, out):
        from .markers import MarkerBuilder
        b = MarkerBuilder(self.scene, self.scene.graph(out.contacts), out.result.x, out.result.samples, out.contacts,
                          n_ghosts=int(self.get_parameter("ghost_count").value))
        if not b.solid:
            return
        stamp = self.get_clock().now().to_msg()
        cycle = self.get_parameter("ghost_mode").value == "cycle"
        ma = b.all_markers(stamp) if not cycle else MarkerArray(
            markers=b.all_markers(stamp).markers[:len(b.solid)])
        self.pub_markers.publish(ma)
        self._record(self._topic("~/markers"), "visualization_msgs/msg/MarkerArray", ma)
        self._ghosts = b if cycle else None
        self._ghost_i = 0

    def _on_ghost_timer(self):
        b = self._ghosts
        if b is None:
            return
        ma = b.ghost_markers(self._ghost_i, self.get_clock().now().to_msg())
        self._ghost_i += 1
        if ma is not None:
            self.pub_ghosts.publish(ma)

    def _on_timer(self):
        with self._events:
            for out in self.session.poll():
                self._handle(out)
        if self.recorder is not None:
            self.recorder.flush()
        self.pub_diag.publish(cv.diagnostic_array(self._diagnostics(), self.get_clock().now().to_msg()))

    def _diagnostics(self):
        s = self.session.status()
        values = {"contacts_accepted": s["contacts_accepted"], "contacts_pending": s["contacts_pending"],
                  "contacts_rejected_total": s["contacts_rejected_total"], "joint_states": s["joint_states"],
                  "joint_names": s["joint_names"], "solving": s["solving"], "solves": s["solves"],
                  "worker_restarts": s["worker"]["restarts"] if s["worker"] else 0}
        values.update({f"rejected.{k}": v for k, v in s["contacts_rejected"].items()})
        values.update({f"joint_states_rejected.{k}": v for k, v in s["joint_states_rejected"].items()})
        level = 1 if s["contacts_rejected_total"] else 0
        out = [cv.diagnostic_status(f"{self.get_fully_qualified_name()}: measurements", level,
                                    f"{s['contacts_accepted']} contacts accepted, {s['contacts_rejected_total']} rejected",
                                    values)]
        if self.recorder is not None:
            r = self.recorder.state()
            out.append(cv.diagnostic_status(f"{self.get_fully_qualified_name()}: recording", 0 if r["ok"] else 2,
                                            f"recording to {r['path']}" if r["ok"] else r["error"],
                                            {k: v for k, v in r.items() if k != "error"}))
        return out

    def shutdown(self):
        """Stop a running solve, the ingestion, the solver process, and finish the recording."""
        self.session.cancel()
        self.session.wait(5.0)
        if self.ingest is not None:
            self.ingest.stop()
        self.worker.close()
        if self.recorder is not None:
            self.recorder.finish()


def _set_period(timer, seconds):
    """Apply a new timer period now (the next call comes one new period from now)."""
    timer.timer_period_ns = int(round(seconds * 1e9))
    timer.reset()


def _topic_name(frame):
    out = "".join(c if c.isalnum() or c == "_" else "_" for c in frame).strip("_")
    return out or "frame"


def _finite(doc):
    return json.loads(cv.dumps(doc))


def main(args=None):
    """Entry point of ``bayes_cad_node`` (rclpy demos' shape); exit status 2 for a bad configuration."""
    sys.setswitchinterval(0.001)       # keep the executor threads responsive to ingestion
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = BayesCadNode()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (NodeConfigError, ParameterException) as exc:
        print(f"bayes_cad_node: error: {exc}", file=sys.stderr)
        status = 2
    except RuntimeError as exc:
        if rclpy.ok():
            print(f"bayes_cad_node: error: {exc}", file=sys.stderr)
            status = 1
        # else: SIGINT/SIGTERM shut the context down during start-up (the services are discoverable before
        # the executor exists); rclpy's next call then fails: that is a clean stop
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
