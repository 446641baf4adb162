"""Benchmark tables (``bayes-cad bench``): timing, accuracy, uncertainty, scaling.

Not a test: it prints what it measured on this machine.  The scaling rows run in child
processes so that each peak RSS is that of one solve.
"""

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

from .core.result import complexity_table
from .problems import calibration as cal
from .benchmarks.common import SCALE, SHOW_UNIT, TRUTH, host_reference_ms, solve_calibration
from .problems.contacts import load_contacts_yaml


def calibration_report(contacts_path, seed=0, progress=None):
    """Solve the paper's example from a contact file and format the result table."""
    contacts = load_contacts_yaml(contacts_path)
    res, graph = solve_calibration(contacts, seed, progress)
    t = time.perf_counter()
    ls_x, ls_std = cal.least_squares_fit(contacts)
    ls_time = time.perf_counter() - t
    lines = [f"Calibration example (paper section 7): {len(contacts)} contacts from {contacts_path}, seed {seed}",
             "",
             f"{'param':<7}{'unit':<6}{'truth':>10}{'MAP':>11}{'error':>9}{'std':>8}{'95% interval':>22}"
             f"{'in CI':>7}   {'LS fit':>9}{'error':>8}{'LS std':>8}"]
    for j, n in enumerate(cal.NAMES):
        k = SCALE[j]
        lo, hi = res.ci95[j]
        inside = "yes" if lo <= TRUTH[j] <= hi else "NO"
        lines.append(f"{n:<7}{SHOW_UNIT[j]:<6}{TRUTH[j] * k:>10.3f}{res.x[j] * k:>11.3f}{(res.x[j] - TRUTH[j]) * k:>9.3f}"
                     f"{res.std[j] * k:>8.3f}   [{lo * k:>8.3f}, {hi * k:>8.3f}]{inside:>7}   "
                     f"{ls_x[j] * k:>9.3f}{(ls_x[j] - TRUTH[j]) * k:>8.3f}{ls_std[j] * k:>8.3f}")
    lines += ["", f"log posterior at the MAP: {res.log_posterior:.3f} +- {res.log_posterior_se:.3f} (Monte Carlo s.e., "
              f"N={res.diagnostics['n_final']}, ESS {res.diagnostics['ess_at_map']:.0f}; prior sampling would have "
              f"ESS {res.diagnostics['prior_ess_at_map']:.2f})",
              f"evaluations: {res.nfev} individuals, {res.draws} Monte Carlo draws; "
              f"GA generations {res.diagnostics['ga_generations']}, T0 = {res.diagnostics['initial_temperature']}",
              f"solve time {res.solve_seconds:.2f} s (least-squares fit {ls_time * 1e3:.1f} ms)", "",
              "Complexity beside the paper's Table 2 (PowerPC G3/400):",
              complexity_table(res.complexity, cal.PAPER_TABLE2, res.solve_seconds), "",
              "Paper Table 4 (calibration results): x 900.195 mm, y -900.000 mm, alpha 0.7853 rad, "
              "sx = sy = sz = 299.238 mm"]
    return {"text": "\n".join(lines), "result": res.as_dict()}


def _peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def scaling_child(n_contacts, seed=0):
    """One scaling row: synthetic contacts, one solve; returns a dict (run in a child)."""
    rng = np.random.default_rng(1000 + n_contacts)
    t = time.perf_counter()
    contacts, delta = cal.random_session(rng, n_contacts, delta=np.zeros(6))
    t_gen = time.perf_counter() - t
    rss_before = _peak_rss_mb()
    res, _ = solve_calibration(contacts, seed)
    err = (res.x - TRUTH) * SCALE
    return {"contacts": n_contacts, "solve_seconds": res.solve_seconds, "generate_seconds": t_gen,
            "peak_rss_mb": _peak_rss_mb(), "rss_before_solve_mb": rss_before,
            "max_pos_err_mm": float(np.max(np.abs(err[[0, 1, 3, 4, 5]]))), "alpha_err_mrad": float(err[2]),
            "std_x_mm": float(res.std[0] * 1e3), "evaluations": res.nfev, "draws": res.draws,
            "ess_at_map": res.diagnostics["ess_at_map"]}


