"""``bayes-cad``: the command line (also ``python -m bayes_cad_ros``).

Subcommands: ``solve`` (a scene, with contacts from YAML or MCAP), ``check`` (validate a
scene), ``recover``/``play`` (MCAP session files), ``render`` (pictures), ``export-urdf``
(the calibrated URDF of a self-calibration), ``suggest`` (where to touch next), ``design`` (workcell design: the robot
placement for a task, issue 12), ``demo`` (the paper's calibration on the
shipped data), ``bench`` (benchmark tables).  The work is done
by :mod:`bayes_cad_ros.api`; this module translates arguments and prints.

Exit status (:data:`EXIT_STATUS`, also in ``--help``): 0 success; 2 bad input (errors the
input causes -- :class:`~bayes_cad_ros.errors.BayesCadError`, the engine's ``GraphError``, a
file that cannot be read or written -- go to stderr as one line); 3 the problem was solved
but the answer is not good (``success: false``: an infeasible or unreachable goal, a failed
calibration; the result is still printed and written); 130 interrupted.  Any other
exception is a bug and keeps its traceback (exit 1), with a line asking to report it.
"""

import argparse
import json
import math
import sys
from dataclasses import replace
from typing import Any, Callable, TextIO

from .errors import BayesCadError

EXIT_OK, EXIT_BAD_INPUT, EXIT_NOT_GOOD, EXIT_INTERRUPTED = 0, 2, 3, 130
EXIT_STATUS = """exit status:
  0    success
  2    bad input: a scene, contact file, bag, result or command line that cannot be used (one message on stderr)
  3    solved, but the answer is not good (success: false, e.g. an infeasible or unreachable goal, a failed
       calibration): the result is printed and written with the reason; when nothing in the search box has
       non-zero probability (an infeasible problem), the reason alone
  130  interrupted
  1    an internal error (a bug: the traceback is printed)"""
BUG_HINT = ("bayes-cad: internal error (a bug, not a problem with your input); please report it with the command "
            "and the traceback below")


class CliError(BayesCadError):
    """An error to report on stderr (exit status 2)."""


def _progress_printer(stream: TextIO) -> Callable[[Any], None]:
    last = {"phase": None}

    def show(p: Any) -> None:
        if p.phase != last["phase"] or p.generation % 5 == 0:
            stream.write(f"  {p.phase:<8} gen {p.generation:>3}  T={p.temperature:8.3f}  N={p.n_samples:>5}  "
                         f"best log p={p.best_log:10.3f}  [{p.sampler}]\n")
            stream.flush()
        last["phase"] = p.phase
    return show


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def _scene_and_contacts(args: argparse.Namespace) -> tuple[Any, list]:
    # only what loading and validating need: `check` imports no solver, bag reader or design problem it does not use
    from .io.contacts import load_contacts
    from .problems.contacts import ContactError, screen_contacts
    from .scene.loader import load_scene
    from .scene.schema import SceneError
    try:
        scene = load_scene(args.scene)
    except SceneError:
        from .scene.design import is_design_file
        if is_design_file(args.scene):       # a design scene: `design` reads it
            raise CliError(f"{args.scene}: a workcell design scene (problem.kind: design): run `bayes-cad design "
                           f"{args.scene}`") from None
        raise
    contacts = load_contacts(args.contacts) if args.contacts else []
    try:                 # validated here too, so that the message names the contact file
        screen_contacts(contacts, scene.validator)
    except ContactError as exc:
        raise CliError(f"{args.contacts}: {exc}") from None
    return scene, contacts


