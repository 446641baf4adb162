"""Benchmark of the workcell design (wheel mounting): time, 1 -> 2 worker speed-up, accuracy ratios.

Not a test: it prints what it measured.  ``bayes-cad bench --design`` runs it in a child
process; alone: ``python -m bayes_cad_ros.benchmarks.design [--pairs 2] [--grid 15] [--full-graph 2]``.
Every design goes through the library's entry point, :func:`bayes_cad_ros.api.design_scene`,
on the shipped scene ``config/scenes/wheel_mounting_design.yaml``.

* **Speed**: full designs with a 1-worker and a 2-worker ``LocalCluster``, interleaved
  (1, 2, 1, 2, ...) so that a change of the host's load hits both alike; each row
  gives the host's load averages before and after (other jobs share the cores) and the
  CPU seconds of this process and of the workers (the work done, whatever share of the
  cores the other jobs left).  The time includes starting and closing the cluster.
  Speed-up = median(1-worker) / median(2-worker).
* **Accuracy**: worst-bolt 95 % tool position error of the chosen placement, the
  manipulability placement and the person's choice (same evaluator), their ratios, the
  heat map's agreement, the nominal check.
* **Strategy** (``--full-graph K``): the engine's own solver on the whole 33-unknown graph
  (GA with nominal repair, refinement) for K seeds, against the nested answer, both judged
  by one Objective with common random numbers.
"""

import argparse
import itertools
import os
import resource
import statistics
import time

import numpy as np

from ..api import design_scene, load_design
from ..core.objective import Objective
from ..core.solver import SolverOptions, solve
from ..distributed import CandidatePool
from ..core.poses import invert
from ..problems import design as D
from ..problems import placement as pl
from ..resources import find


STAGES = ("pool_start", "heat_map", "optimiser", "finalists_polish_judge")


def _load():
    return tuple(round(v, 2) for v in os.getloadavg())


def _cpu_seconds():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed_design(scene, workers, grid=15, seed=0, options=None):
    """One full design on a fresh LocalCluster of ``workers`` (0: in-process).

    Returns (seconds, result, (load before, load after), cpu) where ``cpu`` holds the CPU
    seconds of this process and of the workers during the design: the work, whatever
    share of the cores the host's other jobs leave.
    """
    before, cpu0 = _load(), _cpu_seconds()
    t = time.perf_counter()
    pool = CandidatePool(workers)
    started = time.perf_counter() - t
    try:
        res = design_scene(scene, options, grid=grid, seed=seed, pool=pool)
        res["timings"]["pool_start"] = started
        workers_cpu = sum(pool.client.run(_cpu_seconds).values()) if pool.client is not None else 0.0
    finally:
        pool.close()
    sec = time.perf_counter() - t
    return sec, res, (before, _load()), {"main": _cpu_seconds() - cpu0, "workers": workers_cpu}


def speed(scene, pairs=2, grid=15, seed=0, options=None):
    """Interleaved 1- and 2-worker designs (1, 2, 1, 2, ...); returns a dict with every run and the medians."""
    order = [1, 2] * pairs
    runs, docs = [], {}
    for w in order:
        sec, res, (before, after), cpu = timed_design(scene, w, grid, seed, options)
        runs.append({"workers": w, "seconds": sec, "load_before": before, "load_after": after,
                     "cpu_main": cpu["main"], "cpu_workers": cpu["workers"], "stages": dict(res["timings"])})
        doc = res.as_dict()
        doc.pop("timings")
        doc.pop("pool")
        doc.pop("scene", None)
        docs.setdefault(w, doc)
        same = docs[w] == doc
        if not same:
            runs[-1]["differs"] = True
    t1 = [r["seconds"] for r in runs if r["workers"] == 1]
    t2 = [r["seconds"] for r in runs if r["workers"] == 2]
    return {"runs": runs, "median_1": statistics.median(t1), "median_2": statistics.median(t2),
            "speedup": statistics.median(t1) / statistics.median(t2),
            "same_answer": docs.get(1) == docs.get(2) and not any(r.get("differs") for r in runs),
            "result": res}


