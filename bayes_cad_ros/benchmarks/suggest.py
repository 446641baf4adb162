"""Where to touch next, in closed loop on the paper's box (issue 14); a measurement, not a test.

For each simulated arm (joint zeros drawn from their prior, N(0, 0.01 rad) each):

* start: 5 touches, one per face (the first of each pair of the paper's plan);
* **suggested**: suggest -> touch at the suggestion with the true arm
  (:mod:`.sim_touch`) -> add -> solve, up to 10 touches;
* **paper plan**: the paper's fixed 2-per-face plan (the same first 5 touches, then the
  other 5 of the plan);
* **random**: the first 5, then 5 touches drawn uniformly from the reachable candidates;
* **floors** (first ``--floor-arms`` arms): after the 10 suggested touches, 90 more from
  one greedy plan of 90 suggestions, solved at 100; the reported stds are compared with
  the floors the stop rule predicted at 10 touches.

Run: ``python -m bayes_cad_ros.benchmarks.suggest [--arms 10] [--floor-arms 3] [--json OUT]``.
"""

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

from ..api import suggest_scene
from ..core.solver import SolverOptions, solve
from ..problems import calibration as cal
from ..problems import candidates as cd
from ..problems import suggest as sg
from ..problems.contacts import Contact
from ..resources import find
from ..scene.loader import load_scene
from ..scene.specs import SuggestSpec
from . import sim_touch as sim

NAMES = list(cal.NAMES)
SHOW = np.array([1e3] * 6)            # m -> mm, rad -> mrad
START = (0, 2, 4, 6, 8)               # the first touch of each face in the paper's plan
REST = (1, 3, 5, 7, 9)


# ---------------------------------------------------------------------- touches
def plan_candidates(problem, x, indices):
    """Candidates at the paper plan's touches ``indices`` (face point, 45 deg down on the sides)."""
    arts = cd.touchable_artefacts(problem.graph, problem.setup.artefacts)
    model = cd.frame_model(problem.graph, [a.name for a in arts])
    poses = cd.frame_poses(model, [a.name for a in arts], np.asarray(x)[None])[:, 0, 0]
    names = [a.name for a in arts]
    rows = {k: [] for k in ("artefact", "point", "normal", "axis", "tilt", "local")}
    for k in indices:
        i = names.index(cal.PAPER_FACES[k])
        T = poses[i]
        local = np.array([*cal.PAPER_POINTS[k], 0.0])
        n = T[:3, 2]
        a = cal.probe_axis(cal.PAPER_FACES[k], n)
        for key, v in (("artefact", i), ("point", T[:3, :3] @ local + T[:3, 3]), ("normal", n), ("axis", a),
                       ("tilt", float(np.arccos(np.clip(-a @ n, -1, 1)))), ("local", local)):
            rows[key].append(v)
    cand = cd.Candidates(artefacts=arts, **{k: np.array(v) for k, v in rows.items()})
    arm = problem.setup.arm
    # the configurations of the shipped paper contacts (problems/calibration.py's probe IK)
    cand.q_contact = np.array([cal.solve_probe_ik(arm, p, a) for p, a in zip(cand.point, cand.axis)])
    cand.T_contact = cd.chain_frames(arm, cand.q_contact)[1]
    cand.joint_names = list(arm.joint_names)
    cand.stand_off = np.full(len(cand), problem.setup.options.stand_off)
    cand.q_standoff, ok = cd.standoff_ik(arm, cand, cand.stand_off, problem.setup.options)
    if not ok.all():
        raise RuntimeError("a stand-off of the paper's plan is unreachable by the nominal IK")
    cand.T_standoff = cd.chain_frames(arm, cand.q_standoff)[1]
    return cand


def touch_contact(q_standoff, true_arm, box, rng, stamp, joint_names, max_travel=0.06):
    """Simulate one touch from a stand-off; returns (Contact or None, Touch)."""
    t = sim.touch(true_arm, box, q_standoff, rng, max_travel=max_travel)
    if not t.ok:
        return None, t
    return Contact(t.face, list(joint_names), np.asarray(t.q, dtype=float), float(stamp)), t


def solve_contacts(contacts, seed):
    """Solve the box calibration for the contacts."""
    return solve(cal.build_graph(contacts), SolverOptions(seed=seed), problem="paper_calibration")


