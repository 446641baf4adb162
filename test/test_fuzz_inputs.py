"""Scene and contact-file fuzz: every malformed input ends with exit 2 and one message, in <= 10 s (issue 15).

Several hundred cases are generated (seeded) from the shipped scenes and contacts: numbers made
non-finite, absurd or denormal, values of the wrong type, mappings and lists swapped for
scalars, duplicate keys, alias bombs, tags, deep nesting, unbalanced brackets, bytes that are
not UTF-8, files too large or with too many contacts, and special files (the zero device, a
FIFO, a directory) in place of a scene, a URDF or a contact file; for the URDF, non-finite
origins, no root, cycles, entity bombs and xacro; for ``render``, result documents that are not
results.  Each is run through the command line
(``bayes-cad solve`` in this process, with a 20 s alarm so that a hang fails instead of
blocking) and must exit with status 2 and exactly one line on stderr that names the file,
within 10 s.  Every case is malformed by construction; a case that passes shows a gap.
"""

import copy
import io
import json
import os
import signal
import time
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest
import yaml

from bayes_cad_ros import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = {name: os.path.join(ROOT, "config", "scenes", f"{name}.yaml")
          for name in ("paper_calibration", "pose_goal", "paper_two_arm_ik")}
CONTACTS = os.path.join(ROOT, "msg_examples", "paper_contacts.yaml")
URDF = os.path.join(ROOT, "config", "urdf", "rx90.urdf")
NUMERIC_KEYS = {"tx", "ty", "tz", "rx", "ry", "rz", "alpha", "offset", "d", "a", "low", "high", "mu", "sigma", "value",
                "scale", "lower", "radius", "length", "rectangle", "pose", "limits", "default", "bounds", "values"}
BAD_NUMBERS = ["'1e999'", "1e999", ".nan", "-.inf", "'1e308*10*x'", "1e300", "-1.0e+300",
               "'" + "(" * 500 + "1" + ")" * 500 + "'", "'" + "1+" * 6000 + "1'"]
BAD_TYPES = ["true", "null", "[1, 2]", "{a: 1}", "'abc'"]
BOMB = "".join(f"  {n}: &{n} [{', '.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefgh", "bcdefghi"))


class Case:
    """One malformed input: the command line and the file its message must name."""

    def __init__(self, kind, args, names):
        self.kind, self.args, self.names = kind, args, names


