"""Style: flake8 (125 columns) and pep257 docstrings with ament_pep257's ignore list (see setup.cfg)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TREES = ["bayes_cad_ros", "test", "tools", "setup.py"]


def _run(*args):
    return subprocess.run([sys.executable, "-m", *args, *TREES], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_flake8():
    out = _run("flake8")
    assert out.returncode == 0, out.stdout + out.stderr


def test_pep257_docstrings():
    out = _run("pydocstyle")
    assert out.returncode == 0, out.stdout + out.stderr
