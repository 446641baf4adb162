"""A supervised solver process, so that a solve never competes with ingestion for the GIL.

The node streams joint states at hundreds of Hz while a solve runs for seconds of numpy
and Python; in one process the two fight for the interpreter lock and messages back up.
The worker is a ``spawn``-ed process (no inherited ROS threads or sockets) that loads the
scene once and runs :func:`bayes_cad_ros.api.solve_scene` on the jobs sent through a pipe:
``(contacts, SolverOptions)`` in (or ``("suggest", contacts, SolverOptions, posterior, n)``: where
to touch next); progress records and then ``("done", SceneResult)`` (without its graph; a
suggestion: its JSON document and the solve it made) or ``("error", text)`` out.

Supervision: the waiting side watches the pipe *and* the process's sentinel, so a worker
that dies (SIGKILL, the OOM killer, a crash in native code) is noticed at once; the solve
is answered with an error naming the death (exit code or signal) and a new worker is
spawned for the next solve.  :meth:`SolveWorker.kill` ends a solve that must not go on
(``solve_timeout``) the same way.  The worker stops by itself when its parent dies.
"""

import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from ..api import SceneResult, solve_scene, suggest_scene
from ..core.genetic import Progress
from ..core.solver import Cancelled, SolverOptions
from ..problems.contacts import Contact
from ..scene.loader import load_scene
from ..scene.scene import Scene


def _serve(scene_file: str, conn: Connection, cancel: Any, parent: int) -> None:
    scene = load_scene(scene_file)
    conn.send(("ready", scene.name))
    _warm_kernels()

    def stop() -> bool:
        return cancel.is_set() or os.getppid() != parent      # orphaned: nobody waits for the answer

    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        cancel.clear()
        try:
            conn.send(("done", _run_job(scene, job, lambda p: conn.send(("progress", p.as_dict())), stop)))
        except Cancelled:
            conn.send(("error", "cancelled"))
        except (BrokenPipeError, EOFError):
            return
        except Exception as exc:   # report, keep serving
            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"))


def _warm_kernels() -> None:
    """Load numba and the compiled kernels now, once per worker, not in the first solve that uses them.

    ~1 s from numba's on-disk cache (compiled by ``dev.sh`` at install, else ~10-25 s here); the node
    is already answering meanwhile, a solve sent at once waits for it.
    """
    try:
        from ..core import warmup
        warmup.warm()
    except Exception:       # not the worker's to report: a solve that needs the kernels says what failed
        pass


def _run_job(scene: Scene, job: tuple, progress: Callable[[Progress], None], stop: Callable[[], bool]) -> Any:
    """Run a solve ``(contacts, options)`` or a suggestion ``("suggest", contacts, options, posterior, n)``."""
    if job[0] == "suggest":
        _, contacts, options, posterior, n = job
        out = suggest_scene(scene, contacts, options, n=n, posterior=posterior, progress=progress, should_stop=stop)
        solved = out.solve.detached() if posterior is None and out.solve is not None else None
        return out.as_dict(), solved
    contacts, options = job
    return solve_scene(scene, contacts, options, progress, stop).detached()


def death(exitcode: int | None) -> str:
    """Say how a process ended: ``killed by SIGKILL``, ``exit code 3``."""
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


