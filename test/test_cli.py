"""The command line: solve / check / demo, JSON schema, exit status on errors."""

import json
import os
import re
import subprocess
import sys

import pytest

from bayes_cad_ros.io.bag import write_contacts
from bayes_cad_ros.problems.contacts import load_contacts_yaml
from cli_helpers import run_cli, source_env

run = run_cli


@pytest.fixture(scope="module")
def paths(repo_root):
    return {"scene": os.path.join(repo_root, "config", "scenes", "paper_calibration.yaml"),
            "contacts": os.path.join(repo_root, "msg_examples", "paper_contacts.yaml")}


def test_check_prints_the_complexity(paths):
    out = run("check", paths["scene"], "--contacts", paths["contacts"])
    assert out.returncode == 0, out.stderr
    assert "cycles                      10" in out.stdout and "inequality_constraints      40" in out.stdout


def test_solve_from_yaml_and_from_mcap_agree_and_write_the_json(paths, tmp_path):
    bag = tmp_path / "contacts.mcap"
    write_contacts(str(bag), load_contacts_yaml(paths["contacts"]))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    ra = run("solve", paths["scene"], "--contacts", paths["contacts"], "--seed", "3", "--json", str(a))
    rb = run("solve", paths["scene"], "--contacts", str(bag), "--seed", "3", "--json", str(b), "--quiet")
    assert ra.returncode == 0 and rb.returncode == 0, ra.stderr + rb.stderr
    assert "gen" in ra.stderr and "best log p" in ra.stderr          # progress on the terminal
    assert "95% interval" in ra.stdout
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert [p["map"] for p in da["parameters"]] == [p["map"] for p in db["parameters"]]
    assert da["problem"] == "paper_calibration" and da["seed"] == 3
    for p in da["parameters"]:
        assert set(p) >= {"name", "unit", "map", "std", "ci95"} and len(p["ci95"]) == 2
    assert set(da["complexity"]) >= {"integration_dim", "optimization_dim", "cycles", "frames", "inequality_constraints"}
    assert da["solve_seconds"] > 0 and da["evaluations"] > 0 and da["log_posterior_se"] > 0
    assert da["frames"][0]["frame"] == "box" and len(da["frames"][0]["covariance"]) == 36


@pytest.mark.parametrize("args,message", [
    (("solve", "missing.yaml"), "missing.yaml: cannot read"),
    (("check", "{scene}", "--contacts", "{bad_contacts}"), "position: expected a list of numbers"),
    (("solve", "{scene}"), "give them with --contacts"),
    (("solve", "{scene}", "--contacts", "{junk}"), "not an MCAP file"),
    (("play", "{junk}"), "not an MCAP file"),
    (("recover", "{junk}"), "not an MCAP file"),
    (("play", "{bad_contacts}"), "not an MCAP file"),
])
def test_errors_exit_non_zero_with_a_message(paths, tmp_path, args, message):
    bad = tmp_path / "bad.yaml"
    bad.write_text('- header: {frame_id: "+x"}\n  name: [j1]\n  position: [abc]\n')
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    args = [a.format(scene=paths["scene"], bad_contacts=bad, junk=junk) for a in args]
    out = run(*args)
    assert out.returncode != 0
    assert message in out.stderr and "Traceback" not in out.stderr


