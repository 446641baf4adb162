"""Self-calibration bench (issue 11): simulated RX90 arms touching four datum spheres.

Per arm (:mod:`.sim_selfcal`, independent of the solver): true joint zeros, probe tip, a2
and d4 drawn from their priors, sphere centres off by N(0, 0.05 mm); 40 contacts (10 per
sphere, stylus tilted up to 40 deg off the normal, random spin, true readings); 60
held-out poses in the working volume with the tool within 60 deg of straight down.
Reported: RMS held-out tip error of the nominal model, the Bayesian MAP and the plain
least-squares fit from the nominal model; whether the fit found the right basin (RMS
below 1 mm: the nominal model is 5-17 mm off, a wrong basin > 10 mm); coverage of the
95 % intervals; zero_j6's std against its prior; the solve time and where it goes.

Run: ``python -m bayes_cad_ros.benchmarks.selfcal --arms 20`` (not a test; a measurement).
"""

import argparse
import statistics
import sys
import time

import numpy as np

from ..problems import self_calibration as sc
from . import sim_selfcal as sim

RIGHT_BASIN_MM = 1.0


def simulate_arm(seed, per_sphere=10, n_held_out=60):
    """Return one simulated arm: truth, contacts, held-out readings and true tips."""
    rng = np.random.default_rng(seed)
    truth = sim.draw_arm(rng)
    contacts = sc.contacts_from_readings(sim.session(truth, rng, per_sphere=per_sphere))
    q, tips = sim.held_out(truth, rng, n=n_held_out)
    return {"seed": seed, "truth": truth, "contacts": contacts, "q_held": q, "tips_held": tips}


def rms_mm(x, q, tips, arm=None):
    """Return the RMS tip error (mm) of the model at unknowns x over held-out readings q."""
    err = sc.predict_tips(arm or sc.calibration_arm(), list(sc.NAMES), x, q) - tips
    return 1e3 * float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def run_arm(case, seed=0, options=None):
    """Solve one simulated arm (Bayesian and least squares); returns a row dict."""
    stamps = {}
    t0 = time.perf_counter()

    def cb(p):
        stamps[p.phase] = time.perf_counter() - t0
    res, _ = sc.solve_self_calibration(case["contacts"], options or sc.default_options(seed), callback=cb,
                                       tcp_grid=None)
    truth = case["truth"].params()
    xt = np.array([truth[n] for n in res.names])
    t = time.perf_counter()
    ls_x, ls_std, _ = sc.least_squares_fit(case["contacts"], names=res.names)
    ls_seconds = time.perf_counter() - t
    q, tips = case["q_held"], case["tips_held"]
    inside = (res.ci95[:, 0] <= xt) & (xt <= res.ci95[:, 1])
    j6 = res.names.index("zero_j6")
    ga_end = stamps.get("augment", stamps.get("anneal", 0.0))
    return {"seed": case["seed"], "nominal_mm": rms_mm(np.array([sc.nominal_values()[n] for n in res.names]), q, tips),
            "bayes_mm": rms_mm(res.x, q, tips), "ls_mm": rms_mm(ls_x, q, tips), "inside": inside.tolist(),
            "z6_ratio": float(res.std[j6] / sc.ZERO_SIGMA), "seconds": float(res.solve_seconds),
            "ga_seconds": ga_end, "refine_seconds": stamps.get("refine", ga_end) - ga_end,
            "posterior_seconds": float(res.solve_seconds) - stamps.get("refine", ga_end),
            "ls_seconds": ls_seconds, "posterior_ess": float(res.diagnostics["posterior_ess"]),
            "log_posterior": float(res.log_posterior), "warnings": list(res.diagnostics["warnings"]),
            "weak": [w["parameters"][0]["name"] for w in res["identifiability"]["weak_directions"]],
            "max_abs_z": float(np.max(np.abs((res.x - xt) / res.std)))}


def selfcal_bench(n_arms=20, seed=0, options=None, per_sphere=10, n_held_out=60, progress=None):
    """Simulate and solve ``n_arms`` arms; returns the rows (one dict per arm)."""
    rows = []
    for k in range(n_arms):
        case = simulate_arm(10_000 * seed + k, per_sphere, n_held_out)
        rows.append(run_arm(case, seed=k, options=options))
        if progress is not None:
            progress(rows[-1])
    return rows


