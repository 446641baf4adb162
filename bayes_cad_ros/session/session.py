"""A calibration or IK session: validated measurements in, solves in a worker thread.

This is everything the ROS node does apart from talking ROS: it never imports rclpy, so
it is tested directly.  Bad input never raises: each input is accepted, deferred (a
contact waiting for the joint states that bracket its stamp) or rejected with a reason
and a category that is counted.
"""

import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.model import Model
from ..core.solver import Cancelled, Solver
from ..problems.contacts import Contact
from ..problems.estimates import frame_estimate, frame_poses_at
from .joint_buffer import JointBuffer


@dataclass
class Outcome:
    """What happened to one input."""

    status: str                     # accepted | pending | rejected
    reason: str = ""
    category: str = ""
    contact: Contact = None
    index: int = -1
    meta: dict = field(default_factory=dict)


class Session:
    """Measurements of one scene and the solves run on them."""

    def __init__(self, scene, seed=0, buffer_len=2000, time_tolerance=0.05, pending_timeout=1.0,
                 uncertainty_samples=50, worker=None):
        self.scene = scene
        self.worker = worker             # a SolveWorker (separate process), or None: a thread here
        self.solver_options = scene.solver  # SolverOptions of the next solve (the seed is self.seed)
        self.seed = int(seed)
        self.time_tolerance = float(time_tolerance)
        self.pending_timeout = float(pending_timeout)
        self.uncertainty_samples = int(uncertainty_samples)
        self.buffer = JointBuffer(buffer_len)
        self.lock = threading.RLock()
        self.contacts = []
        self.graph = scene.graph([])
        self.pending = []                # (Contact, wall time received)
        self.accepted = 0
        self.rejected = Counter()
        self.joint_states = 0
        self.joint_states_rejected = Counter()
        self.solves = 0
        self.solving = False
        self.progress = None
        self.last_result = None
        self.last_error = None
        self._stop = threading.Event()
        self._worker = None
        self._done = threading.Event()

    # ------------------------------------------------------------------ inputs
    @property
    def needs_contacts(self):
        """True for calibration scenes (measurements), False for IK tasks."""
        return self.scene.measurement is not None

    def on_joint_state(self, names, positions, stamp):
        """Buffer one joint-state message; returns None or the reason it was refused."""
        with self.lock:
            reason = self.buffer.add(list(names), list(positions), float(stamp))
            if reason:
                self.joint_states_rejected[_category(reason)] += 1
            else:
                self.joint_states += 1
            return reason

    def on_contact(self, face, names, positions, stamp, now=None):
        """Validate one contact message; returns an Outcome."""
        now = time.monotonic() if now is None else now
        with self.lock:
            if not self.needs_contacts:
                return self._reject("the scene has no touch-probe measurements (an IK task)", "no_measurements")
            names, positions = list(names), list(positions)
            if not isinstance(face, str) or face not in self.scene.measurement.faces:
                return self._reject(f"unknown face {face!r} in header.frame_id; the scene's faces are "
                                    f"{self.scene.measurement.faces}", "unknown_face")
            if not np.isfinite(stamp):
                return self._reject("non-finite stamp", "non_finite")
            if not names and not positions:
                c = Contact(face, [], np.zeros(0), float(stamp))
                self.pending.append((c, now))
                return self._resolve_pending(now, only=c) or Outcome("pending", "waiting for joint states", contact=c)
            if len(names) != len(positions):
                return self._reject(f"name has {len(names)} entries but position has {len(positions)}",
                                    "length_mismatch")
            c = Contact(face, names, np.asarray(positions, dtype=float), float(stamp))
            return self._accept_or_reject(c)

    def poll(self, now=None):
        """Resolve deferred contacts (call on every joint state and periodically)."""
        now = time.monotonic() if now is None else now
        with self.lock:
            return self._resolve_pending(now, all_outcomes=True)

    def _resolve_pending(self, now, only=None, all_outcomes=False):
        outcomes, keep = [], []
        want = self.scene.joint_names
        for c, t0 in self.pending:
            if only is not None and c is not only:
                keep.append((c, t0))
                continue
            latest = self.buffer.latest_stamp(want)
            if latest is not None and latest >= c.stamp:
                q, reason = self.buffer.at(want, c.stamp, self.time_tolerance)
                if reason:
                    outcomes.append(self._reject(reason, _category(reason)))
                else:
                    contact = Contact(c.face, list(want), q, c.stamp, {"from": "joint_states"})
                    outcomes.append(self._accept_or_reject(contact))
            elif now - t0 > self.pending_timeout:
                newest = "none" if latest is None else f"{latest:.6f}"
                outcomes.append(self._reject(f"no joint states bracket the stamp {c.stamp:.6f} within "
                                             f"{self.pending_timeout:g} s (newest joint state {newest})",
                                             "no_joint_state_bracket"))
            else:
                keep.append((c, t0))
        self.pending = keep
        if only is not None:
            return outcomes[0] if outcomes else None
        return outcomes

    def _accept_or_reject(self, c):
        names = self.scene.joint_names
        unknown = [n for n in c.joint_names if n not in names]
        if unknown:
            return self._reject(f"unknown joint names {unknown} (the arm's joints are {names})", "unknown_joint")
        if len(set(c.joint_names)) != len(c.joint_names):
            return self._reject("duplicate joint names", "length_mismatch")
        missing = [n for n in names if n not in c.joint_names]
        if missing:
            return self._reject(f"missing joints {missing}", "missing_joint")
        q = c.reading(names)
        if not np.all(np.isfinite(q)):
            return self._reject("non-finite joint positions (NaN or inf)", "non_finite")
        c = Contact(c.face, list(names), q, c.stamp, c.meta)
        for old in self.contacts:
            if old.face == c.face and old.stamp == c.stamp and np.allclose(old.positions, c.positions, atol=1e-12, rtol=0):
                return self._reject(f"duplicate of accepted contact on {c.face!r} at {c.stamp:.6f}", "duplicate")
        reason = self.scene.contact_problem(c)
        if reason:
            return self._reject(reason, "bad_contact")
        index = len(self.contacts)
        self.scene.add_contact(self.graph, c, index)     # the cycle exists from now on
        self.contacts.append(c)
        self.accepted += 1
        return Outcome("accepted", contact=c, index=index)

    def _reject(self, reason, category):
        self.rejected[category] += 1
        return Outcome("rejected", reason, category)

    def restore(self, contacts):
        """Reload accepted contacts (resume from a recording); returns how many were accepted."""
        n = 0
        for c in contacts:
            out = self.on_contact(c.face, c.joint_names, list(c.positions), c.stamp)
            n += out.status == "accepted"
        return n

    def clear_measurements(self):
        """Drop the accumulated contacts (a running solve keeps its own snapshot)."""
        with self.lock:
            n = len(self.contacts)
            self.contacts = []
            self.pending = []
            self.graph = self.scene.graph([])
            return n

    # ------------------------------------------------------------------ solving
    def can_solve(self):
        """(ok, message): why a solve cannot start now."""
        with self.lock:
            if self.solving:
                return False, "busy: a solve is already running"
            if self.needs_contacts:
                if not self.contacts:
                    return False, "no measurements: publish contacts first"
                dx = self.graph.complexity()["optimization_dim"]
                if len(self.contacts) < dx:
                    return False, (f"too few measurements: {len(self.contacts)} contacts for {dx} unknowns "
                                   f"(need at least {dx})")
            return True, ""

    def start_solve(self, on_progress=None, on_done=None):
        """Start a solve in a worker thread on a snapshot of the contacts; (ok, message)."""
        with self.lock:
            ok, msg = self.can_solve()
            if not ok:
                return False, msg
            self.solving = True
            self.progress = None
            self._stop.clear()
            self._done.clear()
            contacts = list(self.contacts)
        self._worker = threading.Thread(target=self._run, args=(contacts, on_progress, on_done), daemon=True,
                                        name="bayes_cad_solve")
        self._worker.start()
        return True, f"solving with {len(contacts)} contacts"

    def wait(self, timeout=None):
        """Block until the running solve ends; True if it did."""
        return self._done.wait(timeout)

    def options(self):
        """Return the options of the next solve: ``solver_options`` with this session's seed."""
        return replace(self.solver_options, seed=self.seed)

    def cancel(self):
        """Ask the running solve to stop at its next step."""
        self._stop.set()
        if self.worker is not None:
            self.worker.cancel()

    def _run(self, contacts, on_progress, on_done):
        result, error = None, None
        if self.worker is not None:
            def progress(p):
                self.progress = p
                if on_progress is not None:
                    on_progress(p)
            result, error = self.worker.solve(contacts, self.options(), self.uncertainty_samples, progress)
            self._finish(result, error, on_done)
            return
        try:
            graph = self.scene.graph(contacts)
            opts = self.options()
            solver = Solver(graph, opts, problem=self.scene.name)

            def progress(p):
                self.progress = p
                if on_progress is not None:
                    on_progress(p)

            t = time.perf_counter()
            res = solver.run(progress, self._stop.is_set)
            res.solve_seconds = time.perf_counter() - t
            result = SolveOutput(self, graph, res, contacts)
        except Cancelled:
            error = "cancelled"
        except Exception as exc:   # a failed solve must not take the node down
            error = f"{type(exc).__name__}: {exc}"
        self._finish(result, error, on_done)

    def _finish(self, result, error, on_done):
        with self.lock:
            self.solving = False
            self.solves += 1
            self.last_result = result if result is not None else self.last_result
            self.last_error = error
        self._done.set()
        if on_done is not None:
            on_done(result, error)

    # ------------------------------------------------------------------ reports
    def status(self):
        """Return the counts and solve state (the ~/status JSON)."""
        with self.lock:
            c = self.graph.complexity()
            p = self.progress
            return {
                "scene": self.scene.name, "kind": self.scene.problem["kind"],
                "contacts_accepted": len(self.contacts), "contacts_accepted_total": self.accepted,
                "contacts_pending": len(self.pending),
                "contacts_rejected": dict(self.rejected), "contacts_rejected_total": sum(self.rejected.values()),
                "joint_states": self.joint_states, "joint_states_rejected": dict(self.joint_states_rejected),
                "solving": self.solving, "solves": self.solves, "last_error": self.last_error,
                "progress": p.as_dict() if p is not None else None, "complexity": c, "seed": self.seed,
            }