def test_demo_runs_the_papers_calibration(tmp_path):
    out = run("demo", "--quiet", "--json", str(tmp_path / "d.json"), cwd=str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "Complexity beside the paper's Table 2" in out.stdout and "in CI" in out.stdout
    assert json.loads((tmp_path / "d.json").read_text())["problem"] == "paper_calibration"


def test_bench_prints_the_example_table_and_a_scaling_row():
    out = run("bench", "--runs", "1", "--scaling", "10", "--coverage", "0", "--ik", "0")
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "host reference workload" in text and "median solve time" in text
    assert "Bayes MAP |error|, max" in text and "LS fit error" in text
    row = [ln.split() for ln in text.splitlines() if ln.strip().startswith("10 ")]
    assert row and float(row[0][1]) > 0 and float(row[0][3]) < 1024      # seconds, peak RSS MB


def test_a_bug_keeps_its_traceback_and_asks_to_be_reported(monkeypatch, capsys, paths):
    from bayes_cad_ros import cli
    from bayes_cad_ros.problems.contacts import ContactFileError

    def buggy(args):
        raise ZeroDivisionError("a bug")
    monkeypatch.setattr(cli, "cmd_check", buggy)
    with pytest.raises(ZeroDivisionError, match="a bug"):          # the traceback goes through
        cli.main(["check", paths["scene"]])
    assert "internal error" in capsys.readouterr().err and "report" in cli.BUG_HINT

    def bad_input(args):
        raise ContactFileError("x.yaml: [0].position: expected a list of numbers")
    monkeypatch.setattr(cli, "cmd_check", bad_input)
    assert cli.main(["check", paths["scene"]]) == 2                # the input's fault: one line, status 2
    err = capsys.readouterr().err
    assert err == "bayes-cad: error: x.yaml: [0].position: expected a list of numbers\n"
    out = run("solve", paths["scene"], "--seed", "-1")
    assert out.returncode == 2 and "non-negative integer" in out.stderr and "Traceback" not in out.stderr


def test_the_engines_errors_keep_their_exit_status(monkeypatch, capsys, paths):
    """main names GraphError and ZeroProbability without importing the engine; once it is imported they are caught."""
    from bayes_cad_ros import cli
    from bayes_cad_ros.core.genetic import ZeroProbability
    from bayes_cad_ros.core.graph import GraphError
    cases = ((GraphError("link 'a': unknown pose parameter 'tw'"), 2,
              "bayes-cad: error: link 'a': unknown pose parameter 'tw'"),
             (ZeroProbability("zero probability at every temperature"), 3,
              "bayes-cad: the answer is not good: zero probability at every temperature"))
    for exc, status, line in cases:
        def raise_it(args, exc=exc):
            raise exc
        monkeypatch.setattr(cli, "cmd_check", raise_it)
        assert cli.main(["check", paths["scene"]]) == status
        assert capsys.readouterr().err == line + "\n"
    # a module never imported cannot have raised its exception: nothing to catch
    assert cli._engine_error("bayes_cad_ros.core.genetic", "ZeroProbability") == (ZeroProbability,)
    assert cli._engine_error("bayes_cad_ros.no_such_module", "Error") == ()


def test_shipped_files_come_from_the_package_not_the_working_directory(monkeypatch, tmp_path):
    from bayes_cad_ros.resources import find
    stray = tmp_path / "msg_examples"
    stray.mkdir()
    (stray / "paper_contacts.yaml").write_text("[]\n")
    monkeypatch.chdir(tmp_path)
    for env in ("unset", "set"):
        if env == "unset":
            monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)   # ament_index_python raises then
        else:
            monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
        path = find("msg_examples/paper_contacts.yaml")
        assert os.path.isabs(path) and path != str(stray / "paper_contacts.yaml")
        assert len(load_contacts_yaml(path)) == 10
    with pytest.raises(FileNotFoundError, match="not found"):
        find("no/such/file.yaml")


def test_exit_status_is_documented_in_help():
    for args in (("--help",), ("solve", "--help")):
        out = run(*args)
        assert out.returncode == 0
        text = " ".join(out.stdout.split())
        assert "exit status:" in text and "0 success" in text and "2 bad input" in text
        assert "3 solved, but the answer is not good" in text


def test_an_unreachable_goal_is_not_a_success_and_exits_3(repo_root, tmp_path):
    """A pose goal 2.9 m beyond the arm's reach: the answer says so, and the exit status too."""
    with open(os.path.join(repo_root, "config", "scenes", "pose_goal.yaml")) as f:
        text = f.read()
    far = tmp_path / "far_goal.yaml"
    far.write_text(text.replace("tx: 0.55, ty: 0.25", "tx: 3.45, ty: 0.25").replace(
        "../urdf/rx90.urdf", os.path.join(repo_root, "config", "urdf", "rx90.urdf")))
    out = run("solve", str(far), "--quiet", "--json", str(tmp_path / "far.json"))
    assert out.returncode == 3, out.stderr
    assert "NOT SOLVED: infeasible task" in out.stdout and "the answer is not good" in out.stderr
    doc = json.loads((tmp_path / "far.json").read_text())
    assert doc["success"] is False and "out of reach" in doc["message"]
    assert doc["extra"]["task_miss"]["tx"] > 1000 and doc["extra"]["infeasible"]


