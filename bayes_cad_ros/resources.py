"""Finding shipped files (config/, msg_examples/) from a checkout or an installed package."""

import os
import sys

PACKAGE = "bayes_cad_ros"


def share_dirs():
    """Candidate roots holding config/ and msg_examples/, most specific first."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    dirs = [os.getcwd(), here]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if prefix:
            dirs.append(os.path.join(prefix, "share", PACKAGE))
    return dirs


def find(relpath):
    """Absolute path of a shipped file given relative to the package root (or as is)."""
    if os.path.isabs(relpath) or os.path.exists(relpath):
        return os.path.abspath(relpath)
    for d in share_dirs():
        p = os.path.join(d, relpath)
        if os.path.exists(p):
            return p
    raise FileNotFoundError(f"{relpath}: not found in the working directory or the package share directory")