class SolveOutput:
    """A finished solve and what the node publishes from it."""

    def __init__(self, session, graph, result, contacts):
        self.result = result
        self.contacts = contacts
        scene = session.scene
        self.doc = result.as_dict()
        self.estimates = []
        self.samples = {}
        frames = scene.problem["estimate"]
        if frames:
            model = Model(graph, extra_frames=frames)
            k = max(0, min(session.uncertainty_samples, len(result.samples)))
            for f in frames:
                est = frame_estimate(model, f, result.x, result.samples)
                self.estimates.append(est)
                self.samples[f] = frame_poses_at(model, f, result.samples[:k]) if k else np.zeros((0, 4, 4))
            self.doc["frames"] = self.estimates
        if scene.problem["kind"] == "ik":
            from ..problems.ik import precision_report
            result["precision"], result["extra"] = precision_report(scene, graph, result)
            self.doc["precision"], self.doc["extra"] = result["precision"], result["extra"]
        self.doc["contacts"] = len(contacts)


def _category(reason):
    r = reason.lower()
    for key, cat in (("older than", "outside_buffer"), ("non-finite", "non_finite"), ("within", "no_joint_state_bracket"),
                     ("no joint state", "no_joint_state_bracket"), ("entries", "length_mismatch"),
                     ("duplicate", "duplicate")):
        if key in r:
            return cat
    return "other"