# ---------------------------------------------------------------------- one arm
def paper_scene():
    """Return the paper's scene (config/scenes/paper_calibration.yaml; its suggest: block lays out the candidates)."""
    global _SCENE
    if _SCENE is None:
        _SCENE = load_scene(find("config/scenes/paper_calibration.yaml"))
    return _SCENE


_SCENE = None


def scene_suggest(contacts, res, rng, n, target=None):
    """One suggestion through the library's entry point (:func:`~bayes_cad_ros.api.suggest_scene`), from ``res``.

    No ``target_std``: the ranking is not changed by the scene's stop-rule targets.
    """
    scene = paper_scene()
    spec = replace(scene.suggest or SuggestSpec(), n=n, target=tuple(target) if target else "all", target_std=None)
    return suggest_scene(scene, contacts, posterior=res, spec=spec, seed=int(rng.integers(2 ** 31)))


def suggested_session(contacts, res, true_arm, box, rng, seed, n_total, target, log):
    """Run the closed loop from ``contacts`` up to ``n_total`` touches; returns contacts, result, records."""
    contacts = list(contacts)
    rec = {"seconds": [], "candidates": [], "predicted": [], "faces": [], "failed_touches": 0, "first": None}
    while len(contacts) < n_total:
        out = scene_suggest(contacts, res, rng, 3, target)
        if not out.success:
            raise RuntimeError(f"suggest failed: {out.message}")
        rec["seconds"].append(out.seconds)
        rec["candidates"].append(out.counts.get("on_artefact", 0))
        if rec["first"] is None:
            rec["first"] = out
        for s in out.suggestions:           # fall back to the next one if a touch misses
            c, t = touch_contact(s.q_standoff, true_arm, box, rng, len(contacts), s.joint_names, s.max_travel)
            if c is not None:
                break
            rec["failed_touches"] += 1
        if c is None:
            raise RuntimeError("three suggested touches in a row missed the box")
        rec["predicted"].append([s.expected_std[n] for n in NAMES])
        rec["faces"].append(c.face)
        contacts.append(c)
        res = solve_contacts(contacts, seed + len(contacts))
        log(f"      {len(contacts):>3} touches: +{c.face:<4} std " + " ".join(f"{v:6.2f}" for v in res.std * SHOW)
            + f"   (suggest {out.seconds:.2f} s, {out.counts.get('on_artefact', 0)} candidates)")
    return contacts, res, rec


def random_touches(start, cand, true_arm, box, rng, n):
    """Append n touches drawn uniformly from reachable candidates (misses are redrawn)."""
    contacts = list(start)
    order = iter(rng.permutation(len(cand)))
    while len(contacts) < len(start) + n:
        k = next(order)
        c, _ = touch_contact(cand.q_standoff[k], true_arm, box, rng, len(contacts), cand.joint_names,
                             cand.max_travel[k])
        if c is not None:
            contacts.append(c)
    return contacts


def run_arm(i, args, log):
    """One simulated arm: the three strategies at 10 touches, and optionally the 100-touch floor check."""
    rng = np.random.default_rng(1000 + i)
    delta = rng.normal(0.0, cal.ZERO_SIGMA, 6)
    true_arm, box = sim.Arm(delta), sim.Box(cal.TRUTH)
    empty = sg.calibration_problem([])
    truth = np.array([cal.TRUTH[n] for n in NAMES])
    plan = plan_candidates(empty, truth, list(START) + list(REST))
    start = []
    for k in range(5):
        c, t = touch_contact(plan.q_standoff[k], true_arm, box, rng, k, plan.joint_names)
        if c is None:
            raise RuntimeError(f"arm {i}: the paper's touch {START[k]} missed ({t.reason})")
        start.append(c)
    res5 = solve_contacts(start, 100 * i)
    log(f"   arm {i}: joint zeros (mrad) " + " ".join(f"{v * 1e3:6.2f}" for v in delta))
    sug, res_s, rec = suggested_session(start, res5, true_arm, box, rng, 100 * i, 10, args.target, log)
    plan_contacts = list(start)
    for k in range(5, 10):
        c, t = touch_contact(plan.q_standoff[k], true_arm, box, rng, k, plan.joint_names)
        if c is None:
            raise RuntimeError(f"arm {i}: the paper's touch {REST[k - 5]} missed ({t.reason})")
        plan_contacts.append(c)
    res_p = solve_contacts(plan_contacts, 100 * i + 50)
    rand = random_touches(start, rec["first"].candidates, true_arm, box, rng, 5)
    res_r = solve_contacts(rand, 100 * i + 70)
    row = {"arm": i, "delta": delta.tolist(), "std5": res5.std.tolist(), "suggested": res_s.std.tolist(),
           "plan": res_p.std.tolist(), "random": res_r.std.tolist(), "suggested_faces": rec["faces"],
           "suggest_seconds": rec["seconds"], "candidates": rec["candidates"], "predicted": rec["predicted"],
           "failed_touches": rec["failed_touches"],
           "errors": {"suggested": (res_s.x - truth).tolist(), "plan": (res_p.x - truth).tolist(),
                      "random": (res_r.x - truth).tolist()}}
    log("      plan   std " + " ".join(f"{v:6.2f}" for v in res_p.std * SHOW))
    log("      random std " + " ".join(f"{v:6.2f}" for v in res_r.std * SHOW))
    if i < args.floor_arms:
        row["floors"] = floor_check(sug, res_s, true_arm, box, rng, 100 * i + 90, log)
    return row