def leaves(doc, path=()):
    """Paths of the scalar leaves of a YAML document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from leaves(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from leaves(v, path + (i,))
    else:
        yield path, doc


def containers(doc, path=()):
    if isinstance(doc, (dict, list)):
        if path:
            yield path, doc
        for k, v in (doc.items() if isinstance(doc, dict) else enumerate(doc)):
            yield from containers(v, path + (k,))


def numeric(path, value):
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    return isinstance(value, str) and any(isinstance(k, str) and k in NUMERIC_KEYS for k in path[-2:])


def put(doc, path, text):
    """The document as YAML with the value at ``path`` replaced by the YAML ``text``."""
    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = "__FUZZ__"
    return yaml.safe_dump(d, width=10 ** 6).replace("'__FUZZ__'", text).replace("__FUZZ__", text)


def text_mutations(text, rng):
    """Malformed versions of a YAML text: duplicate key, bomb, tag, depth, bracket, encoding."""
    lines = text.splitlines()
    keyed = [i for i, ln in enumerate(lines) if ":" in ln and not ln.lstrip().startswith(("-", "#"))
             and ln.split(":")[0].strip() and not ln.split(":")[0].strip().startswith(("{", "["))]
    i = int(rng.choice(keyed))
    yield "duplicate key", "\n".join(lines[:i + 1] + [lines[i]] + lines[i + 1:]) + "\n"
    yield "alias bomb", text + "bomb:\n  a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + BOMB
    yield "tag", text + "evil: !!python/object/apply:os.system ['echo pwned']\n"
    yield "deep nesting", text + "deep: " + "[" * 300 + "]" * 300 + "\n"
    j = int(rng.choice(keyed))
    yield "unbalanced bracket", "\n".join(lines[:j] + [lines[j].split(":")[0] + ": [1, 2"] + lines[j + 1:]) + "\n"
    yield "two documents", text + "---\nlinks: {}\n"
    yield "not utf-8", text.encode() + b"\nname: \xff\xfe\n"


def write(tmp, name, data):
    path = tmp / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return str(path)


def scene_cases(tmp, rng):
    out = []
    for sname, spath in SCENES.items():
        with open(spath) as f:
            text = f.read()
        text = text.replace("../urdf/rx90.urdf", URDF)          # the copies live elsewhere
        doc = yaml.safe_load(text)
        extra = ["--contacts", CONTACTS] if sname == "paper_calibration" else []
        nums = [p for p, v in leaves(doc) if numeric(p, v)]
        for k, path in enumerate(rng.permutation(len(nums))[:30]):
            bad = BAD_NUMBERS[k % len(BAD_NUMBERS)] if k % 3 else BAD_TYPES[k % len(BAD_TYPES)]
            f = write(tmp, f"{sname}_num{k}.yaml", put(doc, nums[path], bad))
            out.append(Case("number or type", ["solve", f, "--quiet", *extra], [f]))
        sigmas = [p for p, v in leaves(doc) if p[-1] in ("sigma", "scale")]
        for k, path in enumerate(sigmas[:4]):
            for bad in ("5.0e-324", "0", "-1.0"):
                f = write(tmp, f"{sname}_sigma{k}_{bad}.yaml", put(doc, path, bad))
                out.append(Case("spread", ["solve", f, "--quiet", *extra], [f]))
        conts = list(containers(doc))
        for k, path in enumerate(rng.permutation(len(conts))[:12]):
            p, v = conts[path]
            bad = "42" if k % 2 else ("[1, 2]" if isinstance(v, dict) else "{a: 1}")
            f = write(tmp, f"{sname}_shape{k}.yaml", put(doc, p, bad))
            out.append(Case("container swapped", ["solve", f, "--quiet", *extra], [f]))
        for k, (kind, bad) in enumerate(text_mutations(text, rng)):
            f = write(tmp, f"{sname}_text{k}.yaml", bad)
            out.append(Case(kind, ["solve", f, "--quiet", *extra], [f]))
        for k, (key, bad) in enumerate((("population", "100.5"), ("population", "1.0e+9"), ("seed", "-1"),
                                        ("n0", "'many'"), ("alpha", ".nan"), ("dT", "1.0e-300"), ("t_max", "1e999"),
                                        ("mutation", "2"), ("tournament", "true"), ("n_max", "1"))):
            ga = {"population", "n0", "alpha", "dT", "t_max", "mutation", "tournament", "n_max"}
            d = copy.deepcopy(doc)
            d.setdefault("solver", {})
            if key in ga:
                d["solver"]["ga"] = {key: "__FUZZ__"}
            else:
                d["solver"][key] = "__FUZZ__"
            f = write(tmp, f"{sname}_solver{k}.yaml", yaml.safe_dump(d).replace("__FUZZ__", bad).replace("'", ""))
            out.append(Case("solver option", ["solve", f, "--quiet", *extra], [f]))
    return out


def urdf_cases(tmp):
    with open(SCENES["pose_goal"]) as f:
        doc = yaml.safe_load(f)
    with open(URDF) as f:
        urdf = f.read()
    fifo = tmp / "robot_fifo.urdf"
    os.mkfifo(fifo)
    bad_xml = {
        "inf origin": urdf.replace('xyz="0 0 0.41999999999999998"', 'xyz="0 0 inf"'),
        "nan rpy": urdf.replace('rpy="0 0 1.5707963267948966"', 'rpy="0 nan 1.5707963267948966"', 1),
        "no root": urdf.replace('<link name="base_link"/>', '<link name="base_link"/><joint name="loop" '
                                'type="fixed"><parent link="flange"/><child link="base_link"/></joint>'),
        "entity bomb": '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "lol"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;">'
                       '<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;">]><robot name="&c;"><link name="base_link"/></robot>',
        "xacro": '<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="r"><xacro:include filename="x.xacro"/>'
                 '<link name="base_link"/></robot>',
        "not xml": "\x00\x01 this is not a robot",
        "truncated": urdf[:len(urdf) // 2],
        "huge limit": urdf.replace('upper="2.9670597283903604"', 'upper="1e999"', 1),
        "bad axis": urdf.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1),
        "unknown joint type": urdf.replace('type="revolute"', 'type="ball"', 1),
    }
    paths = {k: write(tmp, f"robot_{i}.urdf", v) for i, (k, v) in enumerate(bad_xml.items())}
    paths.update({"zero device": "/dev/zero", "null device": "/dev/null", "fifo": str(fifo), "directory": str(tmp),
                  "missing": str(tmp / "missing.urdf"),
                  "too large": write(tmp, "big.urdf", urdf + "<!--" + "x" * (17 * 2 ** 20) + "-->"),
                  "not utf-8": write(tmp, "latin.urdf", urdf.encode() + b"\xff\xfe")})
    out = []
    for k, (kind, p) in enumerate(paths.items()):
        d = copy.deepcopy(doc)
        d["robots"]["arm"]["urdf"]["path"] = p
        f = write(tmp, f"urdf_case{k}.yaml", yaml.safe_dump(d))
        out.append(Case(f"urdf: {kind}", ["solve", f, "--quiet"], [f]))
        inline = copy.deepcopy(doc)
        if kind in bad_xml:
            inline["robots"]["arm"]["urdf"] = {"xml": bad_xml[kind], "base_link": "base_link", "tip_link": "flange"}
            f = write(tmp, f"urdf_inline{k}.yaml", yaml.safe_dump(inline))
            out.append(Case(f"urdf inline: {kind}", ["solve", f, "--quiet"], [f]))
    for kind, p in (("scene fifo", str(tmp / "scene_fifo.yaml")), ("scene device", "/dev/zero"),
                    ("scene directory", str(tmp)), ("scene too large", None)):
        if kind == "scene fifo":
            os.mkfifo(p)
        if p is None:
            p = write(tmp, "huge_scene.yaml", "# " + "x" * (17 * 2 ** 20) + "\n")
        out.append(Case(kind, ["solve", p, "--quiet"], [p]))
    return out


def contact_cases(tmp, rng):
    with open(CONTACTS) as f:
        text = f.read()
    doc = yaml.safe_load(text)
    scene = SCENES["paper_calibration"]
    out = []

    def add(kind, data, name):
        f = write(tmp, name, data)
        out.append(Case(kind, ["solve", scene, "--contacts", f, "--quiet"], [f]))
    positions = [p for p, v in leaves(doc) if "position" in p]
    for k, i in enumerate(rng.permutation(len(positions))[:24]):
        bad = (BAD_NUMBERS + BAD_TYPES)[k % (len(BAD_NUMBERS) + len(BAD_TYPES))]
        add("reading", put(doc, positions[i], bad), f"c_pos{k}.yaml")
    for k, (key, bad) in enumerate((("sec", "1.5"), ("sec", "4294967296"), ("sec", "'x'"), ("sec", "true"),
                                    ("nanosec", "-1"), ("nanosec", "1000000000"), ("nanosec", "0.5"))):
        add("stamp", put(doc, (k % len(doc), "header", "stamp", key), bad), f"c_stamp{k}.yaml")
    for k, bad in enumerate(("7", "''", "bottom", "null", "[1]")):
        add("frame_id", put(doc, (k, "header", "frame_id"), bad), f"c_face{k}.yaml")
    for k, bad in enumerate(("[j1, j2]", "[j1, j1, j3, j4, j5, j6]", "[j1, 5, j3, j4, j5, j6]",
                             "[j1, j2, j3, j4, j5, j9]", "j1", "null")):
        add("names", put(doc, (k, "name"), bad), f"c_name{k}.yaml")
    add("unknown key", text.replace("  name: [j1", "  colour: red\n  name: [j1", 1), "c_key.yaml")
    for k, (kind, bad) in enumerate(text_mutations(text, rng)):
        add(kind, bad, f"c_text{k}.yaml")
    for k, bad in enumerate(("{a: 1}\n", "42\n", "", "- 1\n- 2\n")):
        add("not a list of messages", bad, f"c_top{k}.yaml")
    add("too many contacts", "- {header: {frame_id: top}}\n" * 10_001, "c_many.yaml")
    add("a million contacts", "- {header: {frame_id: top}, name: [j1], position: [0]}\n" * 1_000_000, "c_million.yaml")
    add("too large", "# " + "x" * (9 * 2 ** 20) + "\n", "c_big.yaml")
    fifo = tmp / "contacts_fifo.yaml"
    os.mkfifo(fifo)
    for kind, p in (("contacts fifo", str(fifo)), ("contacts device", "/dev/zero"), ("missing", str(tmp / "no.yaml"))):
        out.append(Case(kind, ["solve", scene, "--contacts", p, "--quiet"], [p]))
    return out


class Hang(BaseException):
    """Raised by the alarm: not an OSError or Exception, so no handler of the code under test swallows it."""


def result_cases(tmp):
    """``bayes-cad render`` with result documents that are not results."""
    with open(SCENES["pose_goal"]) as f:
        text = f.read().replace("../urdf/rx90.urdf", URDF)
    scene = write(tmp, "render_scene.yaml", text)
    good = {"problem": "p", "parameters": [{"name": f"j{i}", "map": 0.1} for i in range(1, 7)]}
    docs = {"not json": "{parameters: [", "deep": "[" * 100_000 + "]" * 100_000, "a list": "[1, 2]",
            "parameters not a list": '{"parameters": 5}', "parameter not a mapping": '{"parameters": [1, 2]}',
            "map not a number": '{"parameters": [{"name": "j1", "map": "x"}]}',
            "map infinite": '{"parameters": [{"name": "j1", "map": 1e999}]}',
            "foreign": '{"parameters": [{"name": "q", "map": 0.0}]}',
            "samples ragged": json.dumps(dict(good, samples=[[0.0] * 5])),
            "log_posterior text": json.dumps(dict(good, log_posterior="high")),
            "precision junk": json.dumps(dict(good, precision={"tz": {"std": "wide"}})), "not utf-8": b"\xff\xfe{}"}
    out = []
    for k, (kind, data) in enumerate(docs.items()):
        f = write(tmp, f"result{k}.json", data)
        out.append(Case(f"result: {kind}", ["render", scene, "--result", f, "-o", str(tmp / "r.png")], [f]))
    fifo = tmp / "result_fifo.json"
    os.mkfifo(fifo)
    for kind, f in (("result fifo", str(fifo)), ("result device", "/dev/zero")):
        out.append(Case(kind, ["render", scene, "--result", f, "-o", str(tmp / "r.png")], [f]))
    return out


def run_case(case):
    err, std = io.StringIO(), io.StringIO()

    def alarm(signum, frame):
        raise Hang("no answer within 20 s")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(20)
    t0 = time.perf_counter()
    try:
        with redirect_stderr(err), redirect_stdout(std):
            code = cli.main(case.args)
    except Hang as exc:
        code, err = None, io.StringIO(str(exc))
    except Exception as exc:            # a bug: the command line lets it through with its traceback
        code, err = 1, io.StringIO(f"{err.getvalue()}\n{type(exc).__name__}: {exc}")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return code, err.getvalue(), time.perf_counter() - t0


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_every_malformed_scene_and_contact_file_is_exit_2_and_one_message(tmp_path):
    rng = np.random.default_rng(15)
    cases = scene_cases(tmp_path, rng) + urdf_cases(tmp_path) + contact_cases(tmp_path, rng) + result_cases(tmp_path)
    assert len(cases) >= 200
    bad, times = [], []
    for case in cases:
        code, err, seconds = run_case(case)
        times.append(seconds)
        lines = err.strip().splitlines()
        ok = (code == 2 and len(lines) == 1 and lines[0].startswith("bayes-cad: error: ") and seconds <= 10.0
              and any(n in lines[0] or os.path.basename(n) in lines[0] for n in case.names))
        if not ok:
            bad.append(f"{case.kind}: {case.args[1:]} -> exit {code} in {seconds:.1f} s: {err.strip()[:300]!r}")
    print(f"\nfuzz: {len(cases)} cases, {len(cases) - len(bad)} exit 2 with one message; max {max(times):.2f} s, "
          f"median {float(np.median(times)):.3f} s")
    assert not bad, f"{len(bad)} of {len(cases)} cases:\n" + "\n".join(bad[:30])
