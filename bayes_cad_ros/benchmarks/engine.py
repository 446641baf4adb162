"""The engine's bench sections: many-contact honesty, scaling, cold start, same-host A/B timings.

``bayes-cad bench --engine`` prints

* sessions of many contacts (joint zeros drawn once per session from their prior, random
  faces, points and half-Gaussian distances, as the scaling sessions): each parameter's
  error in reported standard deviations, 95 % interval coverage, the position std, time;
* scaling (one session per count, each in a child process for its peak RSS);
* ``bayes-cad check`` start-up (median wall time of repeated runs);
* with ``--ab PATH --ab-engine R``: one many-contact session solved alternately by this code
  and PATH's, R rounds, wall and CPU time;
* with ``--ab PATH`` (a checkout of another commit, e.g. the base): the paper calibration,
  the two-arm IK and the check start-up timed alternately with this code and PATH's in
  child processes, round after round: on a machine shared with other jobs only
  interleaved same-host runs compare two versions fairly.

Not a test: it prints what it measured.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any, Optional

import numpy as np

_CAL_TIMING = """
import json, sys, statistics
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import calibration as cal
from bayes_cad_ros.problems.contacts import load_contacts_yaml
contacts = load_contacts_yaml(sys.argv[1])
times = []
for seed in range(int(sys.argv[2])):
    res = solve(cal.build_graph(contacts), SolverOptions(seed=seed), problem="paper_calibration")
    times.append(res.solve_seconds)
print(json.dumps(times))
"""

_IK_TIMING = """
import json, sys
from bayes_cad_ros.core.solver import solve
from bayes_cad_ros.scene.loader import load_scene
from dataclasses import replace
scene = load_scene(sys.argv[1])
times = []
for seed in range(int(sys.argv[2])):
    res = solve(scene.graph(), replace(scene.solver, seed=seed), problem=scene.name)
    times.append(res.solve_seconds)
print(json.dumps(times))
"""


_SESSION_TIMING = """
import json, pickle, sys, time
from bayes_cad_ros.core.solver import SolverOptions, solve
from bayes_cad_ros.problems import calibration as cal
with open(sys.argv[1], "rb") as f:
    contacts = pickle.load(f)
cpu = time.process_time()
res = solve(cal.build_graph(contacts), SolverOptions(seed=int(sys.argv[2])), problem="paper_calibration")
print(json.dumps([res.solve_seconds, time.process_time() - cpu]))
"""


def _here() -> str:
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _run_child(code: str, args: list, path: Optional[str] = None) -> Any:
    env = os.environ.copy()
    if path:
        env["PYTHONPATH"] = path
    out = subprocess.run([sys.executable, "-c", code, *[str(a) for a in args]], capture_output=True, text=True,
                         env=env, cwd=path or None)
    if out.returncode != 0:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr else f"exit {out.returncode}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _bytecode_env(path: Optional[str], cache: str) -> dict:
    """Return the environment of a timed ``check``: ``path`` first on the path, its bytecode cached in ``cache``.

    An installed package ships its bytecode; a source checkout (the A/B base) under
    ``PYTHONDONTWRITEBYTECODE=1`` (set on this host) has none and compiles every module it
    imports on every run (~0.2 s of a 0.5 s check, measured).  Both sides get a cache of
    their own (``PYTHONPYCACHEPREFIX``), filled by an untimed run.
    """
    env = os.environ.copy()
    if path:
        env["PYTHONPATH"] = path
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = cache
    return env


def check_seconds(path: Optional[str] = None, runs: int = 5) -> list:
    """Wall times (s) of ``python -m bayes_cad_ros check config/scenes/paper_calibration.yaml``.

    Bytecode cached as in an installed package (:func:`_bytecode_env`, a private temporary
    directory per call, removed after); one untimed run first.
    """
    import tempfile
    from ..resources import find
    scene = find("config/scenes/paper_calibration.yaml")
    times = []
    with tempfile.TemporaryDirectory(prefix="bayes-cad-bench-pycache-") as cache:
        env = _bytecode_env(path, cache)
        for k in range(runs + 1):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "bayes_cad_ros", "check", scene], capture_output=True, env=env,
                           cwd=path or None, check=True)
            if k:
                times.append(time.perf_counter() - t)
    return times


def session_row(n_contacts: int, seed: int) -> dict:
    """Solve one simulated session (joint zeros from their prior); errors in reported std."""
    from .common import SCALE, TRUTH, solve_calibration
    from ..problems import calibration as cal
    rng = np.random.default_rng(seed)
    t = time.perf_counter()
    contacts, _ = cal.random_session(rng, n_contacts)
    t_gen = time.perf_counter() - t
    cpu = time.process_time()
    res, _ = solve_calibration(contacts, seed=seed)
    cpu = time.process_time() - cpu
    z = (res.x - TRUTH) / np.where(res.std > 0, res.std, np.inf)
    inside = (res.ci95[:, 0] <= TRUTH) & (TRUTH <= res.ci95[:, 1])
    d = res.diagnostics
    return {"contacts": n_contacts, "seed": seed, "solve_seconds": res.solve_seconds, "cpu_seconds": cpu,
            "generate_seconds": t_gen,
            "z": z.tolist(), "inside": inside.tolist(), "std": (res.std * SCALE).tolist(),
            "err": ((res.x - TRUTH) * SCALE).tolist(), "sampler": d.get("posterior_sampler"),
            "posterior_ess": d.get("posterior_ess"), "stages": d.get("stage_seconds"),
            "warnings": d.get("warnings", [])}


def _peak_rss_mb() -> float:
    """Return this process's peak RSS in MB (VmHWM: unlike ru_maxrss, not the forking parent's peak)."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    return float("nan")