def floor_check(contacts, res, true_arm, box, rng, seed, log, n_total=100):
    """Check the stop rule's floors at 10 touches against a 100-touch session (90 greedy suggestions)."""
    out = scene_suggest(contacts, res, rng, n_total - len(contacts))
    floors = {e["name"]: e["floor"] for e in out.stop.entries}
    messages = [e["message"] for e in out.stop.entries]
    more, missed = list(contacts), 0
    for s in out.suggestions:
        c, _ = touch_contact(s.q_standoff, true_arm, box, rng, len(more), s.joint_names, s.max_travel)
        if c is None:
            missed += 1
            continue
        more.append(c)
    t = time.perf_counter()
    res100 = solve_contacts(more, seed)
    log(f"      {len(more)} touches ({missed} missed): std " + " ".join(f"{v:6.2f}" for v in res100.std * SHOW)
        + f"  (solve {time.perf_counter() - t:.1f} s)")
    log("      floors at 10:     " + " ".join(f"{floors[n] * 1e3:6.2f}" for n in NAMES))
    truth = np.array([cal.TRUTH[n] for n in NAMES])
    log("      |error| at 100:   " + " ".join(f"{v:6.2f}" for v in np.abs(res100.x - truth) * SHOW))
    return {"floors": [floors[n] for n in NAMES], "std100": res100.std.tolist(), "touches": len(more),
            "error100": (res100.x - truth).tolist(),
            "predicted100": [out.suggestions[-1].expected_std[n] for n in NAMES], "messages": messages,
            "warnings": list(res100.diagnostics.get("warnings", []))}


# ---------------------------------------------------------------------- report
def _q(v):
    """Median and quartiles as text."""
    v = np.asarray(v)
    return f"{np.median(v):6.2f} [{np.percentile(v, 25):5.2f}-{np.percentile(v, 75):5.2f}]"