def coverage_sessions(n_sessions, n_contacts, seed=0):
    """Simulate sessions with the arm's joint zeros drawn once from their prior.

    Returns per-session dicts: inside (6 bools), Bayesian and least-squares position
    errors (mm), and the reported standard deviations.
    """
    rows = []
    rng = np.random.default_rng(seed)
    for s in range(n_sessions):
        contacts, delta = cal.random_session(rng, n_contacts)
        res, _ = solve_calibration(contacts, seed=s)
        ls_x, ls_std = cal.least_squares_fit(contacts)
        inside = (res.ci95[:, 0] <= TRUTH) & (TRUTH <= res.ci95[:, 1])
        ls_inside = (ls_x - 1.96 * ls_std <= TRUTH) & (TRUTH <= ls_x + 1.96 * ls_std)
        rows.append({"inside": inside.tolist(), "ls_inside": ls_inside.tolist(),
                     "pos_err_mm": float(np.hypot(*(res.x[:2] - TRUTH[:2])) * 1e3),
                     "ls_pos_err_mm": float(np.hypot(*(ls_x[:2] - TRUTH[:2])) * 1e3),
                     "std": (res.std * SCALE).tolist(), "seconds": res.solve_seconds})
    return rows


def ik_benchmark(runs=5, n_nominal=20, seed=0):
    """Return the two-arm IK example: solves, the MAP against nominal IK solutions, arm metrics."""
    from .api import solve_scene
    from .core.model import Model
    from .core.objective import Objective
    from .problems import ik
    from .resources import find
    from .scene.loader import load_scene
    scene = load_scene(find("config/scenes/paper_two_arm_ik.yaml"))
    graph = scene.graph()
    results = [solve_scene(scene, options=replace(scene.solver, seed=seed + s)) for s in range(runs)]
    model = Model(graph)
    t = time.perf_counter()
    nominal = ik.nominal_ik_solutions(model, "task", n=n_nominal, rng=np.random.default_rng(seed))
    t_nominal = time.perf_counter() - t
    # one estimator and one sample set for every candidate (common random numbers)
    judge = Objective(model, np.random.default_rng(seed + 99), n_samples=4096, sampler="laplace")
    X = np.concatenate([np.stack([r.x for r in results]), nominal])
    est = judge(X)
    tz = [ik.predicted_precision(model, "task", x, np.random.default_rng(seed + 7), 10000) for x in X]
    return {"results": results, "nominal": nominal, "log_posterior": est.log_value, "log_se": est.log_se,
            "precision": tz, "t_nominal": t_nominal, "runs": runs, "scene": scene}


def print_ik_benchmark(b):
    """Print the IK tables."""
    runs, res = b["runs"], b["results"]
    lp, se, prec = b["log_posterior"], b["log_se"], b["precision"]
    times = [r.result.solve_seconds for r in res]
    print(f"4. Two-arm IK example (paper section 6): {runs} solves (seeds 0..{runs - 1})")
    print(f"   median solve time {statistics.median(times):.2f} s (min {min(times):.2f}, max {max(times):.2f}; "
          f"target <= 3 s; paper 13 s on a PowerPC G3/400)")
    print(f"   {'solution':<14}{'log posterior':>16}{'tz std mm':>11}{'rx std':>9}{'ry std':>9}"
          f"{'|tz| nom mm':>12}{'|rx|,|ry| nom':>14}{'L sh-wr m':>10}{'R sh-wr m':>10}{'L sh-face':>10}"
          f"{'R sh-face':>10}{'R tz share':>11}")
    for i, r in enumerate(res):
        e = r.extra
        a = e["arms"]
        nt = e["nominal_task"]
        print(f"   {'MAP seed ' + str(i):<14}{lp[i]:>10.3f} +-{se[i]:.3f}{prec[i]['tz']['std'] * 1e3:>11.3f}"
              f"{prec[i]['rx']['std']:>9.4f}{prec[i]['ry']['std']:>9.4f}{abs(nt['tz']) * 1e3:>12.4f}"
              f"{max(abs(nt['rx']), abs(nt['ry'])):>14.2e}{a['left']['shoulder_to_wrist_m']:>10.3f}"
              f"{a['right']['shoulder_to_wrist_m']:>10.3f}{a['left']['shoulder_to_task_m']:>10.3f}"
              f"{a['right']['shoulder_to_task_m']:>10.3f}{a['right']['tz_variance_share']:>11.2f}")
    nom = range(runs, len(lp))
    nom_tz = [prec[k]["tz"]["std"] for k in nom]
    order = sorted(nom, key=lambda k: -lp[k])
    for rank, k in enumerate(order):
        if rank < 3 or rank == len(order) - 1:
            print(f"   {'nominal #' + str(rank + 1):<14}{lp[k]:>10.3f} +-{se[k]:.3f}{prec[k]['tz']['std'] * 1e3:>11.3f}"
                  f"{prec[k]['rx']['std']:>9.4f}{prec[k]['ry']['std']:>9.4f}")
        elif rank == 3:
            print(f"   {'...':<14}")
    best_nom = max(lp[k] for k in nom)
    med_nom = float(np.median(nom_tz))
    wins = sum(lp[i] > best_nom for i in range(runs))
    halves = sum(prec[i]["tz"]["std"] <= 0.5 * med_nom for i in range(runs))
    print(f"   {len(nom_tz)} nominal IK solutions (scipy least squares from random starts, tz = rx = ry = 0, centres "
          f"coincident, nominal arms; {b['t_nominal']:.1f} s): best log posterior {best_nom:.3f}, median tz std "
          f"{med_nom * 1e3:.2f} mm")
    print(f"   MAP beats every nominal solution in {wins}/{runs} solves; tz std <= half the nominal median in "
          f"{halves}/{runs}")
    coiled = sum(r.extra["arms"]["right"]["shoulder_to_task_m"] < r.extra["arms"]["left"]["shoulder_to_task_m"]
                 for r in res)
    print(f"   right (less accurate) arm the more coiled (shoulder closer to the faces) in {coiled}/{runs} solves")
    from .problems.ik import PAPER_TABLE1
    print("   complexity beside the paper's Table 1:")
    print("   " + complexity_table(res[0].result.complexity, PAPER_TABLE1, statistics.median(times)).replace("\n", "\n   "))


