"""Finding shipped files (``config/``, ``msg_examples/``): the package share first.

An installed package has its data files under ``<prefix>/share/bayes_cad_ros`` (an
ament index entry, so ``ament_index_python`` finds them on ``AMENT_PREFIX_PATH``; a
virtual environment's ``sys.prefix`` otherwise).  A source checkout that is run without
installing falls back to the tree beside the package.  The current directory is the last
place looked at, so a stray ``config/`` where the user stands never shadows the shipped one.
"""

import os
import sys

PACKAGE = "bayes_cad_ros"


def share_dirs() -> list[str]:
    """Return the candidate roots holding ``config/`` and ``msg_examples/``, in search order."""
    dirs = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            dirs.append(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, OSError):   # not in the index, or AMENT_PREFIX_PATH unset
            pass
    except ImportError:              # a plain Python install without the ament index
        pass
    dirs.append(os.path.join(sys.prefix, "share", PACKAGE))
    dirs.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))     # a source checkout
    dirs.append(os.getcwd())
    return list(dict.fromkeys(dirs))


def find(relpath: str) -> str:
    """Return the absolute path of a shipped file.

    Parameters
    ----------
    relpath : str
        Relative to the package root (``config/scenes/paper_calibration.yaml``), or an
        absolute path (returned as is when it exists).

    Returns
    -------
    str

    Raises
    ------
    FileNotFoundError
        Naming the places searched.
    """
    if os.path.isabs(relpath):
        if os.path.exists(relpath):
            return relpath
        raise FileNotFoundError(f"{relpath}: no such file")
    dirs = share_dirs()
    for d in dirs:
        p = os.path.join(d, relpath)
        if os.path.exists(p):
            return os.path.abspath(p)
    raise FileNotFoundError(f"{relpath}: not found in {dirs}")