def full_graph(problem, seeds=(0, 1), nested=None, judge_samples=4096):
    """Solve the whole graph with the engine for each seed; judge it beside the nested answer ``nested`` (x)."""
    rows = []
    model = problem.model()
    for s in seeds:
        t = time.perf_counter()
        res = solve(problem.graph(), SolverOptions(seed=int(s), posterior="off"), problem="design_full_graph")
        rows.append({"seed": int(s), "seconds": time.perf_counter() - t, "x": res.x})
    X = np.stack([r["x"] for r in rows] + ([nested] if nested is not None else []))
    est = Objective(model, np.random.default_rng(12345), n_samples=judge_samples, sampler="laplace",
                    arc_model=False)(X, 0.0)
    for i, r in enumerate(rows):
        err = D.tool_errors(problem, r["x"], np.random.default_rng(7), 10000)
        p, _ = problem.split(r["x"])
        r.update(log_g=float(est.log_value[i]), log_g_se=float(est.log_se[i]), worst_error_95=float(err["q95"].max()),
                 placement=p.tolist(), nominal_position=float(err["nominal_position"].max()))
        del r["x"]
    out = {"rows": rows}
    if nested is not None:
        out["nested_log_g"], out["nested_log_g_se"] = float(est.log_value[-1]), float(est.log_se[-1])
    return out


def _judge(problem, X, n=4096, seed=2):
    """Estimate log G of many unknowns vectors on one sample set (common random numbers)."""
    return Objective(problem.model(), np.random.default_rng(seed), n_samples=n, sampler="laplace",
                     arc_model=False)(np.stack(X), 0.0)


def off_nominal(problem, x, steps=(1e-5, 1e-4, 1e-3), directions=10, seed=1):
    """Change of log G when the joints leave the nominal solution by ``step`` rad in random directions.

    Checks the inner problem's premise: the most probable joints are the nominal IK
    solution (every change negative, or within noise for the smallest step).
    """
    _, iq = problem.layout()
    rng = np.random.default_rng(seed)
    X = [x]
    for eps in steps:
        for _ in range(directions):
            d = np.zeros_like(x)
            d[iq[:, :5].ravel()] = rng.standard_normal(iq[:, :5].size)
            X.append(x + eps * d / np.linalg.norm(d))
    v = _judge(problem, X).log_value
    return [{"step_rad": eps, "max_change": float(np.max(v[1 + k * directions:1 + (k + 1) * directions] - v[0])),
             "min_change": float(np.min(v[1 + k * directions:1 + (k + 1) * directions] - v[0]))}
            for k, eps in enumerate(steps)]


def branch_mixing(problem, x):
    """Every per-target elbow mix at the placement of ``x`` (its shoulder and yaw), judged jointly.

    Checks that a consistent arm configuration is the joint objective's best: returns
    the best mix, its log G and the consistent sets' values.
    """
    place, joints = problem.split(x)
    base = pl.placement_matrix(*place)
    q, reach = pl.closed_form_ik(problem.arm, invert(base)[None] @ problem.target_matrices())      # (B, 8, 6)
    shoulder = 1 if any(pl.BRANCH_LABELS[k][0] == 1 and np.allclose(q[0, k, :5], joints[0, :5]) for k in range(8)) else -1
    combos, X = [], []
    for elbows in itertools.product((1, -1), repeat=len(problem.targets)):
        Q = []
        for b, e in enumerate(elbows):
            opts = [q[b, pl.BRANCH_LABELS.index((shoulder, e, f))] for f in (1, -1)]
            opts = [o for o, f in zip(opts, (1, -1)) if reach[b, pl.BRANCH_LABELS.index((shoulder, e, f))]
                    and pl.limit_margin(problem.arm, o) >= 0]
            if not opts:
                break
            Q.append(max(opts, key=lambda o: pl.limit_margin(problem.arm, o)))
        if len(Q) == len(problem.targets):
            combos.append(elbows)
            X.append(problem.x_vector(place, np.array(Q)))
    est = _judge(problem, X)
    k = int(np.argmax(est.log_value))
    return {"mixes": len(combos), "best": list(combos[k]), "best_log_g": float(est.log_value[k]),
            "best_se": float(est.log_se[k]), "consistent": {str(c[0]): float(v) for c, v in zip(combos, est.log_value)
                                                            if len(set(c)) == 1}}


