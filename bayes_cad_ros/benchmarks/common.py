"""What the bench sections share: the paper example's truth and display scale, its solve, the host reference.

``bench.py`` prints the standard tables and calls the topic modules of this package; they
import these from here (never from ``bench``, which imports them).
"""

import statistics
import time

import numpy as np

from ..core.solver import SolverOptions, solve
from ..problems import calibration as cal

TRUTH = np.array([cal.TRUTH[n] for n in cal.NAMES])
SCALE = np.array([1e3 if cal.UNITS[n] == "m" else 1e3 for n in cal.NAMES])     # m -> mm, rad -> mrad
SHOW_UNIT = ["mm" if cal.UNITS[n] == "m" else "mrad" for n in cal.NAMES]


def solve_calibration(contacts, seed=0, progress=None, options=None):
    """Solve the calibration problem for contacts; returns (result, graph)."""
    graph = cal.build_graph(contacts)
    opts = options or SolverOptions(seed=seed)
    res = solve(graph, opts, callback=progress, problem="paper_calibration")
    return res, graph


def host_reference_ms(repeats=5):
    """Median wall time (ms) of a fixed numpy workload shaped like one GA generation.

    This VM's speed changes by up to 2x over a day (CPU steal); printing this beside the
    solve times lets figures taken at different times be compared.
    """
    rng = np.random.default_rng(0)
    A = rng.standard_normal((200, 6, 6))
    A = A @ np.swapaxes(A, 1, 2) + 6.0 * np.eye(6)
    Phi = rng.standard_normal((3200, 84))
    W = rng.standard_normal((84, 30))
    R = rng.standard_normal((10, 200, 3, 3))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(20):
            np.linalg.inv(A)
            Y = (Phi @ W).reshape(200, 16, 10, 3)
            np.moveaxis(Y, 2, 0) @ R
            np.exp(-0.5 * Phi * Phi).sum(axis=1)
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)
