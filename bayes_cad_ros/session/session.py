"""A calibration or IK session: validated measurements in, solves in a worker.

This is everything the ROS node does apart from talking ROS: it never imports rclpy, so
it is tested directly.  Bad input never raises: each input is accepted, deferred (a
contact waiting for the joint states that bracket its stamp) or rejected with a reason
and a :class:`~bayes_cad_ros.problems.contacts.Rejection` category that is counted.  The
checks are the scene's :class:`~bayes_cad_ros.problems.contacts.ContactValidator`, the same
the command line applies to a contact file.
"""

import math
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from ..api import SceneResult, solve_scene, suggest_scene
from ..core.genetic import Progress
from ..core.graph import KinematicGraph
from ..core.solver import Cancelled, SolverOptions
from ..problems.contacts import Contact, Rejected, Rejection
from ..scene.scene import Scene
from .joint_buffer import JointBuffer

ProgressCallback = Callable[[Progress], None]
DoneCallback = Callable[[SceneResult | None, str | None], None]
SuggestCallback = Callable[[dict[str, Any] | None, str | None], None]


def same_contacts(a: Sequence[Contact], b: Sequence[Contact]) -> bool:
    """Tell whether two contact lists hold the same contacts (artefact, stamp, readings) in the same order."""
    return len(a) == len(b) and all(x.face == y.face and x.stamp == y.stamp and np.array_equal(x.positions, y.positions)
                                    for x, y in zip(a, b))


def stop_status(doc: dict[str, Any] | None, contacts: int) -> dict[str, Any] | None:
    """Return the stop-rule state ``~/status`` shows: per target quantity std, target, reached, floor and cause.

    ``current`` is False once contacts were added or cleared after the suggestion.
    """
    if doc is None:
        return None
    if not doc.get("success"):
        return {"success": False, "message": doc.get("message"), "contacts": doc.get("contacts"),
                "current": doc.get("contacts") == contacts}
    keys = ("name", "unit", "std", "target_std", "reached", "reachable", "floor", "floor_cause", "touches_to_target",
            "message")
    return {"success": True, "stop": doc["stop"]["stop"], "message": doc["stop"]["message"],
            "quantities": [{k: e.get(k) for k in keys} for e in doc["stop"]["quantities"]],
            "suggestions": len(doc.get("suggestions", [])), "contacts": doc.get("contacts"),
            "current": doc.get("contacts") == contacts}


class Worker(Protocol):
    """What runs a solve elsewhere (:class:`~bayes_cad_ros.session.worker.SolveWorker`: a process)."""

    def solve(self, contacts: Sequence[Contact], options: SolverOptions,
              on_progress: ProgressCallback | None = None) -> tuple[SceneResult | None, str | None]:
        """Run one solve of the session's scene.

        Parameters
        ----------
        contacts : sequence of Contact
            Accepted, normalised.
        options : SolverOptions
        on_progress : callable, optional

        Returns
        -------
        result : SceneResult or None
        error : str or None
        """

    def suggest(self, contacts: Sequence[Contact], options: SolverOptions, posterior: SceneResult | None = None,
                n: int | None = None, on_progress: ProgressCallback | None = None
                ) -> tuple[tuple[dict[str, Any], SceneResult | None] | None, str | None]:
        """Run :func:`~bayes_cad_ros.api.suggest_scene`: (JSON document, the solve it made or None), error."""

    def cancel(self) -> None:
        """Ask the running solve to stop."""

    def kill(self, reason: str) -> None:
        """End the running solve at once (its ``solve`` call answers ``reason``) and make a new worker."""

    def state(self) -> dict[str, Any]:
        """Return what ``~/status`` shows of the worker (process id, restarts, last death)."""


@dataclass
class Outcome:
    """What happened to one input: ``status`` is ``accepted``, ``pending`` or ``rejected``."""

    status: str
    reason: str = ""
    category: Rejection | None = None
    contact: Contact | None = None
    index: int = -1


