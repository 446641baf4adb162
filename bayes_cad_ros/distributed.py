"""Evaluation of independent candidates on Dask distributed (the one module that imports Dask).

A design sweep scores many independent candidates (heat-map cells, chunks of an
optimiser's population).  :class:`CandidatePool` runs a picklable function over them

* on a ``dask.distributed`` ``LocalCluster`` of ``workers`` processes (the default: one per
  core; one thread each, bound to 127.0.0.1, no dashboard),
* in this process (``workers=0``: no Dask at all), or
* on any running Dask scheduler (``scheduler="tcp://host:8786"``), i.e. a multi-machine
  cluster whose workers have this package installed.

Candidate ``i`` of a stage always gets the random stream
``SeedSequence(seed, spawn_key=(stage_key, i))``, whatever the chunking or the worker that
runs it, so the same seed gives the same answer with 1, 2 or 20 workers.  At most
``max_in_flight`` chunks are submitted at a time (bounded memory on the scheduler), results
are reassembled in candidate order, and ``progress(done, total)`` is called as chunks finish.

Running a design on several machines: install this package and ``requirements.lock`` (the
same versions) on every machine, then start a scheduler on one and workers on the others::

    dask scheduler --host 10.0.0.5 --port 8786 --no-dashboard
    dask worker tcp://10.0.0.5:8786 --nworkers 2 --nthreads 1      # on each machine, one process per core

and pass ``scheduler="tcp://10.0.0.5:8786"`` to :func:`bayes_cad_ros.problems.design.design`.
One thread per worker process: the evaluations are numpy-bound and hold the GIL between
calls.  The Dask protocol is unauthenticated: keep the scheduler on a trusted network
(or configure Dask's TLS security).  The answer does not depend on the number of workers.
"""

import logging
import math
import os
import socket
import zlib
from typing import Any, Callable, Optional, Sequence

import numpy as np

from .errors import BayesCadError


WORKERS_TIMEOUT = 60.0        # seconds for a LocalCluster's workers registered with its scheduler
CONNECT_TIMEOUT = 10.0        # seconds to reach a running scheduler before giving up
SCHEMES = ("tcp://", "tls://", "inproc://", "ucx://")


class ClusterError(BayesCadError):
    """A Dask scheduler that cannot be reached (or a cluster that cannot start); the message says which."""


def check_address(address: str) -> str:
    """Return a scheduler address ``SCHEME://HOST:PORT`` unchanged, or raise ClusterError saying what is wrong."""
    if not isinstance(address, str) or not address.startswith(SCHEMES):
        raise ClusterError(f"scheduler: expected an address such as tcp://HOST:8786, got {address!r}")
    if address.startswith(("tcp://", "tls://")):
        host, _, port = address.split("://", 1)[1].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ClusterError(f"scheduler: expected an address such as tcp://HOST:8786 (a host and a port 1-65535), "
                               f"got {address!r}")
    return address


def stage_key(stage: str) -> int:
    """Return a stable integer for a stage name (part of every candidate's spawn key)."""
    return zlib.crc32(stage.encode("utf-8"))


def candidate_seeds(seed: int, stage: str, n: int, start: int = 0) -> list:
    """Return the ``SeedSequence`` of candidates ``start .. start + n - 1`` of a stage."""
    key = stage_key(stage)
    return [np.random.SeedSequence(int(seed), spawn_key=(key, start + i)) for i in range(n)]


def _connect(address: str, timeout: float) -> Any:
    """Return a Client of a running scheduler, or raise ClusterError within about ``timeout`` seconds."""
    from distributed import Client
    try:
        if address.startswith(("tcp://", "tls://")):
            # a refused port or an unknown host fails here at once (Dask would retry until its timeout)
            host, _, port = address.split("://", 1)[1].rpartition(":")
            socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address} ({type(exc).__name__}: {exc}; waited at "
                           f"most {timeout:g} s); is `dask scheduler` running there and the port open?") from None


def _local_cluster(n: int) -> tuple[Any, Any]:
    """Start a LocalCluster of ``n`` one-thread processes on the loopback and its Client (ClusterError if it cannot)."""
    from distributed import Client, LocalCluster
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.WARNING,
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
    except (RuntimeError, OSError, TimeoutError) as exc:
        # e.g. a main module the worker processes cannot re-import (spawn), or no free port
        raise ClusterError(f"cannot start a LocalCluster of {n} worker processes ({type(exc).__name__}: {exc})") from None
    client = Client(cluster)
    try:
        # a loaded host registers workers late: without the wait the pool counted 1 of 2 (chunk sizes, reports)
        client.wait_for_workers(n, timeout=WORKERS_TIMEOUT)
    except (TimeoutError, OSError) as exc:
        client.close()
        cluster.close()
        raise ClusterError(f"a LocalCluster of {n} worker processes did not register them within "
                           f"{WORKERS_TIMEOUT:g} s ({type(exc).__name__})") from None
    return cluster, client


def _run_chunk(fn: Callable, items: list, seeds: list, args: tuple) -> list:
    """Worker side: one chunk of candidates, each with its own seed."""
    return fn(items, seeds, *args)


