"""Where to touch next on the self-calibration scene (issue 14); a measurement, not a test.

Criterion: the touches needed to reach 0.2 mm RMS held-out tip error, suggested against
random reachable touches, median over simulated arms.  Per arm (:mod:`.sim_selfcal`,
independent of the solver: true joint zeros, tool, a2, d4 from their priors, sphere
centres off by N(0, 0.05 mm); 60 held-out poses in the working volume):

* start: 4 touches, one per sphere (random cap points, :func:`.sim_selfcal.touch`);
* **suggested**: ``api.suggest_scene`` (target ``tcp_error``: the predicted RMS tip error
  over the scene's ``tcp_error_map`` volume) -> the touch simulated from the suggestion's
  stand-off with the true arm, the controller believing the nominal one
  (:func:`.sim_touch.touch_sphere`) -> add, until the held-out error is <= 0.2 mm;
* **random**: the same start, then touches drawn uniformly from the reachable, landing-safe
  candidates of the first suggestion (tilts up to the scene's 40 deg), simulated the same way.

Cost bound: the intermediate steps use a **linearised update** -- the MAP of the Laplace
approximation (Gaussian priors on the unknowns and on the free sphere centres, the contact
law's 0.05 mm; scipy least squares from the previous MAP) instead of the full Monte Carlo
solve; the count reached is then **confirmed with a full solve** (``api.solve_scene``),
whose held-out error is reported beside it.

Run: ``python -m bayes_cad_ros.benchmarks.suggest_selfcal [--arms 10] [--max-touches 60] [--no-confirm]``.
"""

import argparse
import statistics
import sys
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
from scipy.optimize import least_squares

from ..api import solve_scene, suggest_scene
from ..problems import self_calibration as sc
from ..problems.contacts import Contact
from ..resources import find
from ..scene.loader import load_scene
from . import sim_selfcal as simsc
from . import sim_touch as sim

TARGET_MM = 0.2
CRITERION: dict = {}                 # --criterion: instead of the scene's suggest.criterion
JOINTS = ["j1", "j2", "j3", "j4", "j5", "j6"]


def scene():
    """Load the shipped self-calibration scene, config/scenes/rx90_self_calibration.yaml."""
    return load_scene(find("config/scenes/rx90_self_calibration.yaml"))


class Laplace:
    """The linearised update: MAP of (unknowns, sphere centres) under Gaussian priors and the contacts."""

    def __init__(self, sc_scene):
        self.names = [u.name for u in sc_scene.all_unknowns]
        self.mu = np.array([float(u.prior.moments()[0]) for u in sc_scene.all_unknowns])
        self.sd = np.sqrt([float(u.prior.moments()[1]) for u in sc_scene.all_unknowns])
        self.free = [f.name for f in sc_scene.free]
        self.mu_l = np.array([float(f.prior.moments()[0]) for f in sc_scene.free])
        self.sd_l = np.sqrt([float(f.prior.moments()[1]) for f in sc_scene.free])
        law = sc_scene.measurements.laws["distance"]
        self.sigma = float(np.sqrt(law.moments()[1]))
        self.radius = {k: float(e.radius.const) for k, e in sc_scene.entities.items()}
        self.arm = sc_scene.robots["arm"].chain

    def fit(self, contacts, x0=None):
        """Return a posterior-like result (names, x, std, success) of the Laplace MAP."""
        q = np.array([c.reading(JOINTS) for c in contacts])
        cols = np.array([[self.free.index(f"{c.face}_{a}") for a in "xyz"] for c in contacts])   # (K, 3)
        r = np.array([self.radius[c.face] for c in contacts])
        dx = len(self.names)

        def res(z):
            x, centres = z[:dx], z[dx:][cols]
            tips = sc.predict_tips(self.arm, self.names, x, q)
            d = np.linalg.norm(tips - centres, axis=-1) - r
            return np.concatenate([d / self.sigma, (x - self.mu) / self.sd, (z[dx:] - self.mu_l) / self.sd_l])
        z0 = np.concatenate([self.mu if x0 is None else x0, self.mu_l])
        sol = least_squares(res, z0, x_scale=np.concatenate([self.sd, self.sd_l]), xtol=1e-12, ftol=1e-12)
        cov = np.linalg.pinv(sol.jac.T @ sol.jac)
        std = np.sqrt(np.maximum(np.diag(cov)[:dx], 0.0))
        return SimpleNamespace(names=list(self.names), x=sol.x[:dx], std=std, success=True, message="", samples=None)