class Session:
    """Measurements of one scene and the solves run on them.

    Parameters
    ----------
    scene : Scene
    seed : int
        Seed of every solve (``solver_options`` carries the rest).
    buffer_len : int
        Joint-state samples kept per joint.
    max_joints : int
        Joint names kept in the buffer (the least recently updated is forgotten first).
    future_tolerance : float
        Seconds: a joint state stamped further than this ahead of ``clock()`` is refused
        (``future_stamp``), so one bad stamp cannot stay in the buffer as its newest sample.
    clock : callable, optional
        Current time (s) on the stamps' clock (the node's ROS clock); default ``time.time``.
        A clock reading 0 (simulated time not yet received) disables the check.
    time_tolerance : float
        Seconds: a contact without readings needs joint states within this of its stamp.
    pending_timeout : float
        Seconds (wall) such a contact waits for the joint states after its stamp.
    uncertainty_samples : int
        Posterior poses published per estimated frame.
    worker : Worker, optional
        Where solves run (a separate process); None: a thread of this process.
    """

    def __init__(self, scene: Scene, seed: int = 0, buffer_len: int = 2000, time_tolerance: float = 0.05,
                 pending_timeout: float = 1.0, uncertainty_samples: int = 50, worker: Worker | None = None,
                 max_joints: int = 256, future_tolerance: float = 5.0,
                 clock: Callable[[], float] | None = None) -> None:
        self.scene = scene
        self.validator = scene.validator
        self.worker = worker
        self.solver_options = scene.solver  # SolverOptions of the next solve (the seed is self.seed)
        self.seed = int(seed)
        self.time_tolerance = float(time_tolerance)
        self.pending_timeout = float(pending_timeout)
        self.uncertainty_samples = int(uncertainty_samples)
        self.buffer = JointBuffer(buffer_len, max_joints)
        self.future_tolerance = float(future_tolerance)
        self.clock = clock or time.time
        self.lock = threading.RLock()
        self.contacts: list[Contact] = []
        self.builder = scene.builder()
        self.pending: list[tuple[Contact, float]] = []      # (contact, wall time received)
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.joint_states = 0
        self.joint_states_rejected: Counter[str] = Counter()
        self.solves = 0
        self.solving = False
        self.progress: Progress | None = None
        self.last_result: SceneResult | None = None
        self.last_error: str | None = None
        self.last_suggestion: dict[str, Any] | None = None     # the last ~/suggest_contacts document
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._done = threading.Event()

    @property
    def graph(self) -> KinematicGraph:
        """The kinematic graph of the accepted contacts (grows as they arrive)."""
        return self.builder.graph

    # ------------------------------------------------------------------ inputs
    @property
    def needs_contacts(self) -> bool:
        """True for calibration scenes (measurements), False for IK tasks."""
        return self.validator.takes_contacts

    def on_joint_state(self, names: Sequence[str], positions: Sequence[float], stamp: float) -> Rejected | None:
        """Buffer one joint-state message.

        Parameters
        ----------
        names : sequence of str
        positions : sequence of float, shape (len(names),)
        stamp : float
            Seconds.

        Returns
        -------
        Rejected or None
            Why it was refused (counted by category), or None.
        """
        with self.lock:
            bad = self._future(float(stamp)) or self.buffer.add(names, positions, float(stamp))
            if bad is not None:
                self.joint_states_rejected[bad.category] += 1
            else:
                self.joint_states += 1
            return bad

    def _future(self, stamp: float) -> Rejected | None:
        now = self.clock()
        if now > 0 and math.isfinite(stamp) and stamp > now + self.future_tolerance:
            return Rejected(Rejection.FUTURE_STAMP, f"stamp {stamp:.6f} is {stamp - now:.6g} s ahead of the node's "
                                                    f"clock (future_tolerance {self.future_tolerance:g} s)")
        return None

    def reject(self, topic: str, bad: Rejected) -> None:
        """Count an input refused before it reached the session (e.g. ``malformed`` bytes).

        Parameters
        ----------
        topic : str
            ``joint_states`` or ``contacts``: which counts it joins.
        bad : Rejected
        """
        with self.lock:
            counts = self.joint_states_rejected if topic == "joint_states" else self.rejected
            counts[bad.category] += 1

    def on_contact(self, face: object, names: Sequence[str], positions: Sequence[float], stamp: float,
                   now: float | None = None) -> Outcome:
        """Validate one contact message.

        Parameters
        ----------
        face : object
            ``header.frame_id`` (the touched artefact).
        names, positions : sequence
            The readings; both empty: take them from the joint states at ``stamp``.
        stamp : float
            Seconds.
        now : float, optional
            Wall time (``time.monotonic()``), for the pending timeout.

        Returns
        -------
        Outcome
        """
        now = time.monotonic() if now is None else now
        with self.lock:
            bad = self.validator.header(face, float(stamp))
            if bad is not None:
                return self._reject(bad)
            assert isinstance(face, str)
            if not len(names) and not len(positions):
                c = Contact(face, [], np.zeros(0), float(stamp))
                self.pending.append((c, now))
                done = self._resolve_pending(now, only=c)
                return done[0] if done else Outcome("pending", "waiting for joint states", contact=c)
            return self._accept_or_reject(Contact(face, list(names), np.asarray(positions, dtype=float), float(stamp)))

    def poll(self, now: float | None = None) -> list[Outcome]:
        """Resolve deferred contacts (call on every joint state and periodically)."""
        now = time.monotonic() if now is None else now
        with self.lock:
            return self._resolve_pending(now)

    def _resolve_one(self, c: Contact, t0: float, now: float) -> Outcome | None:
        """Outcome of one pending contact now, or None while it keeps waiting."""
        want = self.validator.joint_names
        latest = self.buffer.latest_stamp(want)
        if latest is not None and latest >= c.stamp:
            q, bad = self.buffer.at(want, c.stamp, self.time_tolerance)
            if bad is not None or q is None:
                return self._reject(bad or Rejected(Rejection.NO_JOINT_STATE_BRACKET, "no joint states"))
            return self._accept_or_reject(Contact(c.face, list(want), q, c.stamp, {"from": "joint_states"}))
        if now - t0 > self.pending_timeout:
            newest = "none" if latest is None else f"{latest:.6f}"
            return self._reject(Rejected(Rejection.NO_JOINT_STATE_BRACKET,
                                         f"no joint states bracket the stamp {c.stamp:.6f} within "
                                         f"{self.pending_timeout:g} s (newest joint state {newest})"))
        return None

    def _resolve_pending(self, now: float, only: Contact | None = None) -> list[Outcome]:
        """Outcomes of the pending contacts (or of ``only``) that can be decided now."""
        outcomes, keep = [], []
        for c, t0 in self.pending:
            out = self._resolve_one(c, t0, now) if only is None or c is only else None
            if out is None:
                keep.append((c, t0))
            else:
                outcomes.append(out)
        self.pending = keep
        return outcomes

    def _accept_or_reject(self, c: Contact) -> Outcome:
        out = self.validator.readings(c)
        if isinstance(out, Rejected):
            return self._reject(out)
        dup = self.validator.novel(out, self.contacts)
        if dup is not None:
            return self._reject(dup)
        index = self.builder.add_contact(out)     # the cycle exists from now on
        self.contacts.append(out)
        self.accepted += 1
        return Outcome("accepted", contact=out, index=index)

    def _reject(self, bad: Rejected) -> Outcome:
        self.rejected[bad.category] += 1
        return Outcome("rejected", bad.reason, bad.category)

    def clear_measurements(self) -> int:
        """Drop the accumulated contacts (a running solve keeps its own snapshot); returns how many."""
        with self.lock:
            n = len(self.contacts)
            self.contacts = []
            self.pending = []
            self.builder = self.scene.builder()
            return n

    # ------------------------------------------------------------------ solving
    def can_solve(self) -> tuple[bool, str]:
        """Return (ok, message): why a solve cannot start now."""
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

    def start_solve(self, on_progress: ProgressCallback | None = None,
                    on_done: DoneCallback | None = None) -> tuple[bool, str]:
        """Start a solve on a snapshot of the accepted contacts, in the worker (or a thread).

        Parameters
        ----------
        on_progress : callable, optional
            Called with each :class:`~bayes_cad_ros.core.genetic.Progress`.
        on_done : callable, optional
            Called with ``(SceneResult or None, error or None)`` when the solve ends.

        Returns
        -------
        ok : bool
        message : str
            Why not (busy, no or too few measurements), or what started.
        """
        with self.lock:
            ok, msg = self.can_solve()
            if not ok:
                return False, msg
            self.solving = True
            self.progress = None
            self._stop.clear()
            self._done.clear()
            contacts = list(self.contacts)
        self._thread = threading.Thread(target=self._run, args=(contacts, on_progress, on_done), daemon=True,
                                        name="bayes_cad_solve")
        self._thread.start()
        return True, f"solving with {len(contacts)} contacts"

    def start_suggest(self, n: int | None = None, on_done: SuggestCallback | None = None) -> tuple[bool, str]:
        """Start a suggestion (where to touch next) on a snapshot of the accepted contacts, in the worker.

        The last solve is reused when it was made on exactly these contacts; otherwise
        the suggestion solves first (and that solve becomes ``last_result``).

        Parameters
        ----------
        n : int, optional
            Suggestions returned (default: the scene's ``suggest.n``).
        on_done : callable, optional
            Called with ``(document or None, error or None)`` when it ends.

        Returns
        -------
        ok : bool
        message : str
        """
        with self.lock:
            ok, msg = self.can_solve()
            if not ok:
                return False, msg
            if self.scene.measurements is None:
                return False, "this scene takes no contacts: there is nothing to touch"
            self.solving = True
            self.progress = None
            self._stop.clear()
            self._done.clear()
            contacts = list(self.contacts)
            last = self.last_result
            posterior = last if last is not None and same_contacts(last.contacts, contacts) else None
        self._thread = threading.Thread(target=self._run_suggest, args=(contacts, posterior, n, on_done), daemon=True,
                                        name="bayes_cad_suggest")
        self._thread.start()
        return True, (f"suggesting from {len(contacts)} contacts "
                      f"({'the last solve' if posterior is not None else 'a new solve'})")

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the running solve ends; True if it did (at once when none runs)."""
        with self.lock:
            if not self.solving:
                return True
        return self._done.wait(timeout)

    def options(self) -> SolverOptions:
        """Return the options of the next solve: ``solver_options`` with this session's seed."""
        return replace(self.solver_options, seed=self.seed)

    def cancel(self) -> None:
        """Ask the running solve to stop at its next step."""
        self._stop.set()
        if self.worker is not None:
            self.worker.cancel()

    def abort(self, reason: str, wait: float = 10.0) -> bool:
        """End the running solve now: the worker process is killed and replaced (a thread solve is cancelled).

        Parameters
        ----------
        reason : str
            What the ended solve answers (e.g. ``solve_timeout=600 s exceeded``).
        wait : float
            Seconds to wait for the solve to be answered.

        Returns
        -------
        bool
            True when no solve is running any more.
        """
        self._stop.set()
        if self.worker is not None:
            self.worker.kill(reason)
        return self.wait(wait)

    def _run(self, contacts: list[Contact], on_progress: ProgressCallback | None, on_done: DoneCallback | None) -> None:
        def progress(p: Progress) -> None:
            self.progress = p
            if on_progress is not None:
                on_progress(p)

        result, error = None, None
        try:
            if self.worker is not None:
                result, error = self.worker.solve(contacts, self.options(), progress)
            else:
                result = solve_scene(self.scene, contacts, self.options(), progress, self._stop.is_set)
        except Cancelled:
            error = "cancelled"
        except Exception as exc:   # a failed solve (or a broken worker) must not take the node down
            error = f"{type(exc).__name__}: {exc}"
        finally:
            # whatever happened, the session is not "solving" any more
            self._finish(result, error, on_done)

    def _run_suggest(self, contacts: list[Contact], posterior: SceneResult | None, n: int | None,
                     on_done: SuggestCallback | None) -> None:
        def progress(p: Progress) -> None:
            self.progress = p

        out, error = None, None
        try:
            if self.worker is not None:
                out, error = self.worker.suggest(contacts, self.options(), posterior, n, progress)
            else:
                res = suggest_scene(self.scene, contacts, self.options(), n=n, posterior=posterior, progress=progress,
                                    should_stop=self._stop.is_set)
                out = (res.as_dict(), res.solve if posterior is None else None)
        except Cancelled:
            error = "cancelled"
        except Exception as exc:   # a failed suggestion must not take the node down
            error = f"{type(exc).__name__}: {exc}"
        finally:
            with self.lock:
                if out is not None:
                    self.last_suggestion = out[0]
                    if out[1] is not None:
                        self.solves += 1
                        self.last_result = out[1]
            if on_done is not None:     # before the session is idle again: a waiter then sees the document
                try:
                    on_done(out[0] if out is not None else None, error)
                except Exception:   # noqa: B902 - publishing failed; the document stays in last_suggestion
                    traceback.print_exc()
            self._finish(None, error, None, count=False)

    def _finish(self, result: SceneResult | None, error: str | None, on_done: DoneCallback | None,
                count: bool = True) -> None:
        with self.lock:
            self.solving = False
            self.solves += int(count)
            self.last_result = result if result is not None else self.last_result
            self.last_error = error
        self._done.set()
        if on_done is not None:
            try:
                on_done(result, error)
            except Exception:   # noqa: B902 - publishing failed; the result stays in last_result
                traceback.print_exc()

    # ------------------------------------------------------------------ reports
    def status(self) -> dict[str, Any]:
        """Return the counts and solve state (the ~/status JSON)."""
        with self.lock:
            p = self.progress
            return {
                "scene": self.scene.name, "kind": self.scene.problem.kind,
                "contacts_accepted": len(self.contacts), "contacts_accepted_total": self.accepted,
                "contacts_pending": len(self.pending),
                "contacts_rejected": dict(self.rejected), "contacts_rejected_total": sum(self.rejected.values()),
                "joint_states": self.joint_states, "joint_states_rejected": dict(self.joint_states_rejected),
                "joint_names": self.buffer.n_joints, "joint_names_evicted": self.buffer.evicted,
                "solving": self.solving, "solves": self.solves, "last_error": self.last_error,
                "progress": p.as_dict() if p is not None else None, "complexity": self.graph.complexity(),
                "seed": self.seed, "worker": self.worker.state() if self.worker is not None else None,
                "suggest": stop_status(self.last_suggestion, len(self.contacts)),
            }