def parameter_table(res: Any, kind: str) -> str:
    """Return the parameter table, each row of an unknown that keeps its prior's spread marked, and what it means."""
    rows = res.table().splitlines()
    spread = set(res.diagnostics.get("prior_spread", []))
    for i, n in enumerate(res.names, start=1):          # table(): a header, then one row per unknown in order
        if n in spread and i < len(rows):
            rows[i] += "   prior spread: not determined"
    if kind == "ik":
        rows.append("std and 95% interval: the spread of the joint angles over the equally probable solutions (the "
                    "posterior), not the error of the MAP; the task's error at the MAP is the predicted precision below")
    if spread:
        rows.append(f"rows marked 'prior spread': the posterior keeps the prior's spread, so std and interval describe "
                    f"the prior ({'uniform over the joint limits' if kind == 'ik' else 'its law'}), not the answer")
    return "\n".join(rows)


def result_text(out: Any, name: str, kind: str = "calibration") -> str:
    """Return the result table printed by ``solve`` for a :class:`~bayes_cad_ros.api.SceneResult`."""
    res = out.result
    status = res.message if res.success else f"NOT SOLVED: {res.message}"
    lines = [f"{name}: {status}", "", parameter_table(res, kind), "",
             f"evaluations {res.nfev} individuals, {res.draws} Monte Carlo draws; solve {res.solve_seconds:.2f} s"]
    c = res.complexity
    keys = ("integration_dim", "optimization_dim", "cycles", "frames", "inequality_constraints")
    lines.append("complexity: " + ", ".join(f"{k} {c[k]}" for k in keys))
    for w in res.diagnostics.get("warnings", []):
        lines.append(f"warning: {w}")
    for note in res.diagnostics.get("notes", []):
        lines.append(f"note: {note}")
    if out.precision is not None:
        lines.append("predicted precision at the solution (Monte Carlo over the arms' uncertainties):")
        for k, v in out.precision.items():
            lines.append(f"  {k:<4} mean {v['mean']:+.6f}  std {v['std']:.6f}")
    lines += calibration_text(res)
    return "\n".join(lines)


def calibration_text(res: Any) -> list[str]:
    """Return the identifiability and TCP-map lines of a self-calibration result (none for other results)."""
    lines = []
    ident = res.get("identifiability")
    if ident:
        cond = ident["condition_number"]
        lines.append(f"identifiability: rank {ident['rank']} of {len(ident['singular_values'])}, condition number "
                     f"{'inf' if cond is None or cond == float('inf') else f'{cond:.3g}'}, "
                     f"O1 {ident['observability_index_o1']:.3g} ({ident['measurements']} measurements)")
        for w in ident["weak_directions"]:
            lines.append(f"  weak: {w['message']}")
    tcp = res.get("tcp_error_map")
    if tcp and tcp.get("max_m") is not None:
        lines.append(f"predicted {100 * tcp['level']:.0f} % tip error over the working volume ({len(tcp['points'])} "
                     f"points, {sum(tcp['reachable'])} reachable): median {tcp['median_m'] * 1e3:.3f} mm, "
                     f"max {tcp['max_m'] * 1e3:.3f} mm")
    return lines