def test_a_valid_scene_with_zero_probability_everywhere_exits_3_with_the_reason(paths, tmp_path):
    """Contact laws at the validator's lower bound (sigma 1e-12 m): nothing in the box meets them.

    It passes ``check``; the GA's initialisation cannot find a non-null individual at any
    temperature: an infeasible problem (exit 3, one line), not a bug's traceback (exit 1).
    """
    with open(paths["scene"]) as f:
        text = f.read()
    scene = tmp_path / "tight.yaml"
    scene.write_text(text.replace("tz: {type: half_gaussian, sigma: 0.0005}", "tz: {type: half_gaussian, sigma: 1.0e-12}"))
    assert "1.0e-12" in scene.read_text()
    assert run("check", str(scene), "--contacts", paths["contacts"]).returncode == 0
    out = run("solve", str(scene), "--contacts", paths["contacts"], "--quiet")
    assert out.returncode == 3, out.stderr
    assert "Traceback" not in out.stderr and "internal error" not in out.stderr
    assert "zero probability" in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_a_failed_calibration_exits_3(paths, tmp_path):
    """Every contact relabelled as a touch of the top face: no box fits them (zero probability)."""
    with open(paths["contacts"]) as f:
        text = f.read()
    bad = tmp_path / "top_only.yaml"
    bad.write_text(re.sub(r'frame_id: "[^"]*"', 'frame_id: "top"', text))
    out = run("solve", paths["scene"], "--contacts", str(bad), "--quiet", "--json", str(tmp_path / "r.json"))
    assert out.returncode == 3, out.stderr
    assert json.loads((tmp_path / "r.json").read_text())["success"] is False
    assert "Traceback" not in out.stderr


# what `check` must not import: the solver's stages, the compiled kernels, the MCAP reader, the URDF importer, the
# design and suggestion problems, the API facade, numpy.random (it draws nothing), scipy (0.2-0.3 s of imports),
# numba, ROS: `bayes-cad check` stays a cold start (issue 10)
NOT_FOR_CHECK = ("bayes_cad_ros.api", "bayes_cad_ros.core.model", "bayes_cad_ros.core.objective",
                 "bayes_cad_ros.core.posterior", "bayes_cad_ros.core.refine", "bayes_cad_ros.core.kernels",
                 "bayes_cad_ros.io.bag", "bayes_cad_ros.problems.design", "bayes_cad_ros.problems.suggest",
                 "bayes_cad_ros.scene.design", "bayes_cad_ros.scene.urdf", "numpy.random", "scipy", "numba", "rclpy",
                 "mcap", "rosbags")


@pytest.mark.parametrize("contacts", [False, True])
def test_check_imports_only_what_validation_needs(paths, contacts):
    # a fresh interpreter: in the suite's process earlier tests have imported everything
    args = ["check", paths["scene"]] + (["--contacts", paths["contacts"]] if contacts else [])
    code = ("import sys; from bayes_cad_ros import cli; status = cli.main(sys.argv[1:]); "
            "print('MODULES', *sorted(sys.modules)); sys.exit(status)")
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=source_env(),
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert f"contacts: {10 if contacts else 0} (joints" in out.stdout
    loaded = set(out.stdout.split("MODULES", 1)[1].split())
    # it did load and validate the scene (the test is not vacuous)...
    assert {"numpy", "bayes_cad_ros.scene.loader", "bayes_cad_ros.core.graph", "bayes_cad_ros.problems.contacts"} <= loaded
    # ...and nothing that only solving, bags, URDF robots or design need
    assert not {m for m in loaded if m in NOT_FOR_CHECK or m.startswith(tuple(f"{n}." for n in NOT_FOR_CHECK))}
