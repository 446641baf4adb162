"""The session recorder: one MCAP file per node session, durable under kill -9.

Durability: every accepted contact is written and the chunk in progress is closed and
flushed to the OS *before* the acceptance is logged or acknowledged, so a contact whose
acceptance was logged survives a ``kill -9`` (the documented interval is 0: the flush is
part of accepting).  Everything else (joint states, rejections, outputs) is flushed at
least every ``flush_period`` seconds and at each output, so at most that much of it is
lost.  SIGINT/SIGTERM finish the file (summary and footer).  A file cut off by a crash
has no summary; ``bayes-cad recover`` rewrites its complete chunks into a valid file.
"""

import json
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from ..problems.contacts import Contact
from .bag import ACCEPTED_TOPIC, BagWriter, JOINT_STATE, joint_state_dict

STRING = "std_msgs/msg/String"
REJECTED_TOPIC = "/bayes_cad/rejected"
SESSION_TOPIC = "/bayes_cad/session"


class Recorder:
    """Thread-safe MCAP session writer (plain-data messages, exact CDR)."""

    def __init__(self, path: str, flush_period: float = 0.5, chunk_size: int = 64 * 1024) -> None:
        d = os.path.dirname(os.path.abspath(path))
        os.makedirs(d, exist_ok=True)
        self.path = path
        self._w = BagWriter(path, chunk_size=chunk_size)
        self._lock = threading.Lock()
        self.flush_period = float(flush_period)
        self._last_flush = time.monotonic()
        self.counts = {}

    @staticmethod
    def session_path(directory: str, prefix: str = "bayes_cad") -> str:
        """Return a new file name ``<directory>/<prefix>_YYYYmmdd_HHMMSS_<pid>.mcap``."""
        return os.path.join(directory, f"{prefix}_{time.strftime('%Y%m%d_%H%M%S')}_{os.getpid()}.mcap")

    def write(self, topic: str, datatype: str, msg: dict[str, Any], t_ns: int | None = None, durable: bool = False) -> None:
        """Record one message (plain data); ``durable`` flushes the chunk at once."""
        self._put(self._w.write, topic, datatype, msg, t_ns, durable)

    def write_raw(self, topic: str, datatype: str, data: bytes, t_ns: int | None = None) -> None:
        """Record a raw (CDR bytes) message as received."""
        self._put(self._w.write_raw, topic, datatype, data, t_ns, False)

    def _put(self, write: Callable[..., None], topic: str, datatype: str, payload: Any, t_ns: int | None,
             durable: bool) -> None:
        t_ns = time.time_ns() if t_ns is None else int(t_ns)
        with self._lock:
            if self._w.closed:
                return
            write(topic, datatype, payload, t_ns)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            now = time.monotonic()
            if durable or now - self._last_flush > self.flush_period:
                self._flush_locked(fsync=durable)
                self._last_flush = now

    def accepted_contact(self, contact: Contact, index: int, t_ns: int | None = None) -> None:
        """Record an accepted contact with the readings used; durable before returning."""
        d = joint_state_dict(contact)
        self.write(ACCEPTED_TOPIC, JOINT_STATE, d, t_ns, durable=True)

    def rejected(self, topic: str, reason: str, category: str, stamp: float | None = None,
                 t_ns: int | None = None) -> None:
        """Record a rejected input with its reason."""
        doc = {"topic": topic, "reason": reason, "category": category, "stamp": stamp}
        self.write(REJECTED_TOPIC, STRING, {"data": json.dumps(doc)}, t_ns)

    def session(self, info: dict[str, Any], t_ns: int | None = None) -> None:
        """Record the session's metadata (scene, parameters)."""
        self.write(SESSION_TOPIC, STRING, {"data": json.dumps(info)}, t_ns, durable=True)

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS."""
        with self._lock:
            if not self._w.closed:
                self._flush_locked()

    def _flush_locked(self, fsync: bool = False) -> None:
        self._w.flush(fsync)               # finishes the chunk in progress, writes, flushes the stream

    def finish(self) -> None:
        """Write the summary and close (idempotent)."""
        with self._lock:
            self._w.finish()

    @property
    def closed(self) -> bool:
        """True once finished."""
        return self._w.closed