def rms_mm(x, case):
    """RMS held-out tip error (mm) of the model at unknowns x."""
    err = sc.predict_tips(sc.calibration_arm(), list(sc.NAMES), x, case["q_held"]) - case["tips_held"]
    return 1e3 * float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def simulate(seed):
    """One simulated arm: truth, the 4 starting contacts, held-out readings and true tips."""
    rng = np.random.default_rng(seed)
    truth = simsc.draw_arm(rng)
    start = [Contact(name, list(JOINTS), simsc.touch(truth, name, rng)[0], float(k))
             for k, name in enumerate(simsc.SPHERES)]
    q, tips = simsc.held_out(truth, rng, n=60)
    return {"seed": seed, "truth": truth, "start": start, "q_held": q, "tips_held": tips,
            "true_arm": sim.TipArm(truth), "controller": sim.TipArm(simsc.nominal_arm())}


def touch(case, sphere, q_standoff, max_travel, rng, stamp):
    """Simulate one touch on ``sphere`` from a stand-off; returns a Contact or None (missed)."""
    t = sim.touch_sphere(case["true_arm"], case["truth"].centres[sphere], simsc.RADIUS, q_standoff, rng,
                         case["controller"], max_travel=max_travel)
    return Contact(sphere, list(JOINTS), np.asarray(t.q, dtype=float), float(stamp)) if t.ok else None


def suggested_run(case, sc_scene, lap, rng, max_touches, log):
    """Suggest -> touch -> linearised update until the held-out error <= 0.2 mm; returns the record."""
    contacts, fit = list(case["start"]), lap.fit(case["start"])
    rec = {"seconds": [], "candidates": [], "missed": 0, "first": None, "errors": [rms_mm(fit.x, case)]}
    spec = replace(sc_scene.suggest, n=3, target_std=None, criterion=CRITERION.get("name", sc_scene.suggest.criterion))
    while rec["errors"][-1] > TARGET_MM and len(contacts) < max_touches:
        out = suggest_scene(sc_scene, contacts, posterior=fit, spec=spec, seed=int(rng.integers(2 ** 31)))
        if not out.success:
            raise RuntimeError(f"suggest failed: {out.message}")
        rec["first"] = rec["first"] or out
        rec["seconds"].append(out.seconds)
        rec["candidates"].append(out.counts.get("on_artefact", 0))
        c = None
        for s in out.suggestions:           # the next one if a touch misses
            c = touch(case, s.artefact, s.q_standoff, s.max_travel, rng, len(contacts))
            if c is not None:
                break
            rec["missed"] += 1
        if c is None:
            raise RuntimeError("three suggested touches in a row missed their sphere")
        contacts.append(c)
        fit = lap.fit(contacts, fit.x)
        rec["errors"].append(rms_mm(fit.x, case))
    rec["contacts"], rec["touches"] = contacts, len(contacts)
    return rec


def random_run(case, cand, lap, rng, max_touches):
    """Uniformly drawn reachable candidates, simulated and added until the held-out error <= 0.2 mm."""
    contacts, fit = list(case["start"]), lap.fit(case["start"])
    errors, missed = [rms_mm(fit.x, case)], 0
    names = cand.names()
    while errors[-1] > TARGET_MM and len(contacts) < max_touches:
        k = int(rng.integers(len(cand)))
        c = touch(case, names[k], cand.q_standoff[k], cand.max_travel[k], rng, len(contacts))
        if c is None:
            missed += 1
            continue
        contacts.append(c)
        fit = lap.fit(contacts, fit.x)
        errors.append(rms_mm(fit.x, case))
    return {"contacts": contacts, "touches": len(contacts), "errors": errors, "missed": missed}


def confirm(sc_scene, contacts, seed):
    """Held-out error (mm) of the full solve's MAP on ``contacts``, and its seconds."""
    t = time.perf_counter()
    out = solve_scene(sc_scene, contacts, replace(sc_scene.solver, seed=seed))
    return out.result.x, time.perf_counter() - t


