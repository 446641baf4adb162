"""Input messages off the executor thread: batched takes into a bounded queue, one processing thread.

Measured on this project's 2-core machine (``tools/bench_ingest.py``; README "Joint-state
rate"): rclpy's ``MultiThreadedExecutor`` dispatches about one callback per millisecond
under load, so one callback per message loses joint states at 1 kHz whatever the QoS or
the callback does.  Here the subscription callback, when the executor runs it for one
message, also takes every further message waiting in the reader (a batch of up to
``MAX_BATCH``) and hands the raw CDR bytes, with their arrival times, to a bounded queue;
one thread deserialises, records and processes them in arrival order.  The executor
thread does almost nothing per message and a burst (a solve's result being published, a
slow disk) waits in the queue instead of the DDS history.  A full queue (``max_bytes``)
drops the newest messages and counts them (``overflow``): memory stays bounded when the
node cannot keep up, and the loss is visible.
"""

import collections
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

MAX_BATCH = 5000


class IngestQueue:
    """Raw messages from subscription callbacks to one processing thread.

    Parameters
    ----------
    process : callable
        ``process(kind, data, t_ns)`` for each message, in arrival order, in the thread.
    overflow : callable
        ``overflow(kind, n)`` when ``n`` messages of ``kind`` were dropped (queue full).
    max_bytes : int
        Bytes of payload the queue may hold.
    """

    def __init__(self, process: Callable[[str, bytes, int], None], overflow: Callable[[str, int], None],
                 max_bytes: int = 64 * 1024 * 1024) -> None:
        self._process = process
        self._overflow = overflow
        self.max_bytes = int(max_bytes)
        self._items: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._bytes = 0
        self._cv = threading.Condition()
        self._stopping = False
        self.taken = collections.Counter()       # messages taken per kind
        self.batches = 0
        self.largest_batch = 0
        self._thread = threading.Thread(target=self._run, daemon=True, name="bayes_cad_ingest")
        self._thread.start()

    def callback(self, kind: str, box: list[Any]) -> Callable[[bytes], None]:
        """Return a raw subscription callback for ``kind``; ``box[0]`` must hold the subscription once created."""
        def on_message(data: bytes) -> None:
            now = time.time_ns()
            batch = [(kind, data, now)]
            sub = box[0] if box else None
            try:
                if sub is not None:
                    with sub.handle:
                        while len(batch) < MAX_BATCH:
                            taken = sub.handle.take_message(sub.msg_type, True)
                            if taken is None:
                                break
                            batch.append((kind, taken[0], now))
            except Exception:   # noqa: B902 - e.g. the handle gone at shutdown: keep what was taken
                pass
            self.put(batch)
        return on_message

    def put(self, batch: list[tuple[str, bytes, int]]) -> None:
        """Queue messages; those that do not fit are dropped and counted."""
        dropped: collections.Counter[str] = collections.Counter()
        with self._cv:
            for item in batch:
                size = len(item[1])
                if self._bytes + size > self.max_bytes and self._items:
                    dropped[item[0]] += 1
                    continue
                self._items.append(item)
                self._bytes += size
                self.taken[item[0]] += 1
            self.batches += 1
            self.largest_batch = max(self.largest_batch, len(batch))
            self._cv.notify()
        for kind, n in dropped.items():
            self._overflow(kind, n)

    def pending(self) -> int:
        """Messages waiting to be processed."""
        with self._cv:
            return len(self._items)

    def state(self) -> dict[str, Any]:
        """Return the queue's counts for ``~/status``."""
        with self._cv:
            return {"pending": len(self._items), "pending_bytes": self._bytes, "taken": dict(self.taken),
                    "batches": self.batches, "largest_batch": self.largest_batch}

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._items and not self._stopping:
                    self._cv.wait()
                if not self._items:
                    return
                kind, data, t_ns = self._items.popleft()
                self._bytes -= len(data)
            try:
                self._process(kind, data, t_ns)
            except Exception:   # noqa: B902 - one message must never stop the ingestion of the next
                traceback.print_exc()

    def stop(self, timeout: float = 5.0) -> None:
        """Process what is queued (up to ``timeout``), then end the thread."""
        with self._cv:
            self._stopping = True
            self._cv.notify()
        self._thread.join(timeout)