class SolveWorker:
    """Owns the solver process and replaces it when it dies; ``solve`` blocks the calling thread.

    Parameters
    ----------
    scene_file : str
        The scene the process loads (once) and solves.
    start_timeout : float
        Seconds a new process may take to load the scene.
    """

    def __init__(self, scene_file: str, start_timeout: float = 120.0) -> None:
        self.scene_file = scene_file
        self.start_timeout = float(start_timeout)
        self._ctx = mp.get_context("spawn")
        self._lock = threading.Lock()           # one solve at a time
        self._proc_lock = threading.Lock()      # the process handle (kill() may come from another thread)
        self._kill_reason: str | None = None
        self.restarts = 0
        self.last_death: str | None = None
        self._spawn()

    def _spawn(self) -> None:
        with self._proc_lock:
            self._conn, child = self._ctx.Pipe()
            self._cancel = self._ctx.Event()
            self._proc = self._ctx.Process(target=_serve, args=(self.scene_file, child, self._cancel, os.getpid()),
                                           daemon=True, name="bayes_cad_solver")
            self._proc.start()
            child.close()
            self._ready: str | None = None
            self._kill_reason = None

    @property
    def pid(self) -> int | None:
        """The solver process's id."""
        return self._proc.pid

    def state(self) -> dict[str, Any]:
        """Return the process's id, whether it is alive, restarts so far and how the last one ended."""
        return {"pid": self._proc.pid, "alive": self._proc.is_alive(), "restarts": self.restarts,
                "last_death": self.last_death}

    def wait_ready(self, timeout: float | None = None) -> str:
        """Wait for the worker to load its scene; returns the scene's name (RuntimeError if it does not)."""
        if self._ready is None:
            deadline = time.monotonic() + (self.start_timeout if timeout is None else timeout)
            while self._ready is None:
                msg = self._receive(deadline)
                if msg is None:
                    raise RuntimeError(f"solver process did not start within {self.start_timeout:g} s")
                if isinstance(msg, str):
                    raise RuntimeError(f"solver process died while loading the scene ({msg})")
                if msg[0] == "ready":
                    self._ready = msg[1]
        return self._ready

    def _receive(self, deadline: float | None) -> tuple[str, Any] | str | None:
        """Next message, or the death text if the process died, or None at the deadline."""
        eof = False
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            watch: list[Any] = [self._proc.sentinel] if eof else [self._conn, self._proc.sentinel]
            ready = wait(watch, timeout=left)
            if self._conn in ready:
                try:
                    return self._conn.recv()
                except (EOFError, OSError):
                    eof = True                  # the pipe closed: the process is going; its sentinel says how
                    continue
            if self._proc.sentinel in ready:
                self._proc.join(5)
                return death(self._proc.exitcode)
            if deadline is not None and time.monotonic() >= deadline:
                return None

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
            ``cancelled``, ``solver process died (killed by SIGKILL); restarted``, the
            reason given to :meth:`kill`, or the exception's text.
        """
        return self._job((list(contacts), options), on_progress)

    def suggest(self, contacts: Sequence[Contact], options: SolverOptions, posterior: SceneResult | None = None,
                n: int | None = None, on_progress: Callable[[Progress], None] | None = None
                ) -> tuple[tuple[dict[str, Any], SceneResult | None] | None, str | None]:
        """Run :func:`~bayes_cad_ros.api.suggest_scene` in the worker process (supervised as :meth:`solve` is).

        Returns
        -------
        result : (dict, SceneResult or None) or None
            The suggestion's JSON document, and the solve it made (None when ``posterior`` was given).
        error : str or None
        """
        return self._job(("suggest", list(contacts), options, posterior, n), on_progress)

    def _job(self, job: tuple, on_progress: Callable[[Progress], None] | None) -> tuple[Any, str | None]:
        with self._lock:
            if not self._proc.is_alive():       # died while idle: replace it before this solve
                self.last_death = death(self._proc.exitcode)
                self._spawn()
                self.restarts += 1
            try:
                self.wait_ready()
                self._conn.send(job)
            except (RuntimeError, BrokenPipeError, OSError) as exc:
                return None, self._replace(str(exc))
            while True:
                msg = self._receive(None)
                if isinstance(msg, str) or msg is None:
                    return None, self._replace(f"solver process died ({msg})")
                kind, payload = msg
                if kind == "progress":
                    if on_progress is not None:
                        on_progress(Progress(**payload))
                elif kind == "done":
                    return payload, None
                else:
                    return None, payload

    def _replace(self, what: str) -> str:
        """Start a new worker after a death; returns the error text of the solve it ended."""
        reason = self._kill_reason
        self.last_death = death(self._proc.exitcode)
        self._proc.join(5)
        self._spawn()
        self.restarts += 1
        if reason:
            return f"{reason}: the solver process was killed and restarted"
        return f"{what}; a new solver process was started"

    def kill(self, reason: str) -> None:
        """End the running solve now: kill the process (the waiting :meth:`solve` answers ``reason``)."""
        with self._proc_lock:
            self._kill_reason = reason
            if self._proc.is_alive():
                self._proc.kill()
        if not self._lock.locked():             # no solve waiting to notice: replace it here
            with self._lock:
                if not self._proc.is_alive():
                    self._proc.join(5)
                    self._spawn()
                    self.restarts += 1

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
        self._proc.join(2)                      # idle: it exits at once; loading or solving: no need to wait
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5)
