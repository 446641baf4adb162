"""The session recorder: one MCAP file per node session, durable under kill -9, never destructive.

Durability: every accepted contact (and every ``~/clear_measurements``) is written and
the chunk in progress is closed, flushed and fsynced *before* the acceptance is logged
or acknowledged, so a contact whose acceptance was logged survives a ``kill -9`` (the
documented interval is 0: the flush is part of accepting).  Everything else (joint
states, rejections, outputs) is flushed at least every ``flush_period`` seconds and at
each output, so at most that much of it is lost.  SIGINT/SIGTERM finish the file
(summary and footer).  A file cut off by a crash has no summary; ``bayes-cad recover``
rewrites its complete chunks into a valid file.

Never destructive: a session file is created exclusively (an existing file is never
truncated: :func:`session_file` picks the next free name), and a write that fails (a
full disk, an I/O error) stops the recording instead of the node: the file is cut back
to the end of its last complete chunk, so everything flushed before (every acknowledged
contact) stays recoverable, and :attr:`Recorder.error` says what happened.
"""

import json
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from ..errors import BayesCadError
from ..problems.contacts import Contact
from .bag import ACCEPTED_TOPIC, CLEARED_TOPIC, STRING, BagWriter, JOINT_STATE, cleared_doc, joint_state_dict

REJECTED_TOPIC = "/bayes_cad/rejected"
SESSION_TOPIC = "/bayes_cad/session"
DEFAULT_RECORDING_PATH = "$ROS_HOME/bayes_cad"


class RecordingPathError(BayesCadError, ValueError):
    """A recording path that cannot hold a session file, with the reason."""


def ros_home() -> str:
    """Return ``$ROS_HOME``, or ``~/.ros`` as ROS 2 defines it when unset."""
    return os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")


def expand_path(path: str) -> str:
    """Expand ``$ROS_HOME`` (``~/.ros`` when unset), other variables and ``~`` in a path."""
    home = ros_home()
    for token in ("${ROS_HOME}", "$ROS_HOME"):
        path = path.replace(token, home)
    return os.path.expanduser(os.path.expandvars(path))


def session_file(path: str, prefix: str = "bayes_cad") -> str:
    """Return a file name for a new session under ``path`` that does not exist yet.

    Parameters
    ----------
    path : str
        A directory (created if missing; one ``<prefix>_YYYYmmdd_HHMMSS_<pid>.mcap`` per
        session) or a ``.mcap`` file name; ``$ROS_HOME`` and ``~`` are expanded.  An
        existing file is kept: the session goes to ``<name>.1.mcap`` (``.2``, ...).

    Returns
    -------
    str

    Raises
    ------
    RecordingPathError
        A directory named ``*.mcap``, a path under a file, or a directory that cannot be
        created, said in one sentence.
    """
    path = expand_path(path)
    if path.endswith(".mcap"):
        if os.path.isdir(path):
            raise RecordingPathError(f"{path}: is a directory; name a .mcap file, or a directory without the "
                                     f".mcap suffix for one file per session")
        directory, base = os.path.dirname(os.path.abspath(path)), path[:-len(".mcap")]
    else:
        directory, base = path, os.path.join(path, f"{prefix}_{time.strftime('%Y%m%d_%H%M%S')}_{os.getpid()}")
    _make_directory(directory)
    return _free_name(base)


def _make_directory(directory: str) -> None:
    parent = directory
    while parent and not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if parent and not os.path.isdir(parent):
        raise RecordingPathError(f"{directory}: {parent} is a file, not a directory")
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise RecordingPathError(f"{directory}: cannot create the directory ({exc.strerror})") from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise RecordingPathError(f"{directory}: not writable")


def _free_name(base: str) -> str:
    for k in range(10000):
        name = f"{base}.mcap" if k == 0 else f"{base}.{k}.mcap"
        if not os.path.lexists(name):
            return name
    raise RecordingPathError(f"{base}.mcap: 10000 session files of this name exist already")