def cmd_solve(args: argparse.Namespace) -> int:
    """Solve a scene (``--contacts`` for calibration scenes)."""
    from .api import solve_scene
    scene, contacts = _scene_and_contacts(args)
    if scene.measurements is not None and not contacts:
        raise CliError("this scene measures contacts: give them with --contacts FILE (YAML or MCAP)")
    opts = scene.solver if args.seed is None else replace(scene.solver, seed=args.seed)
    out = solve_scene(scene, contacts, opts, progress=None if args.quiet else _progress_printer(sys.stderr))
    for k, why in out.skipped:
        print(f"bayes-cad: warning: contact {k} skipped: {why.reason}", file=sys.stderr)
    print(result_text(out, scene.name, scene.problem.kind))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out.as_dict(), f, indent=1)
        print(f"wrote {args.json}")
    if not out.result.success:
        print(f"bayes-cad: the answer is not good: {out.result.message}", file=sys.stderr)
        return EXIT_NOT_GOOD
    return EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a scene and print its complexity report."""
    scene, contacts = _scene_and_contacts(args)
    c = scene.graph(contacts).complexity()
    print(f"{args.scene}: ok ({scene.name}, {scene.problem.kind})")
    for k in ("integration_dim", "optimization_dim", "cycles", "frames", "links", "inequality_constraints"):
        print(f"  {k:<24}{c[k]:>6}")
    if scene.measurements is not None:
        print(f"  contacts: {len(contacts)} (joints {scene.joint_names}; faces {list(scene.measurements.artefacts)})")
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    """Rewrite the complete part of a cut-off MCAP session into a valid file."""
    from .io.bag import BagError, read_contacts, recover
    out = args.output or (args.bag[:-5] if args.bag.endswith(".mcap") else args.bag) + ".recovered.mcap"
    info = recover(args.bag, out)
    print(f"{args.bag}: {'complete' if info['complete'] else 'cut off (no summary)'}; "
          f"recovered {info['messages']} messages into {out}")
    for t, n in sorted(info["topics"].items()):
        print(f"  {t:<40}{n:>8}")
    if not info["complete"]:
        print(f"  lost: the messages of the last, incomplete chunk ({info['unreadable_tail'] or 'cut off'}); "
              "accepted contacts are flushed on acceptance, so none of those is lost")
    try:
        print(f"  accepted contacts in the recovered file: {len(read_contacts(out))}")
    except BagError as exc:
        print(f"  no usable contact messages in the recovered file: {exc}")
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    """Publish a bag's contact and joint-state messages into a running ROS graph."""
    from .ros.player import play
    return play(args.bag, realtime=args.realtime, rate=args.rate, topics=args.topics, wait=args.wait,
                remap=args.remap)


def cmd_render(args: argparse.Namespace) -> int:
    """Draw a solution (or two, side by side) with its uncertainty clouds."""
    from .render import ResultFileError, is_design_result, load_result, render
    first = load_result(args.result)
    if is_design_result(first):
        return _render_design(args, first)
    if args.compare is True:
        raise CliError("--compare: give the second result JSON to draw beside the first (a bare --compare is for a "
                       "design result)")
    scene, contacts = _scene_and_contacts(args)
    graph = scene.graph(contacts)
    docs = [first] + ([load_result(args.compare)] if args.compare else [])
    try:
        render(scene, graph, docs, args.output, n_ghosts=args.ghosts, contacts=contacts)
    except ResultFileError as exc:      # a document of another scene: name the file(s)
        raise CliError(f"{' and '.join(p for p in (args.result, args.compare) if p)}: {exc}") from None
    print(f"wrote {args.output}")
    return 0


def _render_design(args: argparse.Namespace, doc: dict[str, Any]) -> int:
    """``render SCENE --result DESIGN.json [--compare [manipulability|person]]``: the cell(s) with tool ghosts."""
    from .api import load_design
    from .render import ResultFileError, render_design
    compare = "manipulability" if args.compare is True else args.compare
    if compare not in (None, "manipulability", "person"):
        raise CliError(f"--compare: for a design result, 'manipulability' or 'person' (or nothing: manipulability), "
                       f"got {compare!r}")
    if args.contacts:
        raise CliError("--contacts: a design result has no contacts")
    try:
        render_design(load_design(args.scene), doc, args.output, compare=compare, n_ghosts=args.ghosts)
    except ResultFileError as exc:
        raise CliError(f"{args.result}: {exc}") from None
    print(f"wrote {args.output}")
    return 0


def cmd_export_urdf(args: argparse.Namespace) -> int:
    """Write the calibrated URDF of a self-calibration result and calibration.yaml beside it."""
    from .api import export_urdf
    from .render import load_result
    from .scene.loader import load_scene
    urdf, cal = export_urdf(load_scene(args.scene), load_result(args.result), args.output, force=args.force)
    print(f"wrote {urdf} and {cal}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Return the paper's calibration example, end to end, on msg_examples/paper_contacts.yaml."""
    from .bench import calibration_report
    from .resources import find
    contacts = args.contacts or find("msg_examples/paper_contacts.yaml")
    report = calibration_report(contacts, seed=args.seed, progress=None if args.quiet else _progress_printer(sys.stderr))
    print(report["text"])
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report["result"], f, indent=1)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """Benchmark tables (not a test): timing, accuracy, uncertainty, scaling."""
    from . import bench
    return bench.main(args)