def print_example(runs, contacts):
    """Section 1: the example's median solve time, errors and reported std, beside the LS baseline."""
    times, errs, stds = [], [], []
    for seed in range(runs):
        res, _ = solve_calibration(contacts, seed)
        times.append(res.solve_seconds)
        errs.append((res.x - TRUTH) * SCALE)
        stds.append(res.std * SCALE)
    t = time.perf_counter()
    for _ in range(20):
        ls_x, ls_std = cal.least_squares_fit(contacts)
    ls_t = (time.perf_counter() - t) / 20
    print(f"1. Paper calibration example, {len(contacts)} contacts: {runs} solves (seeds 0..{runs - 1})")
    print(f"   median solve time {statistics.median(times):.3f} s  (min {min(times):.3f}, max {max(times):.3f}; "
          f"target <= 1 s; paper 23 s on a PowerPC G3/400)")
    hdr = "".join(f"{n + ' (' + u + ')':>14}" for n, u in zip(cal.NAMES, SHOW_UNIT))
    print(f"   {'':<26}{hdr}")
    E = np.array(errs)
    S = np.array(stds)
    print(f"   {'Bayes MAP error, median':<26}" + "".join(f"{v:>14.3f}" for v in np.median(E, axis=0)))
    print(f"   {'Bayes MAP |error|, max':<26}" + "".join(f"{v:>14.3f}" for v in np.max(np.abs(E), axis=0)))
    print(f"   {'Bayes reported std':<26}" + "".join(f"{v:>14.3f}" for v in np.median(S, axis=0)))
    print(f"   {'LS fit error':<26}" + "".join(f"{v:>14.3f}" for v in (ls_x - TRUTH) * SCALE))
    print(f"   {'LS fit reported std':<26}" + "".join(f"{v:>14.3f}" for v in ls_std * SCALE))
    print(f"   LS fit time {ls_t * 1e3:.1f} ms (scipy least_squares, nominal arm, point-to-plane distances)\n")


def print_scaling(counts):
    """Section 2: one child process per contact count (its peak RSS is that of one solve)."""
    print("2. Scaling with the number of contacts (synthetic, same protocol; one child process each)")
    print(f"   {'contacts':>9}{'solve s':>10}{'s/contact':>11}{'peak RSS MB':>13}{'max pos err mm':>16}"
          f"{'alpha err mrad':>16}{'std x mm':>10}{'ESS@MAP':>9}")
    for k in counts:
        out = subprocess.run([sys.executable, "-m", "bayes_cad_ros", "bench", "--child", str(k)],
                             capture_output=True, text=True, env=os.environ.copy())
        if out.returncode != 0:
            print(f"   {k:>9}  failed: {out.stderr.strip().splitlines()[-1] if out.stderr else out.returncode}")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"   {k:>9}{r['solve_seconds']:>10.2f}{r['solve_seconds'] / k:>11.4f}{r['peak_rss_mb']:>13.0f}"
              f"{r['max_pos_err_mm']:>16.3f}{r['alpha_err_mrad']:>16.3f}{r['std_x_mm']:>10.3f}{r['ess_at_map']:>9.0f}")
    print()