def _child_session(n_contacts: int, seed: int) -> None:
    row = session_row(n_contacts, seed)
    row["peak_rss_mb"] = _peak_rss_mb()
    print(json.dumps(row))


def print_sessions(n_sessions: int, n_contacts: int, seed0: int = 2000) -> list:
    """Print the many-contact honesty table; returns the rows."""
    from ..problems import calibration as cal
    print(f"E1. {n_sessions} sessions x {n_contacts} contacts, joint zeros drawn from their prior "
          f"(seeds {seed0}..{seed0 + n_sessions - 1})")
    print(f"   {'seed':>6}{'solve s':>9}{'CPU s':>7}  {'error / reported std (' + ' '.join(cal.NAMES) + ')':<44}"
          f"{'in 95%':>7}{'std x mm':>9}{'post ESS':>9}  sampler")
    rows = []
    for s in range(n_sessions):
        r = session_row(n_contacts, seed0 + s)
        rows.append(r)
        print(f"   {r['seed']:>6}{r['solve_seconds']:>9.2f}{r['cpu_seconds']:>7.1f}  "
              f"{' '.join(f'{v:+5.2f}' for v in r['z']):<44}"
              f"{sum(r['inside']):>5}/6{r['std'][0]:>9.2f}{r['posterior_ess'] or 0:>9.0f}  {r['sampler']}")
    Z = np.abs(np.array([r["z"] for r in rows]))
    inside = np.array([r["inside"] for r in rows])
    times = [r["solve_seconds"] for r in rows]
    print(f"   max |error| / std {Z.max():.2f} (within 3 std: {np.mean(Z <= 3) * 100:.1f} % of parameters; "
          f"target all); 95 % intervals hold the truth for {inside.mean() * 100:.1f} % (target >= 90 %); "
          f"position std x median {np.median([r['std'][0] for r in rows]):.2f} mm (target ~3-4); "
          f"solve median {statistics.median(times):.1f} s, max {max(times):.1f} s (target <= 20, goal 5), "
          f"CPU median {statistics.median([r['cpu_seconds'] for r in rows]):.1f} s")
    return rows


def print_scaling(counts: list) -> None:
    """One session per contact count, each in a child process (solve time, peak RSS, honesty)."""
    print("E2. Scaling (one session per count, joint zeros from their prior, child processes)")
    print(f"   {'contacts':>9}{'solve s':>9}{'ms/contact':>11}{'RSS MB':>8}{'max |z|':>8}{'in 95%':>7}"
          f"{'std x mm':>9}  stages (s)")
    code = ("import sys; from bayes_cad_ros.benchmarks.engine import _child_session as c; "
            "c(int(sys.argv[1]), 1000 + int(sys.argv[1]))")
    for k in counts:
        try:
            # this code's own tree (the bench's; `python -c` would otherwise import from the working directory)
            r = _run_child(code, [k], _here())
        except RuntimeError as exc:
            print(f"   {k:>9}  failed: {exc}")
            continue
        print(f"   {k:>9}{r['solve_seconds']:>9.2f}{r['solve_seconds'] / k * 1e3:>11.2f}{r['peak_rss_mb']:>8.0f}"
              f"{max(abs(v) for v in r['z']):>8.2f}{sum(r['inside']):>5}/6{r['std'][0]:>9.2f}  {r['stages']}")


