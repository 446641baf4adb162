"""Same-host A/B of one suggestion's time (issue 14): this tree against another checkout, interleaved.

Usage: ``python tools/bench_suggest_ab.py OTHER_TREE [--rounds 5]``.  The paper's ten contacts are
solved once (here); each round times, in a child process per tree (alternating), three calls of
``problems.suggest.suggest`` on the box (``calibration_problem``: the same library call in both
trees) and reports the median, with the host reference workload read just before.
"""

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHILD = r"""
import json, pickle, sys, time
from bayes_cad_ros.benchmarks.common import host_reference_ms
from bayes_cad_ros.problems import suggest as sg
contacts, res = pickle.load(open(sys.argv[1], "rb"))
prob = sg.calibration_problem(contacts)
sg.suggest(prob, res, n=5)
ref = host_reference_ms()
ts, n = [], 0
for _ in range(3):
    t = time.perf_counter()
    out = sg.suggest(prob, res, n=5)
    ts.append(time.perf_counter() - t)
    n = out.counts["on_artefact"]
print(json.dumps({"seconds": sorted(ts)[1], "ref_ms": ref, "candidates": n}))
"""


def main():
    """Run the interleaved rounds and print the medians."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("other")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    sys.path.insert(0, HERE)
    from bayes_cad_ros.core.solver import SolverOptions, solve
    from bayes_cad_ros.problems import calibration as cal
    from bayes_cad_ros.problems.contacts import load_contacts_yaml
    contacts = load_contacts_yaml(os.path.join(HERE, "msg_examples", "paper_contacts.yaml"))
    res = solve(cal.build_graph(contacts), SolverOptions(seed=0), problem="paper_calibration")
    with tempfile.NamedTemporaryFile(suffix=".pkl", delete=False) as f:
        pickle.dump((contacts, res), f)
    rows = {"this": [], "other": []}
    for _ in range(args.rounds):
        for label, tree in (("other", args.other), ("this", HERE)):
            env = dict(os.environ, PYTHONPATH=tree)
            out = subprocess.run([sys.executable, "-c", CHILD, f.name], env=env, capture_output=True, text=True,
                                 cwd=tree, check=True)
            rows[label].append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(label, rows[label][-1], flush=True)
    for label, r in rows.items():
        print(f"{label:<6} median {statistics.median(x['seconds'] for x in r):.2f} s per suggestion "
              f"({r[0]['candidates']} candidates); host reference median "
              f"{statistics.median(x['ref_ms'] for x in r):.0f} ms")
    os.unlink(f.name)


if __name__ == "__main__":
    main()