def print_coverage(sessions, contact_counts):
    """Section 3: interval coverage over simulated sessions, beside the LS intervals."""
    print("3. Honest uncertainty: joint zeros drawn once per session from their prior, random half-Gaussian distances")
    for k in contact_counts:
        rows = coverage_sessions(sessions, k)
        inside = np.array([r["inside"] for r in rows])
        ls_inside = np.array([r["ls_inside"] for r in rows])
        pe = np.array([r["pos_err_mm"] for r in rows])
        lpe = np.array([r["ls_pos_err_mm"] for r in rows])
        print(f"   {k} contacts, {len(rows)} sessions: 95% intervals contain the truth for "
              f"{inside.mean() * 100:.1f}% of parameters (LS +-1.96 s.e.: {ls_inside.mean() * 100:.1f}%); "
              f"mean position error Bayes {pe.mean():.2f} mm, LS {lpe.mean():.2f} mm; "
              f"median solve {np.median([r['seconds'] for r in rows]):.2f} s")


def print_selfcal(n_arms, seed=0):
    """Section 5: robot self-calibration on simulated arms (issue 11), ``benchmarks/selfcal.py`` in a child process.

    A child, as the scaling rows: that module imports this one's host reference workload.
    """
    print(f"5. Robot self-calibration (issue 11): {n_arms} simulated arms; Bayes beside plain least squares from the "
          "nominal model", flush=True)
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros.benchmarks.selfcal", "--arms", str(n_arms), "--seed",
                          str(seed)], env=os.environ.copy())
    if out.returncode != 0:
        print(f"   failed (exit status {out.returncode})")


def print_suggest(n_arms, floor_arms):
    """Where to touch next (issue 14): ``benchmarks/suggest.py`` (box) and ``suggest_selfcal.py``, child processes."""
    status = 0
    for title, module, extra in (
            ("Box calibration, closed loop: suggested vs the paper's plan vs random (5 -> 10 touches); floors against "
             "100-touch sessions; time per suggestion", "suggest", ["--floor-arms", str(floor_arms)]),
            ("Self-calibration: touches to 0.2 mm RMS held-out tip error, suggested vs random", "suggest_selfcal", [])):
        print(f"\n{title}", flush=True)
        out = subprocess.run([sys.executable, "-m", f"bayes_cad_ros.benchmarks.{module}", "--arms", str(n_arms), *extra],
                             env=os.environ.copy())
        if out.returncode != 0:
            print(f"   failed (exit status {out.returncode})")
            status = 1
    return status


def print_design(pairs, grid=15, full_graph=0):
    """Workcell design (issue 12): ``benchmarks/design.py`` in a child process (1/2-worker A/B, accuracy)."""
    print(f"Workcell design (issue 12): {pairs} interleaved 1-/2-worker pairs of full designs, grid {grid}", flush=True)
    out = subprocess.run([sys.executable, "-m", "bayes_cad_ros.benchmarks.design", "--pairs", str(pairs), "--grid",
                          str(grid), "--full-graph", str(full_graph)], env=os.environ.copy())
    if out.returncode != 0:
        print(f"   failed (exit status {out.returncode})")


def main(args):
    """``bayes-cad bench``."""
    if args.child:
        print(json.dumps(scaling_child(int(args.child))))
        return 0
    if getattr(args, "suggest", False):
        return print_suggest(args.suggest_arms, args.suggest_floor_arms)
    if getattr(args, "design", False):         # the design section alone (it takes minutes)
        print_design(args.design_pairs, args.design_grid, args.design_full_graph)
        return 0
    from .resources import find
    contacts = load_contacts_yaml(find("msg_examples/paper_contacts.yaml"))
    print(f"bayes_cad_ros benchmark  (machine: {os.cpu_count()} cores, python {sys.version.split()[0]}; "
          f"host reference workload {host_reference_ms():.1f} ms: compare it when comparing times)\n")
    if args.runs:                               # --runs 0: the other sections only
        print_example(args.runs, contacts)
    if args.scaling:
        print_scaling([int(c) for c in args.scaling.split(",") if c])
    if args.ik:
        print_ik_benchmark(ik_benchmark(args.ik))
        print()
    if args.coverage:
        print_coverage(args.coverage, [int(c) for c in args.coverage_contacts.split(",") if c])
    if getattr(args, "engine", False):          # the engine sections (benchmarks/engine.py)
        from .benchmarks import engine
        engine.main(args)
    if getattr(args, "selfcal", 0):
        print()
        print_selfcal(args.selfcal)
    print(f"\nhost reference workload at the end: {host_reference_ms():.1f} ms")
    return 0
