"""Running the command line from the source tree, as the CLI tests do."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def source_env():
    """Return the environment with this checkout first on PYTHONPATH (the source, not an installed copy)."""
    env = os.environ.copy()
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_cli(*args, cwd=None, timeout=300):
    """Run ``python -m bayes_cad_ros ARGS`` on the source tree; returns the CompletedProcess (text output)."""
    return subprocess.run([sys.executable, "-m", "bayes_cad_ros", *args], capture_output=True, text=True,
                          env=source_env(), cwd=cwd, timeout=timeout)