class Recorder:
    """Thread-safe MCAP session writer (plain-data messages, exact CDR) that never kills its caller.

    Parameters
    ----------
    path : str
        The file to create; it must not exist (:func:`session_file` finds a free name;
        if another process takes it first, the next free name is used).
    flush_period : float
        Seconds between flushes of non-durable messages.
    chunk_size : int
        Bytes per MCAP chunk.
    on_error : callable, optional
        Called once with the error text when the recording stops.
    """

    def __init__(self, path: str, flush_period: float = 0.5, chunk_size: int = 64 * 1024,
                 on_error: Callable[[str], None] | None = None) -> None:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        base = path[:-len(".mcap")] if path.endswith(".mcap") else path
        for _ in range(100):
            try:
                self._w = BagWriter(path, chunk_size=chunk_size)
                break
            except FileExistsError:
                path = _free_name(base)         # never truncate: someone else's (or an earlier) file
        self.path = path
        self._lock = threading.Lock()
        self.flush_period = float(flush_period)
        self._last_flush = time.monotonic()
        self._good = 0                     # bytes of the file that hold complete chunks
        self.counts: dict[str, int] = {}
        self.error: str | None = None      # why the recording stopped (None: recording)
        self.lost = 0                      # messages refused since then (the one that failed included; the
        #                                    rest of its unflushed chunk, at most flush_period of it, is lost too)
        self.encode_errors = 0             # messages that could not be encoded (skipped, recording goes on)
        self._last_encode_error: str | None = None
        self._on_error = on_error

    def write(self, topic: str, datatype: str, msg: dict[str, Any], t_ns: int | None = None,
              durable: bool = False) -> bool:
        """Record one message (plain data); ``durable`` flushes and fsyncs the chunk at once.

        Returns
        -------
        bool
            True when written (and, if ``durable``, on the disk).
        """
        return self._put(self._w.write, topic, datatype, msg, t_ns, durable)

    def write_raw(self, topic: str, datatype: str, data: bytes, t_ns: int | None = None) -> bool:
        """Record a raw (CDR bytes) message as received; True when written."""
        return self._put(self._w.write_raw, topic, datatype, data, t_ns, False)

    def _put(self, write: Callable[..., None], topic: str, datatype: str, payload: Any, t_ns: int | None,
             durable: bool) -> bool:
        t_ns = time.time_ns() if t_ns is None else int(t_ns)
        with self._lock:
            if self._w.closed:
                self.lost += self.error is not None
                return False
            try:
                write(topic, datatype, payload, t_ns)
            except OSError as exc:
                self._fail(exc)
                self.lost += 1
                return False
            except Exception as exc:   # noqa: B902 - encoding failed before any byte was written (struct.error,
                # ValueError, KeyError of an unknown type ...): skip this message, keep recording
                self.encode_errors += 1
                self._last_encode_error = f"{topic}: {type(exc).__name__}: {exc}"
                return False
            self.counts[topic] = self.counts.get(topic, 0) + 1
            now = time.monotonic()
            if durable or now - self._last_flush > self.flush_period:
                self._last_flush = now
                if not self._flush_locked(fsync=durable):
                    self.lost += 1
                    return False
            return True

    def accepted_contact(self, contact: Contact, index: int, t_ns: int | None = None) -> bool:
        """Record an accepted contact with the readings used; durable before returning (True if it is)."""
        return self.write(ACCEPTED_TOPIC, JOINT_STATE, joint_state_dict(contact), t_ns, durable=True)

    def cleared(self, n: int, t_ns: int | None = None) -> bool:
        """Record a ``~/clear_measurements`` that dropped ``n`` contacts; durable before returning."""
        return self.write(CLEARED_TOPIC, STRING, cleared_doc(n), t_ns, durable=True)

    def rejected(self, topic: str, reason: str, category: str, stamp: float | None = None,
                 t_ns: int | None = None, **extra: Any) -> bool:
        """Record a rejected input with its reason (and ``extra`` JSON fields, e.g. a malformed payload's size)."""
        doc = {"topic": topic, "reason": reason, "category": str(category), "stamp": stamp, **extra}
        return self.write(REJECTED_TOPIC, STRING, {"data": json.dumps(doc, allow_nan=False, default=str)}, t_ns)

    def session(self, info: dict[str, Any], t_ns: int | None = None) -> bool:
        """Record the session's metadata (scene, parameters)."""
        return self.write(SESSION_TOPIC, STRING, {"data": json.dumps(info, default=str)}, t_ns, durable=True)

    def flush(self) -> bool:
        """Close the chunk in progress and push it to the OS; False if the recording has stopped."""
        with self._lock:
            if self._w.closed:
                return False
            return self._flush_locked()

    def _flush_locked(self, fsync: bool = False) -> bool:
        try:
            self._w.flush(fsync)           # finishes the chunk in progress, writes, flushes the stream
        except OSError as exc:
            self._fail(exc)
            return False
        self._good = self._w.tell()
        return True

    def _fail(self, exc: OSError) -> None:
        """Stop recording: keep the file up to its last complete chunk, say why once."""
        self.error = f"recording to {self.path} stopped: {exc.strerror or exc} (errno {exc.errno}); " \
                     f"everything flushed before is kept (bayes-cad recover {self.path})"
        self._w.abandon(self._good)
        if self._on_error is not None:
            self._on_error(self.error)

    def finish(self) -> None:
        """Write the summary and close (idempotent; after a failure the file stays as it was cut)."""
        with self._lock:
            if self._w.closed:
                return
            try:
                self._w.finish()
            except OSError as exc:
                self._fail(exc)

    @property
    def closed(self) -> bool:
        """True once finished or stopped."""
        return self._w.closed

    def state(self) -> dict[str, Any]:
        """Return the recording's state for ``~/status`` and ``/diagnostics``."""
        with self._lock:
            return {"path": self.path, "ok": self.error is None, "error": self.error, "lost": self.lost,
                    "messages": sum(self.counts.values()), "encode_errors": self.encode_errors,
                    "last_encode_error": self._last_encode_error}