def _add_bench_parser(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand (one flag group per bench section)."""
    b = sub.add_parser("bench", help="benchmark tables (timing, accuracy, uncertainty, scaling)")
    b.add_argument("--runs", type=int, default=5, help="solves of the example for the median time")
    b.add_argument("--scaling", default="10,100,1000", help="contact counts for the scaling table ('' to skip)")
    b.add_argument("--coverage", type=int, default=0, help="simulated sessions for the coverage table (0 to skip)")
    b.add_argument("--ik", type=int, default=5, help="solves of the two-arm IK example (0 to skip)")
    b.add_argument("--coverage-contacts", default="10", help="contacts per coverage session, comma separated")
    b.add_argument("--selfcal", type=int, default=0, help="simulated arms for the self-calibration table (0 to skip)")
    b.add_argument("--engine", action="store_true", help="the engine sections: many-contact sessions, scaling, A/B")
    b.add_argument("--engine-sessions", type=int, default=10, help="--engine: sessions of --engine-contacts")
    b.add_argument("--engine-contacts", type=int, default=1000)
    b.add_argument("--engine-scaling", default="10,100,1000,3000", help="--engine: contact counts ('' to skip)")
    b.add_argument("--ab", default="", help="--engine: a checkout of another commit, timed alternately with this one")
    b.add_argument("--ab-rounds", type=int, default=3)
    b.add_argument("--ab-engine", type=int, default=0, help="--engine --ab: rounds of a many-contact solve timed "
                   "alternately with the other checkout (wall and CPU)")
    b.add_argument("--suggest", action="store_true", help="only the where-to-touch-next sections (issue 14): box "
                   "closed loop, floors, self-calibration touches to 0.2 mm, time per suggestion")
    b.add_argument("--suggest-arms", type=int, default=10, help="--suggest: simulated arms per section")
    b.add_argument("--suggest-floor-arms", type=int, default=3, help="--suggest: box arms checked at 100 touches")
    b.add_argument("--design", action="store_true", help="only the workcell design section: full designs with 1 and 2 "
                   "workers interleaved (same seed, same answer), speed-up, accuracy ratios")
    b.add_argument("--design-pairs", type=int, default=2, help="--design: 1-worker/2-worker pairs")
    b.add_argument("--design-grid", type=int, default=15, help="--design: heat-map cells per axis")
    b.add_argument("--design-full-graph", type=int, default=0, help="--design: seeds of the whole-graph engine solve")
    b.add_argument("--child", help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_bench)


# ---------------------------------------------------------------------- suggest (where to touch next)
def stop_rule_state(doc: dict[str, Any]) -> str:
    """Say where the stop rule stands: ``reached``, ``not reached`` or ``cannot be reached: ...`` (floor, cause)."""
    entries = [e for e in doc["stop"]["quantities"] if e.get("target_std") is not None]
    blocked = [e for e in entries if e.get("reachable") is False]
    if blocked:
        return "cannot be reached: " + "; ".join(f"{e['name']} floor ~{_show(e['floor'], e['unit'])} "
                                                 f"{'mm' if e['unit'] == 'm' else 'mrad' if e['unit'] == 'rad' else ''}"
                                                 f" ({e['floor_cause']})" for e in blocked)
    if entries and all(e["reached"] for e in entries):
        return "reached"
    return "not reached" if entries else "no target_std set (suggest.target_std): floors only"


def _show(v: float, unit: str) -> str:
    return f"{v * 1e3:.3g}" if unit in ("m", "rad") else f"{v:.3g}"


def suggestion_text(doc: dict[str, Any]) -> str:
    """Return the ranked table and the stop rule printed by ``suggest``."""
    q = doc["stop"]["quantities"]
    units = {e["name"]: e["unit"] for e in q}
    names = list(doc["target"])
    c = doc["candidates"]
    lines = [f"{doc['problem']}: {doc['contacts']} contacts; {c.get('on_artefact', 0)} candidate touches scored "
             f"({c.get('generated', 0)} laid out, {c.get('clear', 0)} reachable and clear); {doc['seconds']:.2f} s",
             "expected std after each touch (mm, mrad), given the touches ranked above it:",
             f"{'rank':>4} {'artefact':<10} {'point (m)':<26} {'tilt':>5} {'p_on':>5} "
             + "".join(f"{n:>9}" for n in names) + f"{'gain':>7}"]
    for s in doc["suggestions"]:
        pt = "(" + ", ".join(f"{v:+.3f}" for v in s["point"]) + ")"
        lines.append(f"{s['rank']:>4} {s['artefact']:<10} {pt:<26} {math.degrees(s['tilt_rad']):>4.0f}d "
                     f"{s['p_on_artefact']:>5.2f} " + "".join(f"{_show(s['expected_std'][n], units[n]):>9}" for n in names)
                     + f"{s['information_gain_nats']:>7.2f}")
    lines.append(f"{'now':>4} {'':<10} {'':<26} {'':>5} {'':>5} "
                 + "".join(f"{_show(doc['current_std'][n], units[n]):>9}" for n in names))
    lines.append("floors:   " + ", ".join(f"{e['name']} ~{_show(e['floor'], e['unit'])}" for e in q))
    lines.append(f"stop rule: {stop_rule_state(doc)}")
    lines += [f"  {e['message']}" for e in q]
    lines += [f"warning: {w}" for w in doc.get("warnings", [])]
    return "\n".join(lines)


def cmd_suggest(args: argparse.Namespace) -> int:
    """Rank where to touch next on a calibration scene's contacts, and say whether to stop."""
    from .api import suggest_scene
    scene, contacts = _scene_and_contacts(args)
    if scene.measurements is None:
        raise CliError(f"{args.scene}: the scene declares no measurements: there is nothing to touch")
    opts = scene.solver if args.seed is None else replace(scene.solver, seed=args.seed)
    out = suggest_scene(scene, contacts, opts, n=args.n, seed=args.seed,
                        progress=None if args.quiet else _progress_printer(sys.stderr))
    doc = out.as_dict()
    if out.success:
        print(suggestion_text(doc))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        print(f"wrote {args.json}")
    if not out.success:
        print(f"bayes-cad: no suggestion: {out.message}", file=sys.stderr)
        return EXIT_NOT_GOOD
    return EXIT_OK


def _add_suggest_parser(sub: Any) -> None:
    sg = sub.add_parser("suggest", help="where to touch next: ranked candidate touches and the stop rule",
                        epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    sg.add_argument("scene", help="scene YAML file (its suggest: block sets target, target_std, n, tilt, stand-off)")
    sg.add_argument("--contacts", required=True, help="the contacts so far: a YAML list or an MCAP bag")
    sg.add_argument("-n", type=_positive, help="suggestions to return (default: suggest.n)")
    sg.add_argument("--seed", type=_seed, help="seed of the solve and of the landing draws (default: the scene's)")
    sg.add_argument("--json", help="write the ranked JSON here")
    sg.add_argument("--quiet", action="store_true", help="no progress lines")
    sg.set_defaults(func=cmd_suggest)


# ---------------------------------------------------------------------- design (issue 12)
def _design_progress(stream: TextIO) -> Callable[[str, int, int], None]:
    """Return a printer of one line per finished stage (the heat map by tenths) on ``stream``."""
    last: dict[str, Any] = {}

    def show(stage: str, done: int, total: int) -> None:
        tenth = 10 * done // max(1, total)
        if done == total or (stage == "heat map" and tenth != last.get(stage)):
            stream.write(f"  {stage:<14} {done:>5}/{total}\n")
            stream.flush()
        last[stage] = tenth
    return show


def _mm(v: Any) -> str:
    return "   -" if v is None else f"{1e3 * v:7.2f}"


def design_text(doc: dict[str, Any]) -> str:
    """Return what ``design`` prints for a design result document (``DesignResult.as_dict()``)."""
    status = doc["message"] if doc["success"] else f"NOT GOOD: {doc['message']}"
    lines = [f"{doc['problem']}: {status}", f"strategy: {doc['strategy']}"]
    c = doc.get("chosen") or {}
    if c.get("feasible"):
        p = doc["placement"]
        lo, hi = p["yaw_interval"]
        lines += ["", f"placement: base_x {p['base_x']:.4f} m, base_y {p['base_y']:.4f} m, base_yaw {p['base_yaw']:.4f} "
                  f"rad (any yaw in [{lo:.3f}, {hi:.3f}] does as well: it only shifts joint 1)",
                  f"arm configuration: shoulder {c['arm_set']['shoulder']:+d}, elbow {c['arm_set']['elbow']:+d}; "
                  f"log G {c['log_g']:.3f} +- {c['log_g_se']:.3f}", "",
                  f"{'target':<8}" + "".join(f"{j:>8}" for j in next(iter(c["joints"].values())))
                  + f"{'95% err mm':>12}{'+-':>7}{'nominal mm':>12}{'axis 95% mrad':>15}"]
        for t in c["per_target"]:
            q = c["joints"][t["target"]]
            lines.append(f"{t['target']:<8}" + "".join(f"{v:8.4f}" for v in q.values())
                         + f"{_mm(t['error_95_m']):>12}{_mm(t['error_95_se_m']):>7}{t['nominal_position_m'] * 1e3:12.2e}"
                         f"{t['axis_95_rad'] * 1e3:15.2f}")
        lines.append(f"worst: {c['worst']['target']} {_mm(c['worst']['error_95_m']).strip()} +- "
                     f"{_mm(c['worst']['error_95_se_m']).strip()} mm (95 % tool position error over "
                     f"{doc['options']['draws']} joint-zero draws; joints in rad)")
    lines += ["", "comparison (same evaluator):", f"{'placement':<16}{'base_x':>8}{'base_y':>8}{'yaw':>8}{'log G':>9}"
              f"{'worst bolt':>12}{'95% err mm':>12}{'+- mm':>7}{'ratio':>8}"]
    for name in ("chosen", "manipulability", "person"):
        s = doc.get(name) or {}
        if not s.get("feasible"):
            lines.append(f"{name:<16}  does not reach every target")
            continue
        pl, w = s["placement"], s["worst"]
        ratio = "" if name == "chosen" else f"{doc.get('ratios', {}).get(f'chosen/{name}', float('nan')):8.3f}"
        x, y, yaw = (round(pl[k], 3) + 0.0 for k in ("base_x", "base_y", "base_yaw"))       # no "-0.000"
        lines.append(f"{name:<16}{x:8.3f}{y:8.3f}{yaw:8.3f}{s['log_g']:9.2f}"
                     f"{w['target']:>12}{_mm(w['error_95_m']):>12}{_mm(w['error_95_se_m']):>7}{ratio}")
    lines += _design_checks(doc)
    return "\n".join(lines)


def _design_checks(doc: dict[str, Any]) -> list[str]:
    lines = []
    acc, ag = doc.get("acceptance") or {}, doc.get("agreement") or {}
    if acc:
        lines.append("ratio = chosen / other worst-bolt error; lower by more than the Monte Carlo s.e.: "
                     + ", ".join(f"{k[len('lower_than_'):]} {'yes' if v['holds'] else 'NO'}"
                                 for k, v in acc.items() if k.startswith("lower_than_")))
    if ag:
        heat = doc["heat_map"]
        lines.append(f"heat map ({len(heat['base_x'])} x {len(heat['base_y'])} cells, yaw and arm set optimised per "
                     f"cell): the optimiser's cell {ag.get('optimiser_cell')} is {ag.get('cells_from_best_log_g')} "
                     f"cell(s) from the best log G cell and {ag.get('cells_from_best_error')} from the lowest-error "
                     f"cell{' (or their mirror images)' if ag.get('mirror_symmetric') else ''}: "
                     f"{'agrees' if ag.get('within_one_cell') else 'DOES NOT agree'}")
    if acc:
        lines.append(f"nominal (delta = 0: every target within 0.5 mm and 0.01 rad) and within the joint limits: "
                     f"{'yes' if acc['nominal_and_within_limits'] else 'NO'}")
    t, pool = doc.get("timings") or {}, doc.get("pool") or {}
    if t:
        lines.append(f"time {t.get('total', 0.0):.1f} s on {pool.get('workers')} worker(s) ({pool.get('kind')})")
    lines += [f"warning: {w}" for w in doc.get("warnings", [])]
    return lines


def _workers(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0 (0: in this process), got {text!r}")
    return v


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def cmd_design(args: argparse.Namespace) -> int:
    """Design a workcell: the best robot placement for the task, with the comparisons and the heat map."""
    from .api import design_scene, load_design
    scene = load_design(args.scene)
    if args.grid is not None and args.grid < 2:
        raise CliError(f"--grid: expected an integer >= 2, got {args.grid}")
    out = design_scene(scene, workers=args.workers, scheduler=args.scheduler, grid=args.grid, seed=args.seed,
                       draws=args.draws, progress=None if args.quiet else _design_progress(sys.stderr))
    doc = out.as_dict()
    print(design_text(doc))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        print(f"wrote {args.json}")
    if args.png:
        from .render import draw_heat_map
        draw_heat_map(doc, args.png)
        print(f"wrote {args.png}")
    if not doc["success"]:
        print(f"bayes-cad: the answer is not good: {doc['message']}", file=sys.stderr)
        return EXIT_NOT_GOOD
    return EXIT_OK


def _add_design_parser(sub: argparse._SubParsersAction) -> None:
    """Add the ``design`` subcommand."""
    de = sub.add_parser("design", help="workcell design: where to place the robot so the task is done most precisely",
                        epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    de.add_argument("scene", help="design scene YAML (problem.kind: design), e.g. config/scenes/wheel_mounting_design.yaml")
    de.add_argument("--grid", type=_positive, help="heat-map cells per axis (default: the scene's heat_map.grid)")
    where = de.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_workers, help="LocalCluster worker processes (default: one per core; 0: "
                       "in this process)")
    where.add_argument("--scheduler", help="a running Dask scheduler, tcp://HOST:PORT (see README, Workcell design)")
    de.add_argument("--json", help="write the JSON result here")
    de.add_argument("--png", help="write the heat map of the worst-target 95 %% error here (PNG)")
    de.add_argument("--seed", type=_seed, help="override the scene's solver seed")
    de.add_argument("--draws", type=_positive, help="joint-zero draws of each judged placement (default: the scene's)")
    de.add_argument("--quiet", action="store_true", help="no progress lines")
    de.set_defaults(func=cmd_design)


def _export_urdf_parser(sub: Any) -> None:
    ex = sub.add_parser("export-urdf", help="write the calibrated URDF (and calibration.yaml) of a self-calibration")
    ex.add_argument("scene", help="the self-calibration scene YAML")
    ex.add_argument("--result", required=True, help="its result JSON (`solve --json`, or the node's ~/result)")
    ex.add_argument("-o", "--output", required=True, help="URDF file; calibration.yaml is written beside it")
    ex.add_argument("--force", action="store_true", help="export even a result that says success: false")
    ex.set_defaults(func=cmd_export_urdf)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser (subcommands)."""
    p = argparse.ArgumentParser(prog="bayes-cad", description="Bayesian CAD modeler (Mekhnacha et al. 2001) tools",
                                epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    so = sub.add_parser("solve", help="solve a scene and print (and write) the result", epilog=EXIT_STATUS,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    so.add_argument("scene", help="scene YAML file")
    so.add_argument("--contacts", help="contact messages: a YAML list or an MCAP bag")
    so.add_argument("--seed", type=_seed, help="override the scene's solver seed")
    so.add_argument("--json", help="write the JSON result here")
    so.add_argument("--quiet", action="store_true", help="no progress lines")
    so.set_defaults(func=cmd_solve)

    ch = sub.add_parser("check", help="validate a scene and print its complexity report")
    ch.add_argument("scene")
    ch.add_argument("--contacts", help="also add these contacts")
    ch.set_defaults(func=cmd_check)

    rc = sub.add_parser("recover", help="rewrite a cut-off MCAP session file into a valid one")
    rc.add_argument("bag")
    rc.add_argument("-o", "--output", help="output file (default BAG.recovered.mcap)")
    rc.set_defaults(func=cmd_recover)

    pl = sub.add_parser("play", help="publish a bag's contacts and joint states into a running ROS graph")
    pl.add_argument("bag")
    pl.add_argument("--realtime", action="store_true", help="keep the recorded timing (default: up to 1000 messages/s)")
    pl.add_argument("--rate", type=float, default=1.0, help="time scale with --realtime")
    pl.add_argument("--topics", nargs="*", help="topics to play (default: *contacts and *joint_states inputs)")
    pl.add_argument("--remap", nargs="*", default=[], help="FROM:=TO topic remappings")
    pl.add_argument("--wait", type=float, default=10.0, help="seconds to wait for subscribers")
    pl.set_defaults(func=cmd_play)

    rn = sub.add_parser("render", help="draw a solution with its uncertainty clouds (PNG, headless)")
    rn.add_argument("scene")
    rn.add_argument("--result", required=True, help="result JSON of `solve` (or of `design`)")
    rn.add_argument("--compare", nargs="?", const=True, help="a second result JSON, drawn beside the first on the same "
                    "scale; for a design result: the placement drawn beside the chosen one, 'manipulability' (the "
                    "default of a bare --compare) or 'person'")
    rn.add_argument("--contacts", help="the contacts (calibration scenes), to draw the contact points")
    rn.add_argument("--ghosts", type=int, default=30, help="sampled copies drawn per panel")
    rn.add_argument("-o", "--output", required=True, help="PNG file")
    rn.set_defaults(func=cmd_render)

    _export_urdf_parser(sub)
    _add_suggest_parser(sub)

    d = sub.add_parser("demo", help="the paper's calibration example on the shipped contacts")
    d.add_argument("--contacts", help="YAML contact file (default: msg_examples/paper_contacts.yaml)")
    d.add_argument("--seed", type=_seed, default=0)
    d.add_argument("--json", help="write the JSON result here")
    d.add_argument("--quiet", action="store_true", help="no progress lines")
    d.set_defaults(func=cmd_demo)

    _add_design_parser(sub)
    _add_bench_parser(sub)
    return p


def _engine_error(module: str, name: str) -> tuple[type[BaseException], ...]:
    """Return the engine's exception class ``module.name`` to catch, or nothing if ``module`` was never imported.

    An exception of a class whose module this process never imported cannot have been raised, so the handlers of
    :func:`main` name the engine's exceptions without importing the engine (``check`` needs no GA).
    """
    mod = sys.modules.get(module)
    return (getattr(mod, name),) if mod is not None else ()


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except _engine_error("bayes_cad_ros.core.genetic", "ZeroProbability") as exc:
        # a valid scene whose task nothing in its search box can meet: the answer is "infeasible", not a bug
        print(f"bayes-cad: the answer is not good: {exc}", file=sys.stderr)
        return EXIT_NOT_GOOD
    except (BayesCadError, OSError) + _engine_error("bayes_cad_ros.core.graph", "GraphError") as exc:
        # the input's fault (a scene, contacts, a bag, a result, a file named here): one line
        print(f"bayes-cad: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception:
        print(BUG_HINT, file=sys.stderr)
        raise


if __name__ == "__main__":
    sys.exit(main())
