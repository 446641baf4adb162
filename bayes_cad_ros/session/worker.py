"""A persistent solver process, so that a solve never competes with ingestion for the GIL.

The node streams joint states at hundreds of Hz while a solve runs for seconds of numpy
and Python; in one process the two fight for the interpreter lock and messages back up.
The worker is a ``spawn``-ed process (no inherited ROS threads or sockets) that loads the
scene once and runs :func:`bayes_cad_ros.api.solve_scene` on the jobs sent through a pipe:
``(contacts, SolverOptions)`` in; progress records and then ``("done", SceneResult)``
(without its graph) or ``("error", text)`` out.
"""

import multiprocessing as mp
import threading
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

from ..api import SceneResult, solve_scene
from ..core.genetic import Progress
from ..core.solver import Cancelled, SolverOptions
from ..problems.contacts import Contact
from ..scene.loader import load_scene


def _serve(scene_file: str, conn: Connection, cancel: Any) -> None:
    scene = load_scene(scene_file)
    conn.send(("ready", scene.name))
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        contacts, options = job
        cancel.clear()
        try:
            out = solve_scene(scene, contacts, options, lambda p: conn.send(("progress", p.as_dict())), cancel.is_set)
            conn.send(("done", out.detached()))
        except Cancelled:
            conn.send(("error", "cancelled"))
        except Exception as exc:   # report, keep serving
            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"))


class SolveWorker:
    """Owns the worker process; ``solve`` blocks the calling thread (not the process).

    Parameters
    ----------
    scene_file : str
        The scene the process loads (once) and solves.
    """

    def __init__(self, scene_file: str) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._cancel = ctx.Event()
        self._proc = ctx.Process(target=_serve, args=(scene_file, child, self._cancel), daemon=True,
                                 name="bayes_cad_solver")
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        self._ready: str | None = None

    def wait_ready(self, timeout: float = 60.0) -> str:
        """Wait for the worker to load its scene; returns the scene's name."""
        if self._ready is None:
            if not self._conn.poll(timeout):
                raise RuntimeError("solver process did not start")
            kind, payload = self._conn.recv()
            self._ready = payload
        return self._ready

    def solve(self, contacts: Sequence[Contact], options: SolverOptions,
              on_progress: Callable[[Progress], None] | None = None) -> tuple[SceneResult | None, str | None]:
        """Run one solve in the worker process (see :class:`~bayes_cad_ros.session.session.Worker`).

        Parameters
        ----------
        contacts : sequence of Contact
        options : SolverOptions
        on_progress : callable, optional
            Called in this thread with each progress record the process sends.

        Returns
        -------
        result : SceneResult or None
            Without its graph (:meth:`~bayes_cad_ros.api.SceneResult.detached`).
        error : str or None
            ``cancelled``, ``solver process died``, or the exception's text.
        """
        with self._lock:
            self.wait_ready()
            self._conn.send((list(contacts), options))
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
                    return payload, None
                else:
                    return None, payload

    def cancel(self) -> None:
        """Ask the running solve to stop at its next step."""
        self._cancel.set()

    def close(self) -> None:
        """Stop the worker process."""
        try:
            self._cancel.set()
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()
