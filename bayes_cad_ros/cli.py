"""``bayes-cad``: the command line (also ``python -m bayes_cad_ros``).

Subcommands: ``demo`` (the paper's calibration on the shipped contacts), ``bench`` (the
benchmark tables).  Errors go to stderr with a non-zero exit status, never a traceback.
"""

import argparse
import json
import sys


class CliError(Exception):
    """An error to report on stderr (exit status 2)."""


def _progress_printer(stream):
    last = {"phase": None}

    def show(p):
        if p.phase != last["phase"] or p.generation % 5 == 0:
            stream.write(f"  {p.phase:<8} gen {p.generation:>3}  T={p.temperature:8.3f}  N={p.n_samples:>5}  "
                         f"best log p={p.best_log:10.3f}  [{p.sampler}]\n")
            stream.flush()
        last["phase"] = p.phase
    return show


def cmd_demo(args):
    """The paper's calibration example, end to end, on msg_examples/paper_contacts.yaml."""
    from .bench import calibration_report
    from .resources import find
    contacts = args.contacts or find("msg_examples/paper_contacts.yaml")
    report = calibration_report(contacts, seed=args.seed, progress=None if args.quiet else _progress_printer(sys.stderr))
    print(report["text"])
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report["result"], f, indent=1)
    return 0


def cmd_bench(args):
    """Benchmark tables (not a test): timing, accuracy, uncertainty, scaling."""
    from . import bench
    return bench.main(args)


def build_parser():
    """The argument parser (subcommands)."""
    p = argparse.ArgumentParser(prog="bayes-cad", description="Bayesian CAD modeler (Mekhnacha et al. 2001) tools")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="the paper's calibration example on the shipped contacts")
    d.add_argument("--contacts", help="YAML contact file (default: msg_examples/paper_contacts.yaml)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--json", help="write the JSON result here")
    d.add_argument("--quiet", action="store_true", help="no progress lines")
    d.set_defaults(func=cmd_demo)

    b = sub.add_parser("bench", help="benchmark tables (timing, accuracy, uncertainty, scaling)")
    b.add_argument("--runs", type=int, default=5, help="solves of the example for the median time")
    b.add_argument("--scaling", default="10,100,1000", help="contact counts for the scaling table ('' to skip)")
    b.add_argument("--coverage", type=int, default=0, help="simulated sessions for the coverage table (0 to skip)")
    b.add_argument("--coverage-contacts", default="10", help="contacts per coverage session, comma separated")
    b.add_argument("--child", help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None):
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (CliError, OSError, ValueError, KeyError, RuntimeError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"bayes-cad: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