def report(sp, fg=None, checks=None):
    """Format the tables."""
    res = sp["result"]
    lines = ["Workcell design (wheel mounting, paper Figure 5)", "",
             f"{'run':>4}{'workers':>9}{'seconds':>10}{'CPU s main':>12}{'CPU s workers':>15}"
             f"{'start':>7}{'map':>7}{'optim':>7}{'final':>7}   load before -> after (1, 5, 15 min)"]
    for i, r in enumerate(sp["runs"]):
        st = r["stages"]
        lines.append(f"{i + 1:>4}{r['workers']:>9}{r['seconds']:>10.1f}{r['cpu_main']:>12.1f}{r['cpu_workers']:>15.1f}"
                     + "".join(f"{st.get(k, float('nan')):7.1f}" for k in STAGES)
                     + f"   {r['load_before']} -> {r['load_after']}")
    lines.append("stages (s): cluster start, heat map, optimiser, finalists + polish + comparisons + judging")
    lines += ["", f"median full design: 1 worker {sp['median_1']:.1f} s, 2 workers {sp['median_2']:.1f} s "
              f"(goal <= 60 s); speed-up 1 -> 2 workers {sp['speedup']:.2f}x (goal >= 1.6x); "
              f"same answer with 1 and 2 workers: {sp['same_answer']}", ""]
    lines.append(f"{'placement':<16}{'base_x':>8}{'base_y':>8}{'yaw':>8}{'log G':>9}{'+-':>6}"
                 f"{'worst bolt':>12}{'95% error mm':>14}{'+- mm':>8}")
    for name in ("chosen", "manipulability", "person"):
        s = res[name]
        p, w = s["placement"], s["worst"]
        lines.append(f"{name:<16}{p['base_x']:>8.3f}{p['base_y']:>8.3f}{p['base_yaw']:>8.3f}{s['log_g']:>9.2f}"
                     f"{s['log_g_se']:>6.2f}{w['target']:>12}{w['error_95_m'] * 1e3:>14.2f}{w['error_95_se_m'] * 1e3:>8.2f}")
    r, a = res["ratios"], res["acceptance"]
    lines += ["", f"ratios: chosen/manipulability {r['chosen/manipulability']:.3f} (compass <= 0.7), "
              f"chosen/person {r['chosen/person']:.3f}",
              f"lower by more than the s.e.: manipulability {a['lower_than_manipulability']['holds']}, "
              f"person {a['lower_than_person']['holds']}; heat map agrees: {a['heat_map_agrees']} "
              f"({res['agreement']}); nominal and within limits: {a['nominal_and_within_limits']}",
              f"yaw interval {np.round(res['placement']['yaw_interval'], 3).tolist()} rad, "
              f"log G change over it {res['yaw_check']['max_change']:.1e}"]
    if checks is not None:
        lines += ["", "Inner problem checks at the chosen placement (common random numbers, N = 4096):"]
        for row in checks["off_nominal"]:
            lines.append(f"  joints {row['step_rad']:.0e} rad off the nominal IK: log G change "
                         f"[{row['min_change']:.2e}, {row['max_change']:.2e}]")
        m = checks["mixing"]
        lines.append(f"  {m['mixes']} per-bolt elbow mixes: best {m['best']} log G {m['best_log_g']:.3f} "
                     f"+- {m['best_se']:.3f}; consistent sets {m['consistent']}")
    if fg is not None:
        lines += ["", "Strategy: the engine's solver on the whole 33-unknown graph vs the nested answer "
                  f"(judge: common random numbers; nested log G {fg.get('nested_log_g', float('nan')):.2f} "
                  f"+- {fg.get('nested_log_g_se', float('nan')):.2f})"]
        for row in fg["rows"]:
            lines.append(f"  seed {row['seed']}: {row['seconds']:.1f} s, log G {row['log_g']:.2f} +- {row['log_g_se']:.2f}, "
                         f"worst 95% error {row['worst_error_95'] * 1e3:.2f} mm, placement "
                         f"{np.round(row['placement'], 3).tolist()}")
    return "\n".join(lines)


def main(argv=None):
    """Command line: print the design benchmark."""
    ap = argparse.ArgumentParser(prog="python -m bayes_cad_ros.benchmarks.design")
    ap.add_argument("--pairs", type=int, default=2, help="1-worker/2-worker pairs of full designs")
    ap.add_argument("--grid", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--full-graph", type=int, default=0, help="seeds of the whole-graph engine solve to compare")
    a = ap.parse_args(argv)
    scene = load_design(find("config/scenes/wheel_mounting_design.yaml"))
    problem = scene.problem
    sp = speed(scene, a.pairs, a.grid, a.seed)
    chosen = sp["result"].chosen
    x = problem.x_vector([chosen["placement"][n] for n in D.PLACEMENT],
                         [list(chosen["joints"][t].values()) for t in problem.target_names])
    checks = {"off_nominal": off_nominal(problem, x), "mixing": branch_mixing(problem, x)}
    fg = full_graph(problem, range(a.full_graph), nested=x) if a.full_graph else None
    print(report(sp, fg, checks))


if __name__ == "__main__":
    main()
