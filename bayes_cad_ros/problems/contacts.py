"""Touch-probe contacts: the measurement record, and its YAML layout.

A contact is what the node's ``contacts`` topic carries (``sensor_msgs/JointState``):
the touched face in ``header.frame_id``, the time of contact in ``header.stamp``, and the
arm's joint readings in ``name``/``position`` (rad).  The YAML layout is that message
written out, one list item per contact::

    - header: {stamp: {sec: 0, nanosec: 0}, frame_id: "+x"}
      name: [j1, j2, j3, j4, j5, j6]
      position: [0.1, -0.2, 0.3, 0.0, 0.5, 0.0]
"""

import math
from dataclasses import dataclass, field

import numpy as np
import yaml


class ContactFileError(ValueError):
    """A contact file that cannot be read, with the file and item named."""


@dataclass
class Contact:
    """One touch-probe contact."""

    face: str
    joint_names: list
    positions: np.ndarray
    stamp: float = 0.0
    meta: dict = field(default_factory=dict)

    def reading(self, joint_names):
        """Joint readings in the order of ``joint_names`` (KeyError naming a missing joint)."""
        index = {n: i for i, n in enumerate(self.joint_names)}
        missing = [n for n in joint_names if n not in index]
        if missing:
            raise KeyError(f"contact on {self.face!r} lacks joints {missing}")
        return np.array([self.positions[index[n]] for n in joint_names], dtype=float)

    def to_msg_dict(self):
        """Return the JointState layout as plain data."""
        sec = int(math.floor(self.stamp))
        return {"header": {"stamp": {"sec": sec, "nanosec": int(round((self.stamp - sec) * 1e9))},
                           "frame_id": self.face},
                "name": list(self.joint_names),
                "position": [float(v) for v in self.positions]}


def contact_from_msg_dict(d, where="contact"):
    """Validate one message-layout dict into a Contact; errors name ``where`` and the key."""
    if not isinstance(d, dict):
        raise ContactFileError(f"{where}: expected a mapping with header/name/position, got {type(d).__name__}")
    unknown = set(d) - {"header", "name", "position", "velocity", "effort"}
    if unknown:
        raise ContactFileError(f"{where}: unknown keys {sorted(unknown)}")
    header = d.get("header")
    if not isinstance(header, dict) or not isinstance(header.get("frame_id"), str) or not header["frame_id"]:
        raise ContactFileError(f"{where}.header.frame_id: expected the touched face name (a string)")
    stamp = header.get("stamp", {"sec": 0, "nanosec": 0})
    try:
        t = float(stamp.get("sec", 0)) + 1e-9 * float(stamp.get("nanosec", 0))
    except (AttributeError, TypeError, ValueError):
        raise ContactFileError(f"{where}.header.stamp: expected {{sec: int, nanosec: int}}") from None
    names = d.get("name", [])
    pos = d.get("position", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ContactFileError(f"{where}.name: expected a list of joint names")
    if not isinstance(pos, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos):
        raise ContactFileError(f"{where}.position: expected a list of numbers (rad)")
    if len(names) != len(pos):
        raise ContactFileError(f"{where}: name has {len(names)} entries but position has {len(pos)}")
    if not all(math.isfinite(v) for v in pos):
        raise ContactFileError(f"{where}.position: values must be finite")
    return Contact(header["frame_id"], list(names), np.array(pos, dtype=float), t)


def load_contacts_yaml(path):
    """Read a YAML list of contact messages (safe loader)."""
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except OSError as exc:
        raise ContactFileError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ContactFileError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, list):
        raise ContactFileError(f"{path}: expected a list of contact messages")
    return [contact_from_msg_dict(item, f"{path}: [{i}]") for i, item in enumerate(data)]


def save_contacts_yaml(path, contacts, comment=None):
    """Write contacts in the message layout, one flow-style header per item."""
    lines = []
    if comment:
        lines.extend(f"# {c}" for c in comment.splitlines())
    for c in contacts:
        d = c.to_msg_dict()
        h = d["header"]
        lines.append(f"- header: {{stamp: {{sec: {h['stamp']['sec']}, nanosec: {h['stamp']['nanosec']}}}, "
                     f"frame_id: \"{h['frame_id']}\"}}")
        lines.append(f"  name: [{', '.join(d['name'])}]")
        lines.append(f"  position: [{', '.join(repr(v) for v in d['position'])}]")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