def run_arm(i, args, sc_scene, lap, log):
    """One simulated arm: suggested and random touches to 0.2 mm; optionally confirmed by full solves."""
    case = simulate(20_000 + i)
    rng = np.random.default_rng(7000 + i)
    s = suggested_run(case, sc_scene, lap, rng, args.max_touches, log)
    r = random_run(case, s["first"].candidates, lap, rng, args.max_touches)
    row = {"arm": i, "suggested": s["touches"], "random": r["touches"], "start_mm": s["errors"][0],
           "suggested_mm": s["errors"][-1], "random_mm": r["errors"][-1], "suggest_seconds": s["seconds"],
           "candidates": s["candidates"], "missed": s["missed"] + r["missed"],
           "reached": [s["errors"][-1] <= TARGET_MM, r["errors"][-1] <= TARGET_MM]}
    text = (f"   arm {i}: start {s['errors'][0]:.2f} mm; suggested {s['touches']:>3} touches -> {s['errors'][-1]:.3f} mm"
            f", random {r['touches']:>3} -> {r['errors'][-1]:.3f} mm")
    if args.confirm:
        xs, ts = confirm(sc_scene, s["contacts"], i)
        xr, tr = confirm(sc_scene, r["contacts"], i)
        row.update(full_suggested_mm=rms_mm(xs, case), full_random_mm=rms_mm(xr, case), full_seconds=[ts, tr])
        text += (f"; full solve: {row['full_suggested_mm']:.3f} / {row['full_random_mm']:.3f} mm "
                 f"({ts:.0f} s, {tr:.0f} s)")
    log(text)
    return row


def report(rows, args, log):
    """Print the medians, the ratio and the time per suggestion."""
    sug = np.array([r["suggested"] for r in rows])
    ran = np.array([r["random"] for r in rows])
    censored = sum(not r["reached"][1] for r in rows) + sum(not r["reached"][0] for r in rows)
    ms, mr = float(np.median(sug)), float(np.median(ran))
    log(f"\ntouches to {TARGET_MM} mm RMS held-out tip error over {len(rows)} arms (from 4 touches, one per sphere):")
    log(f"   suggested: median {ms:.1f} [{np.percentile(sug, 25):.0f}-{np.percentile(sug, 75):.0f}]   "
        f"random reachable: median {mr:.1f} [{np.percentile(ran, 25):.0f}-{np.percentile(ran, 75):.0f}]")
    log(f"   ratio suggested/random {ms / mr:.2f} ({100 * (1 - ms / mr):.0f} % fewer touches; goal >= 30 %); "
        f"per-arm ratio median {np.median(sug / ran):.2f}; runs not reaching it within {args.max_touches} touches "
        f"(counted at {args.max_touches}): {censored}")
    if args.confirm:
        fs = [r["full_suggested_mm"] for r in rows]
        fr = [r["full_random_mm"] for r in rows]
        log(f"   confirmed by the full solve at those counts: held-out error median {np.median(fs):.3f} mm (suggested), "
            f"{np.median(fr):.3f} mm (random)")
    secs = [t for r in rows for t in r["suggest_seconds"]]
    cands = [c for r in rows for c in r["candidates"]]
    log(f"   intermediate steps: linearised update (Laplace MAP, scipy least squares); time per suggestion median "
        f"{statistics.median(secs):.2f} s, max {max(secs):.2f} s for median {statistics.median(cands):.0f} candidates")
    return {"suggested_median": ms, "random_median": mr, "ratio": ms / mr}


def main(argv=None):
    """Run the self-calibration criterion and print it."""
    ap = argparse.ArgumentParser(prog="python -m bayes_cad_ros.benchmarks.suggest_selfcal",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--arms", type=int, default=10)
    ap.add_argument("--max-touches", type=int, default=60)
    ap.add_argument("--no-confirm", dest="confirm", action="store_false", help="skip the confirming full solves")
    ap.add_argument("--criterion", choices=("excess", "std", "information"), help="default: the scene's")
    ap.add_argument("--first-arm", type=int, default=0, help="simulate arms first-arm, first-arm + 1, ...")
    args = ap.parse_args(argv)
    if args.criterion:
        CRITERION["name"] = args.criterion

    def log(text):
        print(text, flush=True)
    sc_scene = scene()
    lap = Laplace(sc_scene)
    log(f"self-calibration: touches to {TARGET_MM} mm RMS held-out tip error, suggested (target tcp_error) vs random "
        f"reachable touches; {args.arms} arms; criterion {CRITERION.get('name', sc_scene.suggest.criterion)}")
    rows = [run_arm(i, args, sc_scene, lap, log) for i in range(args.first_arm, args.first_arm + args.arms)]
    report(rows, args, log)
    return 0


if __name__ == "__main__":
    sys.exit(main())