def print_ab(base: Optional[str], rounds: int, runs: int = 5) -> None:
    """Interleaved same-host timings of this code and ``base`` (or this code alone)."""
    from ..resources import find
    contacts = find("msg_examples/paper_contacts.yaml")
    ik_scene = find("config/scenes/paper_two_arm_ik.yaml")
    sides = [("this", _here())] + ([("base", os.path.abspath(base))] if base else [])
    got: dict = {name: {"cal": [], "ik": [], "check": []} for name, _ in sides}
    how = f" A/B, interleaved ({rounds} rounds, alternating this code and {base})" if base else ""
    print(f"E3. Timings{how}: median of {runs} seeds per round")
    for r in range(rounds):
        line = []
        for name, path in sides:
            cal_t = statistics.median(_run_child(_CAL_TIMING, [contacts, runs], path))
            ik_t = statistics.median(_run_child(_IK_TIMING, [ik_scene, runs], path))
            ch_t = statistics.median(check_seconds(path, runs))
            for key, v in (("cal", cal_t), ("ik", ik_t), ("check", ch_t)):
                got[name][key].append(v)
            line.append(f"{name}: calibration {cal_t:.3f} s, two-arm IK {ik_t:.3f} s, check {ch_t:.3f} s")
        print(f"   round {r + 1}: " + "; ".join(line))
    for name, _ in sides:
        g = got[name]
        print(f"   {name:<5} median over rounds: calibration {statistics.median(g['cal']):.3f} s (target <= 0.3), "
              f"two-arm IK {statistics.median(g['ik']):.3f} s (target <= 0.5), "
              f"`bayes-cad check` {statistics.median(g['check']):.3f} s wall (target <= 0.5)")


def print_session_ab(base: str, rounds: int, n_contacts: int = 1000, seed: int = 2000) -> None:
    """Many-contact solves of one session timed alternately with this code and ``base`` (wall and CPU).

    The session is generated once here (its generator is not what is timed) and handed to
    both sides' child processes; on a loaded host the CPU time compares them best.
    """
    import pickle
    import tempfile
    from ..problems import calibration as cal
    contacts, _ = cal.random_session(np.random.default_rng(seed), n_contacts)
    sides = [("this", _here()), ("base", os.path.abspath(base))]
    got: dict = {name: [] for name, _ in sides}
    print(f"E4. {n_contacts}-contact solve A/B, interleaved ({rounds} rounds, session seed {seed}, solver seed {seed})")
    with tempfile.NamedTemporaryFile(suffix=".pkl") as f:
        pickle.dump(contacts, f)
        f.flush()
        for r in range(rounds):
            line = []
            for name, path in sides:
                wall, cpu = _run_child(_SESSION_TIMING, [f.name, seed], path)
                got[name].append((wall, cpu))
                line.append(f"{name}: {wall:.1f} s wall, {cpu:.1f} s CPU")
            print(f"   round {r + 1} (load {os.getloadavg()[0]:.1f}): " + "; ".join(line))
    for name, _ in sides:
        w = statistics.median([v[0] for v in got[name]])
        c = statistics.median([v[1] for v in got[name]])
        print(f"   {name:<5} median: {w:.1f} s wall, {c:.1f} s CPU per solve (target <= 20 s, goal 5)")


def main(args: Any) -> None:
    """``bayes-cad bench --engine``: the engine sections (see the module docstring)."""
    from .common import host_reference_ms
    print(f"engine sections (host reference workload {host_reference_ms():.1f} ms)")
    if args.engine_sessions:
        print_sessions(args.engine_sessions, args.engine_contacts)
        print()
    counts = [int(c) for c in (args.engine_scaling or "").split(",") if c]
    if counts:
        print_scaling(counts)
        print()
    if args.ab and getattr(args, "ab_engine", 0):
        print_session_ab(args.ab, args.ab_engine, args.engine_contacts)
        print()
    print_ab(args.ab or None, max(1, args.ab_rounds))
    print(f"engine sections done (host reference workload {host_reference_ms():.1f} ms)\n")
