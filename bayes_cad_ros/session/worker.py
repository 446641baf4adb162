"""A persistent solver process, so that a solve never competes with ingestion for the GIL.

The node streams joint states at hundreds of Hz while a solve runs for seconds of numpy
and Python; in one process the two fight for the interpreter lock and messages back up.
The worker is a ``spawn``-ed process (no inherited ROS threads or sockets) that loads the
scene once and solves jobs sent through a pipe: ``(contacts, SolverOptions, uncertainty_samples)``
in; progress records and then ``("done", payload)`` or ``("error", text)`` out.
"""

import multiprocessing as mp
import threading
import traceback

from ..core.genetic import Progress


def _serve(scene_file, conn, cancel):
    from ..core.solver import Cancelled, Solver
    from ..scene.loader import load_scene
    from .session import SolveOutput
    scene = load_scene(scene_file)
    conn.send(("ready", scene.name))
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        contacts, options, k = job
        cancel.clear()
        try:
            graph = scene.graph(contacts)
            solver = Solver(graph, options, problem=scene.name)
            import time
            t = time.perf_counter()
            res = solver.run(lambda p: conn.send(("progress", p.as_dict())), cancel.is_set)
            res.solve_seconds = time.perf_counter() - t
            out = SolveOutput(_Ctx(scene, k), graph, res, contacts)
            conn.send(("done", {"doc": out.doc, "estimates": out.estimates, "samples": out.samples,
                                "names": list(res.names), "x": res.x, "log_posterior": res.log_posterior,
                                "solve_seconds": res.solve_seconds}))
        except Cancelled:
            conn.send(("error", "cancelled"))
        except Exception as exc:   # report, keep serving
            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"))


class _Ctx:
    """The bits of a Session that SolveOutput reads."""

    def __init__(self, scene, k):
        self.scene = scene
        self.uncertainty_samples = k


class WorkerResult:
    """A solve's outputs as received from the worker (SolveOutput's interface)."""

    def __init__(self, payload, contacts):
        from types import SimpleNamespace
        self.doc = payload["doc"]
        self.estimates = payload["estimates"]
        self.samples = payload["samples"]
        self.contacts = contacts
        self.result = SimpleNamespace(names=payload["names"], x=payload["x"], log_posterior=payload["log_posterior"],
                                      log_posterior_se=payload["doc"].get("log_posterior_se"),
                                      solve_seconds=payload["solve_seconds"])


class SolveWorker:
    """Owns the worker process; ``solve`` blocks the calling thread (not the process)."""

    def __init__(self, scene_file):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._cancel = ctx.Event()
        self._proc = ctx.Process(target=_serve, args=(scene_file, child, self._cancel), daemon=True,
                                 name="bayes_cad_solver")
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        self._ready = None

    def wait_ready(self, timeout=60.0):
        """Wait for the worker to load its scene."""
        if self._ready is None:
            if not self._conn.poll(timeout):
                raise RuntimeError("solver process did not start")
            kind, payload = self._conn.recv()
            self._ready = payload
        return self._ready

    def solve(self, contacts, options, uncertainty_samples, on_progress=None):
        """Run one solve with ``options`` (SolverOptions); returns (WorkerResult or None, error or None)."""
        with self._lock:
            self.wait_ready()
            self._conn.send((list(contacts), options, int(uncertainty_samples)))
            while True:
                if not self._proc.is_alive() and not self._conn.poll():
                    return None, "solver process died"
                if not self._conn.poll(0.5):
                    continue
                kind, payload = self._conn.recv()
                if kind == "progress":
                    if on_progress is not None:
                        on_progress(Progress(**payload))
                elif kind == "done":
                    return WorkerResult(payload, list(contacts)), None
                else:
                    return None, payload

    def cancel(self):
        """Ask the running solve to stop at its next step."""
        self._cancel.set()

    def close(self):
        """Stop the worker process."""
        try:
            self._cancel.set()
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()