def report(rows, loads, host, log):
    """Print the tables and the acceptance checks; returns the summary dict."""
    S = {k: np.array([r[k] for r in rows]) * SHOW for k in ("plan", "suggested", "random", "std5")}
    log(f"\nstd at 10 touches over {len(rows)} arms: median [quartiles] (mm; alpha mrad)")
    log(f"   {'':<11}" + "".join(f"{n:>20}" for n in NAMES))
    for k in ("std5", "plan", "suggested", "random"):
        log(f"   {k if k != 'std5' else '5 touches':<11}" + "".join(f"{_q(S[k][:, j]):>20}" for j in range(6)))
    med = {k: np.median(S[k], axis=0) for k in S}
    ratio = med["suggested"] / med["plan"]
    per_arm = S["suggested"] / S["plan"]
    log(f"   {'sugg/plan':<11}" + "".join(f"{v:>20.2f}" for v in ratio) + "   (ratio of medians)")
    log(f"   {'':<11}" + "".join(f"{_q(per_arm[:, j]):>20}" for j in range(6)) + "   (per-arm ratios)")
    log(f"   {'rand/plan':<11}" + "".join(f"{v:>20.2f}" for v in med["random"] / med["plan"]))
    wins = np.mean(S["suggested"][:, 3:] < S["random"][:, 3:], axis=0)
    shape = [3, 4, 5]
    summary = {"ratio_of_medians": ratio.tolist(), "random_over_plan": (med["random"] / med["plan"]).tolist(),
               "shape_ok": bool(np.all(ratio[shape] <= 0.7)), "none_worse": bool(np.all(ratio <= 1.05)),
               "beats_random": bool(np.all(med["suggested"][shape] < med["random"][shape])),
               "wins_vs_random_per_arm": wins.tolist()}
    log(f"   acceptance: sx, sy, sz median <= 0.7x plan: {summary['shape_ok']}; no unknown > 1.05x plan: "
        f"{summary['none_worse']}; suggested beats random (medians of sx, sy, sz): {summary['beats_random']} "
        f"(per-arm wins sx/sy/sz: {', '.join(f'{w:.0%}' for w in wins)})")
    _report_floors(rows, log, summary)
    secs = [s for r in rows for s in r["suggest_seconds"]]
    cands = [c for r in rows for c in r["candidates"]]
    summary.update(suggest_seconds_median=statistics.median(secs), suggest_seconds_max=max(secs),
                   candidates_min=min(cands), candidates_median=statistics.median(cands))
    log(f"\ntime per suggestion (candidate generation + IK + scoring + stop rule): median {statistics.median(secs):.2f} s,"
        f" max {max(secs):.2f} s over {len(secs)} suggestions; candidates scored: median {statistics.median(cands):.0f},"
        f" min {min(cands)}")
    log(f"host: load average {loads[0]} at start, {loads[1]} at end; host reference workload {host[0]:.0f} ms at "
        f"start, {host[1]:.0f} ms at end (bayes-cad bench's; lowest reading on record 64 ms)")
    return summary


def _report_floors(rows, log, summary):
    """Floors predicted at 10 touches against the 100-touch sessions."""
    fr = [r["floors"] for r in rows if "floors" in r]
    if not fr:
        return
    F = np.array([f["floors"] for f in fr]) * SHOW
    H = np.array([f["std100"] for f in fr]) * SHOW
    P = np.array([f["predicted100"] for f in fr]) * SHOW
    log(f"\nfloors (predicted at 10 touches) against {len(fr)} sessions of {fr[0]['touches']} touches (median)")
    log(f"   {'':<22}" + "".join(f"{n:>10}" for n in NAMES))
    E = np.array([f["error100"] for f in fr]) * SHOW
    rms = np.sqrt(np.mean(E ** 2, axis=0))
    for label, M in (("floor at 10 touches", F), ("std at 100 touches", H), ("model predicted at 100", P),
                     ("RMS error at 100", rms[None])):
        log(f"   {label:<22}" + "".join(f"{v:>10.2f}" for v in np.median(M, axis=0)))
    ratio = H / F
    log(f"   {'std100 / floor':<22}" + "".join(f"{v:>10.2f}" for v in np.median(ratio, axis=0))
        + f"   (min over sessions {np.min(ratio):.2f})")
    log("   stop rule at 10 touches (first session): " + " | ".join(fr[0]["messages"][:3]))
    summary["floor_ratio_median"] = np.median(ratio, axis=0).tolist()
    summary["rms_error_100"] = (rms / SHOW).tolist()
    summary["floor_ratio_min"] = float(np.min(ratio))


def main(argv=None):
    """Run the closed-loop benchmark and print its tables."""
    ap = argparse.ArgumentParser(prog="python -m bayes_cad_ros.benchmarks.suggest", description=__doc__.split("\n")[0])
    ap.add_argument("--arms", type=int, default=10)
    ap.add_argument("--floor-arms", type=int, default=3)
    ap.add_argument("--target", default=None, help="comma-separated unknowns (default: all)")
    ap.add_argument("--json", default=None, help="write the per-arm rows and the summary here")
    args = ap.parse_args(argv)
    args.target = args.target.split(",") if args.target else None
    from .common import host_reference_ms

    def log(s):
        print(s, flush=True)
    host0, load0 = host_reference_ms(), os.getloadavg()
    log(f"closed-loop suggestion benchmark: {args.arms} arms, target {args.target or 'all unknowns'}; "
        f"{os.cpu_count()} cores; std columns " + " ".join(NAMES))
    rows = [run_arm(i, args, log) for i in range(args.arms)]
    loads = (f"{load0[0]:.2f}", f"{os.getloadavg()[0]:.2f}")
    summary = report(rows, loads, (host0, host_reference_ms()), log)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"rows": rows, "summary": summary}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