class CandidatePool:
    """Run ``fn(items, seeds, *args) -> list`` over chunks of candidates; see the module docstring.

    Parameters
    ----------
    workers : int or None
        Number of LocalCluster worker processes (None: one per core); 0 runs in this process.
    scheduler : str, optional
        Address of a running Dask scheduler (overrides ``workers``).
    max_in_flight : int, optional
        Chunks submitted at once (default 2 per worker).
    timeout : float, optional
        Seconds one ``map`` call may take before it raises ``TimeoutError`` (default: no limit).
    connect_timeout : float
        Seconds to reach ``scheduler`` before :class:`ClusterError`.
    """

    def __init__(self, workers: Optional[int] = None, scheduler: Optional[str] = None,
                 max_in_flight: Optional[int] = None, timeout: Optional[float] = None,
                 connect_timeout: float = CONNECT_TIMEOUT) -> None:
        if workers is not None and (not isinstance(workers, int) or workers < 0):
            raise ValueError(f"workers: expected an integer >= 0, got {workers!r}")
        self.timeout = timeout
        self.cluster: Any = None
        self.client: Any = None
        self.scheduler = scheduler
        if scheduler:
            self.client = _connect(check_address(scheduler), connect_timeout)
        elif workers != 0:
            self.cluster, self.client = _local_cluster(workers or os.cpu_count() or 1)
        self.max_in_flight = max_in_flight or 2 * max(1, self.n_workers)

    @property
    def n_workers(self) -> int:
        """Workers that run chunks (1 in-process)."""
        if self.client is None:
            return 1
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    @property
    def kind(self) -> str:
        """'inline', 'local' (LocalCluster) or 'scheduler'."""
        return "inline" if self.client is None else ("scheduler" if self.scheduler else "local")

    def __enter__(self) -> "CandidatePool":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and the cluster this pool started (a remote scheduler stays up)."""
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def map(self, fn: Callable, items: Sequence, seed: int, stage: str, args: tuple = (),
            chunk_size: Optional[int] = None, progress: Optional[Callable[[int, int], Any]] = None,
            timeout: Optional[float] = None) -> list:
        """Return ``[result of candidate i for i in range(len(items))]``.

        ``fn(items_chunk, seeds_chunk, *args)`` must return one result per item; it and
        ``args`` must be picklable (a module-level function; small arguments: they are
        sent with every chunk).  ``timeout`` (seconds, default the pool's) bounds the whole
        call on a cluster: past it, ``TimeoutError`` and the outstanding chunks are cancelled;
        so are they when a chunk raises (its exception is re-raised here).
        """
        items = list(items)
        n = len(items)
        if n == 0:
            return []
        size = chunk_size or max(1, math.ceil(n / (8 * self.n_workers)))       # ~8 tasks per worker: balance
        seeds = candidate_seeds(seed, stage, n)
        chunks = [(a, min(n, a + size)) for a in range(0, n, size)]
        if self.client is None:
            return self._map_inline(fn, items, seeds, args, chunks, progress)
        return self._map_dask(fn, items, seeds, args, chunks, progress, self.timeout if timeout is None else timeout)

    @staticmethod
    def _check(out: list, a: int, b: int) -> list:
        if len(out) != b - a:
            raise RuntimeError(f"candidate function returned {len(out)} results for {b - a} candidates")
        return out

    def _map_inline(self, fn: Callable, items: list, seeds: list, args: tuple, chunks: list[tuple[int, int]],
                    progress: Optional[Callable[[int, int], Any]]) -> list:
        results = []
        for a, b in chunks:
            results.extend(self._check(fn(items[a:b], seeds[a:b], *args), a, b))
            if progress is not None:
                progress(b, len(items))
        return results

    def _map_dask(self, fn: Callable, items: list, seeds: list, args: tuple, chunks: list[tuple[int, int]],
                  progress: Optional[Callable[[int, int], Any]], timeout: Optional[float]) -> list:
        from distributed import as_completed
        n = len(items)
        # the arguments travel with each chunk: a design problem pickles to a few kB, and
        # scattered data released while replicas are still being made cancels the tasks
        # that read it ("lost dependencies")
        results = [None] * n
        pending = list(reversed(chunks))
        where = {}
        done = 0

        def submit() -> Any:
            a, b = pending.pop()
            fut = self.client.submit(_run_chunk, fn, items[a:b], seeds[a:b], args, pure=False)
            where[fut.key] = (a, b, fut)
            return fut

        queue = as_completed([submit() for _ in range(min(self.max_in_flight, len(pending)))], timeout=timeout)
        try:
            for fut in queue:
                a, b, _ = where.pop(fut.key)
                results[a:b] = self._check(fut.result(), a, b)
                fut.release()
                done += b - a
                if progress is not None:
                    progress(done, n)
                if pending:
                    queue.add(submit())
        except BaseException:
            # nothing of this call may keep the workers busy after it failed
            if where:
                self.client.cancel([f for _, _, f in where.values()])
            raise
        return results
