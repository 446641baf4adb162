"""ROS packaging: package.xml declares what the package imports, the launch file and licence ship, colcon works."""

import ast
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = "bayes_cad_ros"

# top-level import -> the package.xml key that provides it (rosdep keys for Python libraries)
PROVIDED_BY = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "mpl_toolkits": "python3-matplotlib", "urdf_parser_py": "urdfdom_py",
    "rclpy": "rclpy", "std_msgs": "std_msgs", "sensor_msgs": "sensor_msgs", "geometry_msgs": "geometry_msgs",
    "std_srvs": "std_srvs", "visualization_msgs": "visualization_msgs", "diagnostic_msgs": "diagnostic_msgs",
    "builtin_interfaces": "builtin_interfaces", "rcl_interfaces": "rcl_interfaces", "tf2_msgs": "tf2_msgs",
    "ament_index_python": "ament_index_python", "threadpoolctl": "python3-threadpoolctl",
}
# pip-only dependencies (no rosdep key; pinned in requirements.lock, named in a package.xml comment)
PIP_ONLY = {"mcap", "mcap_ros2", "rosbags", "numba", "dask", "distributed"}


def _read(*parts):
    return pathlib.Path(ROOT, *parts).read_text(encoding="utf-8")


def _package_xml():
    return ET.parse(os.path.join(ROOT, "package.xml")).getroot()


def _third_party_imports():
    """Top-level modules imported anywhere in the package (not the standard library, not the package)."""
    stdlib = set(sys.stdlib_module_names)
    found = {}
    for dirpath, _, files in os.walk(os.path.join(ROOT, PKG)):
        for fn in files:
            if not fn.endswith(".py"):
                continue
            path = os.path.join(dirpath, fn)
            for node in ast.walk(ast.parse(pathlib.Path(path).read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for n in names:
                    top = n.split(".")[0]
                    if top not in stdlib and top != PKG:
                        found.setdefault(top, os.path.relpath(path, ROOT))
    return found


def test_package_xml_declares_every_import():
    root = _package_xml()
    declared = {e.text.strip() for tag in ("depend", "exec_depend") for e in root.iter(tag)}
    comment = _read("package.xml")
    missing = []
    for mod, where in sorted(_third_party_imports().items()):
        if mod in PIP_ONLY:
            assert mod.split("_")[0] in comment, f"{mod} (imported in {where}) is not named in package.xml's pip note"
            continue
        assert mod in PROVIDED_BY, f"{mod} (imported in {where}): add its package.xml key to PROVIDED_BY"
        if PROVIDED_BY[mod] not in declared:
            missing.append(f"{PROVIDED_BY[mod]} (for {mod}, imported in {where})")
    assert not missing, "package.xml lacks exec_depend: " + ", ".join(missing)


def test_license_is_apache_and_matches_the_metadata():
    text = _read("LICENSE")
    assert "Apache License" in text and "Version 2.0, January 2004" in text and "END OF TERMS AND CONDITIONS" in text
    assert _package_xml().find("license").text.strip() == "Apache-2.0"
    assert "license='Apache-2.0'" in _read("setup.py")


def test_launch_file_starts_the_node_with_the_installed_parameters():
    path = os.path.join(ROOT, "launch", "bayes_cad.launch.xml")
    root = ET.parse(path).getroot()
    assert root.tag == "launch"
    args = {a.get("name"): a.get("default") for a in root.findall("arg")}
    node = root.find("node")
    assert node.get("pkg") == PKG
    setup_py = _read("setup.py")
    assert f"'{node.get('exec')} = {PKG}.ros.node:main'" in setup_py, "launch exec is not a console script"
    # the parameter file's node section must match the launched node's name, or ROS ignores it
    import yaml
    params = yaml.safe_load(_read("config", "bayes_cad.yaml"))
    assert node.get("name") in params
    assert args["params_file"] == f"$(find-pkg-share {PKG})/config/bayes_cad.yaml"
    for p in node.findall("param"):
        for ref in (p.get("from") or "", p.get("value") or ""):
            if ref.startswith("$(var "):
                assert ref[6:-1] in args, f"launch param uses undeclared arg {ref}"
    # installed (pip install . puts data_files under the venv's prefix; colcon under install/)
    share = os.path.join(sysconfig.get_paths()["data"], "share", PKG)
    if os.path.isdir(share):
        assert os.path.isfile(os.path.join(share, "launch", "bayes_cad.launch.xml"))
        assert os.path.isfile(os.path.join(share, "config", "bayes_cad.yaml"))
        assert os.path.isfile(os.path.join(share, "LICENSE"))


@pytest.mark.slow
def test_colcon_build_and_test_run_the_suite(tmp_path):
    """colcon build + colcon test of the package (a fast subset of the suite) reports real counts."""
    colcon = shutil.which("colcon", path=os.path.dirname(sys.executable)) or shutil.which("colcon")
    assert colcon, "colcon is pinned in requirements.lock: ./dev.sh installs it"
    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    os.symlink(ROOT, ws / "src" / PKG)
    env = os.environ.copy()
    env["COLCON_HOME"] = str(tmp_path / "colcon_home")     # no user defaults/mixins
    env.pop("PYTEST_ADDOPTS", None)
    run = dict(cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    b = subprocess.run([colcon, "build", "--base-paths", "src"], **run)
    assert b.returncode == 0, b.stdout + b.stderr
    assert (ws / "install" / PKG / "share" / PKG / "launch" / "bayes_cad.launch.xml").is_file()
    t = subprocess.run([colcon, "test", "--base-paths", "src", "--pytest-args", "test/test_poses.py"], **run)
    assert t.returncode == 0, t.stdout + t.stderr
    r = subprocess.run([colcon, "test-result", "--test-result-base", "build", "--all"], **run)
    summary = [line for line in r.stdout.splitlines() if line.startswith("Summary:")]
    assert summary, r.stdout + r.stderr
    n_tests = int(summary[-1].split()[1])
    n_poses = sum(1 for line in _read("test", "test_poses.py").splitlines() if line.startswith("def test_"))
    assert n_tests >= n_poses > 0 and " 0 errors, 0 failures" in summary[-1], summary[-1]


# tf2_msgs/msg/TFMessage's type hash as every ROS 2 (Jazzy and later) graph announces it, e.g. for
# robot_state_publisher's /tf: equal hashes mean the subset built by tools/build_tf2_msgs.sh is the same
# type on the wire as an apt install's tf2_msgs
TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


def test_tf2_msgs_built_here_is_the_ros_type():
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage
    from geometry_msgs.msg import TransformStamped

    import tf2_msgs
    share = pathlib.Path(tf2_msgs.__file__).parents[4] / "share" / "tf2_msgs" / "msg" / "TFMessage.json"
    if share.is_file():      # built here (an apt install ships the real package and its own index)
        import json
        hashes = {h["type_name"]: h["hash_string"] for h in json.loads(share.read_text())["type_hashes"]}
        assert hashes["tf2_msgs/msg/TFMessage"] == TF_MESSAGE_HASH
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "world", "box"
    t.transform.translation.x, t.transform.rotation.w = 0.9, 1.0
    back = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(serialize_message(TFMessage(transforms=[t])),
                                                            "tf2_msgs/msg/TFMessage")
    assert back.transforms[0].child_frame_id == "box" and back.transforms[0].transform.translation.x == 0.9