def format_row(r):
    """Return one table line."""
    return (f"   {r['seed']:>5}{r['nominal_mm']:>10.2f}{r['bayes_mm']:>10.3f}{r['ls_mm']:>10.3f}"
            f"{sum(r['inside']):>6}/11{r['z6_ratio']:>9.2f}{r['seconds']:>9.2f}"
            f"   {r['ga_seconds']:>5.1f}/{r['refine_seconds']:>4.1f}/{r['posterior_seconds']:>4.1f}"
            f"{r['posterior_ess']:>8.0f}{r['ls_seconds'] * 1e3:>8.0f}  {','.join(r['weak'])}"
            + ("  WARN " + "; ".join(r["warnings"]) if r["warnings"] else ""))


HEADER = (f"   {'arm':>5}{'nominal':>10}{'Bayes':>10}{'LS':>10}{'in CI':>9}{'z6/prior':>9}{'solve s':>9}"
          f"   {'GA/refine/post s':<16}{'ESS':>6}{'LS ms':>8}  weak")


def summary(rows):
    """Return the acceptance lines of the issue, measured."""
    bayes = np.array([r["bayes_mm"] for r in rows])
    ls = np.array([r["ls_mm"] for r in rows])
    nominal = np.array([r["nominal_mm"] for r in rows])
    inside = np.array([r["inside"] for r in rows])
    z6 = np.array([r["z6_ratio"] for r in rows])
    secs = [r["seconds"] for r in rows]
    parts = {k: statistics.median(r[k] for r in rows) for k in ("ga_seconds", "refine_seconds", "posterior_seconds")}
    right = int(np.sum(bayes < RIGHT_BASIN_MM))
    return [f"   {len(rows)} arms x {len(rows and rows[0]['inside'])} unknowns; held-out RMS tip error (mm): nominal "
            f"{nominal.min():.2f}-{nominal.max():.2f}; Bayes median {np.median(bayes):.3f}, max {bayes.max():.3f} "
            f"(target <= 0.2); LS median {np.median(ls):.3f}, max {ls.max():.3f}",
            f"   right basin (RMS < {RIGHT_BASIN_MM:g} mm): Bayes {right}/{len(rows)}, plain least squares from the "
            f"nominal model {int(np.sum(ls < RIGHT_BASIN_MM))}/{len(rows)}",
            f"   95 % intervals hold the truth for {100 * inside.mean():.1f} % of parameters (target >= 90 %); "
            f"per unknown: " + " ".join(f"{n} {100 * v:.0f}" for n, v in zip(sc.NAMES, inside.mean(axis=0))),
            f"   zero_j6 std / prior std: min {z6.min():.2f}, median {np.median(z6):.2f} (target >= 0.5 on every arm)",
            f"   solve time: median {statistics.median(secs):.2f} s, max {max(secs):.2f} s (target <= 30 s, goal 5 s); "
            f"median GA {parts['ga_seconds']:.2f} s, refinement {parts['refine_seconds']:.2f} s, posterior "
            f"{parts['posterior_seconds']:.2f} s"]


def main(argv=None):
    """Print the self-calibration table (``python -m bayes_cad_ros.benchmarks.selfcal``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="simulation seed (arm k uses 10000 * seed + k)")
    ap.add_argument("--contacts-per-sphere", type=int, default=10)
    args = ap.parse_args(argv)
    from .common import host_reference_ms
    print(f"Self-calibration (issue 11): RX90, 11 unknowns, 4 datum spheres with free centres, "
          f"{4 * args.contacts_per_sphere} contacts per arm, 60 held-out poses; host reference workload "
          f"{host_reference_ms():.1f} ms")
    print(HEADER, flush=True)
    rows = selfcal_bench(args.arms, args.seed, per_sphere=args.contacts_per_sphere,
                         progress=lambda r: print(format_row(r), flush=True))
    print("\n".join(summary(rows)))
    print(f"   host reference workload at the end: {host_reference_ms():.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
