"""ROS 2 message definitions as MCAP ``ros2msg`` schema text, read from the installed .msg files.

The schema of a type is its ``.msg`` text followed, for each dependency, by a line of 80
``=``, ``MSG: pkg/Type`` and that type's text (the rosbag2 convention, which
``mcap_ros2`` and ``rosbags`` parse).  The files come from ``<prefix>/share/<pkg>/msg`` of
the ROS installation: the venv's ``share`` for the PyPI wheels, ``/opt/ros/<distro>``
for apt installs (any prefix of ``AMENT_PREFIX_PATH``).
"""

import functools
import os
import re
import sys

BUILTINS = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
            "int64", "uint64", "string", "wstring"}


def _prefixes():
    out = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    out += [sys.prefix, "/opt/ros/jazzy"]
    return out


@functools.lru_cache(maxsize=None)
def msg_text(pkg, name):
    """Return the .msg text of ``pkg/msg/name``; FileNotFoundError naming where it looked."""
    tried = []
    for prefix in _prefixes():
        path = os.path.join(prefix, "share", pkg, "msg", f"{name}.msg")
        tried.append(path)
        if os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                return f.read()
    raise FileNotFoundError(f"message definition {pkg}/msg/{name} not found (looked in {tried[:3]} ...)")


def _deps(pkg, text):
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line.split()[0]:
            continue
        parts = line.split()
        if len(parts) < 2 or re.match(r"^[A-Z0-9_]+$", parts[1]) and "=" in line:
            continue
        t = re.sub(r"\[.*\]$", "", parts[0])
        t = re.sub(r"<=\d+$", "", t)
        if t in BUILTINS:
            continue
        if "/" in t:
            p, _, n = t.partition("/")
            n = n.split("/")[-1]
        else:
            p, n = pkg, t
        if p == "Header" or n == "Header" and p == pkg and pkg != "std_msgs":
            p, n = "std_msgs", "Header"
        out.append((p, n))
    return out


@functools.lru_cache(maxsize=None)
def schema_text(datatype):
    """``ros2msg`` schema text for ``pkg/msg/Type`` (or ``pkg/Type``) with its dependencies."""
    pkg, _, name = datatype.partition("/")
    name = name.split("/")[-1]
    top = msg_text(pkg, name)
    seen, order, stack = {(pkg, name)}, [], list(reversed(_deps(pkg, top)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        order.append(dep)
        stack.extend(reversed(_deps(dep[0], msg_text(*dep))))
    parts = [top.rstrip("\n")]
    for p, n in order:
        parts.append("=" * 80 + f"\nMSG: {p}/{n}\n" + msg_text(p, n).rstrip("\n"))
    return "\n".join(parts) + "\n"
