"""Regenerate the self-calibration example contacts in msg_examples/ (run from the repository root).

One simulated RX90 (``bayes_cad_ros.benchmarks.sim_selfcal``, independent of the solver's code):
true joint zeros, probe tip, a2 and d4 drawn from their priors, true sphere centres off their
nominal ones by N(0, 0.05 mm) per axis; touches with the stylus tilted up to 40 deg off the
surface normal, triggering at the radial distance r + N(0, 0.05 mm); the readings are the true
joint values.  Writes

* ``rx90_selfcal_contacts.yaml``: 40 contacts (10 per sphere, the issue's protocol);
* ``rx90_selfcal_contacts_small.yaml``: the first 3 contacts of each sphere (12, what the tests solve);
* ``rx90_selfcal_truth.yaml``: the simulated arm's true parameters and sphere centres.

Usage: ``python tools/make_selfcal_contacts.py [--seed 2024]``.
"""

import argparse

import numpy as np
import yaml

from bayes_cad_ros.benchmarks import sim_selfcal as sim
from bayes_cad_ros.problems.contacts import Contact, save_contacts_yaml

JOINTS = ["j1", "j2", "j3", "j4", "j5", "j6"]
HEADER = ("Self-calibration contacts of one simulated RX90 (tools/make_selfcal_contacts.py --seed {seed}, simulator\n"
          "bayes_cad_ros/benchmarks/sim_selfcal.py, independent of the solver): {n} contacts on the four datum\n"
          "spheres of config/scenes/rx90_self_calibration.yaml, stylus tilted up to 40 deg off the normal, touch\n"
          "triggered at r + N(0, 0.05 mm), true joint readings.  The true parameters are in rx90_selfcal_truth.yaml.\n"
          "Layout: one sensor_msgs/JointState per contact; header.frame_id is the touched sphere, position the\n"
          "joint readings (rad).")


def main(argv=None):
    """Simulate one arm and write the three files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--out", default="msg_examples")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    truth = sim.draw_arm(rng)
    readings = sim.session(truth, rng, per_sphere=10)
    contacts = [Contact(name, JOINTS, np.asarray(q, dtype=float), float(k)) for k, (name, q) in enumerate(readings)]
    small = [c for i, c in enumerate(contacts) if i % 10 < 3]
    save_contacts_yaml(f"{args.out}/rx90_selfcal_contacts.yaml", contacts, HEADER.format(seed=args.seed, n=len(contacts)))
    save_contacts_yaml(f"{args.out}/rx90_selfcal_contacts_small.yaml", small, HEADER.format(seed=args.seed, n=len(small)))
    doc = {"seed": args.seed, "parameters": truth.params(),
           "sphere_centres": {k: [float(v) for v in c] for k, c in truth.centres.items()}}
    with open(f"{args.out}/rx90_selfcal_truth.yaml", "w", encoding="utf-8") as f:
        f.write("# The simulated arm behind rx90_selfcal_contacts*.yaml (SI units: rad, m), by "
                "tools/make_selfcal_contacts.py\n")
        yaml.safe_dump(doc, f, sort_keys=False)
    print(f"wrote {args.out}/rx90_selfcal_contacts.yaml ({len(contacts)} contacts), rx90_selfcal_contacts_small.yaml "
          f"({len(small)}), rx90_selfcal_truth.yaml")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
