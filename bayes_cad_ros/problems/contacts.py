"""Touch-probe contacts: the measurement record, its validation, and its YAML layout.

A contact is what the node's ``contacts`` topic carries (``sensor_msgs/JointState``):
the touched artefact (a face of the scene) in ``header.frame_id``, the time of contact in
``header.stamp``, and the arm's joint readings in ``name``/``position`` (rad).  The YAML
layout is that message written out, one list item per contact::

    - header: {stamp: {sec: 0, nanosec: 0}, frame_id: "+x"}
      name: [j1, j2, j3, j4, j5, j6]
      position: [0.1, -0.2, 0.3, 0.0, 0.5, 0.0]

Validation lives here, once, for every path a contact takes (a file solved by the command
line, a message received by the node, a bag resumed): :class:`ContactValidator` answers
each contact with the normalised contact or a :class:`Rejected` value whose
:class:`Rejection` category is what the node counts; :func:`screen_contacts` applies the
node's policy to a whole list (duplicates are skipped, anything else is an error).

Contact files are untrusted input, read by :mod:`bayes_cad_ros.safe_input`: a regular
file of at most :data:`MAX_CONTACT_FILE_BYTES` and :data:`MAX_YAML_CONTACTS` contacts
(larger sessions are MCAP files), plain YAML data; stamps are integral ROS times, readings
finite and within :data:`MAX_READING`.  :func:`save_contacts_yaml` writes what
:func:`load_contacts_yaml` reads back exactly.
"""

import json
import math
from collections import Counter
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from ..errors import BayesCadError
from ..safe_input import YamlLimits, parse_yaml, read_text

MAX_CONTACT_FILE_BYTES = 8 * 2 ** 20
MAX_YAML_CONTACTS = 10_000        # a YAML file; the node records MCAP
MAX_CONTACTS = 100_000            # contacts of one solve, from any source
MAX_READING = 1e6                 # |joint reading| (rad or m): beyond it the arm's poses lose every digit
CONTACT_YAML = YamlLimits(max_depth=16, max_nodes=500_000, max_root_items=MAX_YAML_CONTACTS,
                          root_items="contacts (larger sessions are MCAP files)")


class ContactFileError(BayesCadError, ValueError):
    """A contact file that cannot be read, with the file and item named."""


class Rejection(StrEnum):
    """Why an input (a contact or a joint-state message) was refused: the counted category."""

    NO_MEASUREMENTS = "no_measurements"          # the scene takes no contacts (an IK task)
    UNKNOWN_FACE = "unknown_face"                # header.frame_id names no measured artefact
    NON_FINITE = "non_finite"                    # NaN or inf in a stamp or a reading
    OUT_OF_RANGE = "out_of_range"                # a reading beyond MAX_READING
    LENGTH_MISMATCH = "length_mismatch"          # name and position differ in length
    DUPLICATE_JOINT = "duplicate_joint"          # a joint name twice in one message
    UNKNOWN_JOINT = "unknown_joint"              # a joint the measuring arm does not have
    MISSING_JOINT = "missing_joint"              # a joint of the arm without a reading
    DUPLICATE = "duplicate"                      # the same contact as one already accepted
    OUTSIDE_BUFFER = "outside_buffer"            # stamp older than the joint-state buffer
    NO_JOINT_STATE_BRACKET = "no_joint_state_bracket"   # no joint states around the stamp
    # the node's ingestion (bayes_cad_ros.session, bayes_cad_ros.ros.ingest):
    MALFORMED = "malformed"                      # bytes that are no valid CDR of the type, or invalid UTF-8
    FUTURE_STAMP = "future_stamp"                # a joint state stamped too far ahead of the node's clock
    TOO_MANY_JOINTS = "too_many_joints"          # more joint names in one message than the buffer keeps
    OVERFLOW = "overflow"                        # the ingestion queue was full (the node could not keep up)


@dataclass(frozen=True)
class Rejected:
    """A refused input: its category (counted) and a sentence saying why (logged)."""

    category: Rejection
    reason: str


class ContactError(BayesCadError, ValueError):
    """A contact that does not fit the scene, raised where a list of contacts must all be used."""

    def __init__(self, rejected: Rejected, index: int | None = None) -> None:
        where = f"contact {index}: " if index is not None else ""
        super().__init__(f"{where}{rejected.reason}")
        self.rejected = rejected
        self.index = index

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.rejected, self.index))


@dataclass
class Contact:
    """One touch-probe contact.

    Attributes
    ----------
    face : str
        The touched artefact (``header.frame_id``), a face entity of the scene.
    joint_names : list of str
        Names of the joint readings, in message order (empty: take them from joint states).
    positions : ndarray, shape (n,)
        The joint readings (rad, m for prismatic joints).
    stamp : float
        Time of contact (s).
    meta : dict
        Provenance, e.g. ``{"from": "joint_states"}`` when the readings were interpolated;
        ``stamp_ns``: the exact stamp in integer nanoseconds when it was read from a message
        (a float of seconds keeps only ~0.2 us at today's epoch times).
    """

    face: str
    joint_names: list[str]
    positions: np.ndarray
    stamp: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    def reading(self, joint_names: Sequence[str]) -> np.ndarray:
        """Return the joint readings in the order of ``joint_names``.

        Parameters
        ----------
        joint_names : sequence of str
            The order wanted (a robot's moving joints).

        Returns
        -------
        ndarray, shape (len(joint_names),)

        Raises
        ------
        KeyError
            Naming the joints the contact lacks (validate first to get a :class:`Rejected`).
        """
        index = {n: i for i, n in enumerate(self.joint_names)}
        missing = [n for n in joint_names if n not in index]
        if missing:
            raise KeyError(f"contact on {self.face!r} lacks joints {missing}")
        return np.array([self.positions[index[n]] for n in joint_names], dtype=float)

    def to_msg_dict(self) -> dict[str, Any]:
        """Return the JointState layout as plain data (header, name, position).

        The stamp is the exact one it was read with (``meta["stamp_ns"]``) when that still
        matches ``stamp``, and is kept within builtin_interfaces/Time (int32 seconds,
        nanoseconds below 1e9) otherwise.
        """
        ns = self.meta.get("stamp_ns")
        if not isinstance(ns, int) or abs(ns * 1e-9 - self.stamp) > 1e-6 * max(1.0, abs(self.stamp)):
            sec = math.floor(self.stamp)
            ns = sec * 1_000_000_000 + int(round((self.stamp - sec) * 1e9))
        ns = min(max(ns, -2 ** 31 * 1_000_000_000), (2 ** 31) * 1_000_000_000 - 1)
        sec, nsec = divmod(ns, 1_000_000_000)
        return {"header": {"stamp": {"sec": sec, "nanosec": nsec},
                           "frame_id": self.face},
                "name": list(self.joint_names),
                "position": [float(v) for v in self.positions]}


# ---------------------------------------------------------------------- validation
def check_readings(names: Sequence[str], positions: Sequence[float] | np.ndarray) -> Rejected | None:
    """Check the shape of one message's readings: equal lengths, unique names, finite values.

    Shared by contacts and joint-state messages (:class:`~bayes_cad_ros.session.joint_buffer.JointBuffer`).

    Parameters
    ----------
    names : sequence of str
        ``JointState.name``.
    positions : sequence of float, shape (len(names),)
        ``JointState.position``.

    Returns
    -------
    Rejected or None
        None when the readings are usable.
    """
    if len(names) != len(positions):
        return Rejected(Rejection.LENGTH_MISMATCH, f"name has {len(names)} entries but position has {len(positions)}")
    if len(set(names)) != len(names):
        dups = sorted(n for n, k in Counter(names).items() if k > 1)
        return Rejected(Rejection.DUPLICATE_JOINT, f"duplicate joint names {dups}")
    if not np.all(np.isfinite(np.asarray(positions, dtype=float))):
        return Rejected(Rejection.NON_FINITE, "non-finite joint positions (NaN or inf)")
    return None


class ContactValidator:
    """What a contact must be for one scene: a known artefact, the arm's joints, finite values.

    Parameters
    ----------
    artefacts : collection of str or None
        Names a contact may touch (``header.frame_id``); None for a scene that takes no
        contacts (an IK task): every contact is then rejected ``no_measurements``.
    joint_names : sequence of str
        The measuring arm's moving joints; readings are reordered to this order.
    """

    def __init__(self, artefacts: Collection[str] | None, joint_names: Sequence[str] = ()) -> None:
        self.artefacts = None if artefacts is None else list(artefacts)
        self.joint_names = list(joint_names)

    @property
    def takes_contacts(self) -> bool:
        """False for a scene without measurements."""
        return self.artefacts is not None

    def header(self, artefact: object, stamp: float) -> Rejected | None:
        """Check the header of a contact message.

        Parameters
        ----------
        artefact : object
            ``header.frame_id``: must name one of the scene's artefacts.
        stamp : float
            Seconds; must be finite.

        Returns
        -------
        Rejected or None
            None when usable (``no_measurements``, ``unknown_face`` or ``non_finite`` otherwise).
        """
        if self.artefacts is None:
            return Rejected(Rejection.NO_MEASUREMENTS, "the scene has no touch-probe measurements (an IK task)")
        if not isinstance(artefact, str) or artefact not in self.artefacts:
            return Rejected(Rejection.UNKNOWN_FACE, f"unknown face {artefact!r} in header.frame_id; the scene's "
                                                    f"faces are {self.artefacts}")
        if not math.isfinite(stamp):
            return Rejected(Rejection.NON_FINITE, "non-finite stamp")
        return None

    def readings(self, contact: Contact) -> Contact | Rejected:
        """Check a contact's readings against the arm.

        Parameters
        ----------
        contact : Contact
            With readings (``joint_names``/``positions``) in any order.

        Returns
        -------
        Contact or Rejected
            The contact with its readings in the arm's joint order, or why not
            (``length_mismatch``, ``duplicate_joint``, ``unknown_joint``, ``missing_joint``,
            ``non_finite``).
        """
        bad = check_readings(contact.joint_names, contact.positions)
        if bad is not None and bad.category != Rejection.NON_FINITE:
            return bad                    # non-finite readings of joints we do not use are reported below
        unknown = [n for n in contact.joint_names if n not in self.joint_names]
        if unknown:
            return Rejected(Rejection.UNKNOWN_JOINT,
                            f"unknown joint names {unknown} (the arm's joints are {self.joint_names})")
        missing = [n for n in self.joint_names if n not in contact.joint_names]
        if missing:
            return Rejected(Rejection.MISSING_JOINT, f"missing joints {missing} (expected {self.joint_names})")
        q = contact.reading(self.joint_names)
        if not np.all(np.isfinite(q)):
            return Rejected(Rejection.NON_FINITE, "non-finite joint positions (NaN or inf)")
        if np.any(np.abs(q) > MAX_READING):
            return Rejected(Rejection.OUT_OF_RANGE, f"joint positions beyond +-{MAX_READING:g} (rad or m)")
        return Contact(contact.face, list(self.joint_names), q, contact.stamp, dict(contact.meta))

    def novel(self, contact: Contact, accepted: Iterable[Contact]) -> Rejected | None:
        """Reject a contact equal to an accepted one.

        Parameters
        ----------
        contact : Contact
            Normalised (:meth:`readings`).
        accepted : iterable of Contact
            The contacts accepted so far, normalised.

        Returns
        -------
        Rejected or None
            ``duplicate`` when one has the same face and stamp and readings within 1e-12.
        """
        for i, old in enumerate(accepted):
            if old.face == contact.face and old.stamp == contact.stamp and \
                    np.allclose(old.positions, contact.positions, atol=1e-12, rtol=0):
                return Rejected(Rejection.DUPLICATE, f"duplicate of accepted contact {i} on {contact.face!r} "
                                                     f"at {contact.stamp:.6f}")
        return None

    def check(self, contact: Contact, accepted: Iterable[Contact] = ()) -> Contact | Rejected:
        """Return the normalised contact, or why it cannot be used (header, readings, duplicate).

        Parameters
        ----------
        contact : Contact
            With its readings (a contact still waiting for joint states is the session's business).
        accepted : iterable of Contact
            Contacts accepted so far (normalised), for the duplicate check.

        Returns
        -------
        Contact or Rejected
        """
        bad = self.header(contact.face, contact.stamp)
        if bad is not None:
            return bad
        out = self.readings(contact)
        if isinstance(out, Rejected):
            return out
        return self.novel(out, accepted) or out


def screen_contacts(contacts: Iterable[Contact], validator: ContactValidator
                    ) -> tuple[list[Contact], list[tuple[int, Rejected]]]:
    """Validate a list of contacts as the node validates them one by one.

    The node skips a duplicate of an accepted contact and keeps going, so does this: a
    recorded raw stream that carries one message twice solves to the node's result.  Any
    other problem is an error (a file is fixed, not half used).

    Parameters
    ----------
    contacts : iterable of Contact
    validator : ContactValidator

    Returns
    -------
    accepted : list of Contact
        Normalised (readings in the arm's joint order), in input order.
    skipped : list of (int, Rejected)
        Input index and rejection of each duplicate skipped.

    Raises
    ------
    ContactError
        For the first contact that is not usable for another reason, with its index, or
        past :data:`MAX_CONTACTS`.
    """
    accepted: list[Contact] = []
    skipped: list[tuple[int, Rejected]] = []
    for k, c in enumerate(contacts):
        if len(accepted) >= MAX_CONTACTS:
            raise ContactError(Rejected(Rejection.OUT_OF_RANGE, f"more than {MAX_CONTACTS} contacts in one solve"), k)
        out = validator.check(c, accepted)
        if isinstance(out, Contact):
            accepted.append(out)
        elif out.category == Rejection.DUPLICATE:
            skipped.append((k, out))
        else:
            raise ContactError(out, index=k)
    return accepted, skipped


# ---------------------------------------------------------------------- message layout and YAML files
def _integer(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _stamp(header: dict[str, Any], where: str) -> tuple[int, int]:
    """``header.stamp`` (builtin_interfaces/Time: int32 sec, nanosec in [0, 1e9))."""
    stamp = header.get("stamp", {"sec": 0, "nanosec": 0})
    if not isinstance(stamp, dict) or set(stamp) - {"sec", "nanosec"}:
        raise ContactFileError(f"{where}.header.stamp: expected {{sec: int, nanosec: int}}")
    sec, nsec = stamp.get("sec", 0), stamp.get("nanosec", 0)
    if not _integer(sec) or not -2 ** 31 <= sec < 2 ** 31:
        raise ContactFileError(f"{where}.header.stamp.sec: expected an integer in [-2^31, 2^31) (int32), got {sec!r}")
    if not _integer(nsec) or not 0 <= nsec < 1_000_000_000:
        raise ContactFileError(f"{where}.header.stamp.nanosec: expected an integer in [0, 1e9), got {nsec!r}")
    return sec, nsec


def _names_positions(d: dict[str, Any], where: str) -> tuple[list[str], list[float]]:
    names, pos = d.get("name", []), d.get("position", [])
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise ContactFileError(f"{where}.name: expected a list of joint names")
    if not isinstance(pos, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos):
        raise ContactFileError(f"{where}.position: expected a list of numbers (rad)")
    if len(names) != len(pos):
        raise ContactFileError(f"{where}: name has {len(names)} entries but position has {len(pos)}")
    if not all(math.isfinite(v) for v in pos):
        raise ContactFileError(f"{where}.position: values must be finite")
    if not all(abs(v) <= MAX_READING for v in pos):
        raise ContactFileError(f"{where}.position: values must be within +-{MAX_READING:g} (rad or m)")
    return names, [float(v) for v in pos]


def contact_from_msg_dict(d: object, where: str = "contact") -> Contact:
    """Read one message-layout mapping into a Contact.

    Parameters
    ----------
    d : object
        The plain data of one ``sensor_msgs/JointState`` (header, name, position; velocity
        and effort are allowed and ignored).
    where : str
        Prefix of error messages (file and item).

    Returns
    -------
    Contact

    Raises
    ------
    ContactFileError
        Naming ``where`` and the bad key.
    """
    if not isinstance(d, dict):
        raise ContactFileError(f"{where}: expected a mapping with header/name/position, got {type(d).__name__}")
    unknown = set(d) - {"header", "name", "position", "velocity", "effort"}
    if unknown:
        raise ContactFileError(f"{where}: unknown keys {sorted(map(str, unknown))[:10]}")
    header = d.get("header")
    if not isinstance(header, dict) or not isinstance(header.get("frame_id"), str) or not header["frame_id"]:
        raise ContactFileError(f"{where}.header.frame_id: expected the touched face name (a string)")
    if set(header) - {"stamp", "frame_id"}:
        raise ContactFileError(f"{where}.header: unknown keys {sorted(map(str, set(header) - {'stamp', 'frame_id'}))}")
    sec, nsec = _stamp(header, where)
    names, pos = _names_positions(d, where)
    return Contact(header["frame_id"], list(names), np.array(pos, dtype=float), sec + 1e-9 * nsec,
                   {"stamp_ns": sec * 1_000_000_000 + nsec})


def load_contacts_yaml(path: str) -> list[Contact]:
    """Read a YAML list of contact messages (safe loader).

    Parameters
    ----------
    path : str
        The layout of this module's docstring: one ``sensor_msgs/JointState`` per item.

    Returns
    -------
    list of Contact
        Not yet validated against a scene (see :class:`ContactValidator`).

    Raises
    ------
    ContactFileError
        The file cannot be read, is not a regular file, is too large or holds too many
        contacts, is not plain YAML, or an item is not a contact message.
    """
    data = parse_yaml(read_text(path, MAX_CONTACT_FILE_BYTES, ContactFileError), path, ContactFileError, CONTACT_YAML)
    if not isinstance(data, list):
        raise ContactFileError(f"{path}: expected a list of contact messages")
    return [contact_from_msg_dict(item, f"{path}: [{i}]") for i, item in enumerate(data)]


def yaml_float(v: float) -> str:
    """Return a float as YAML text that every reader reads back to the same float.

    ``repr`` is exact, but ``1e-05`` is a string to YAML 1.1 readers (PyYAML's
    ``safe_load``): the mantissa gets its ``.0`` (``1.0e-05``).
    """
    v = float(v)
    if not math.isfinite(v):
        return ".nan" if math.isnan(v) else (".inf" if v > 0 else "-.inf")
    r = repr(v)
    mantissa, e, exponent = r.partition("e")
    if e and "." not in mantissa:
        r = f"{mantissa}.0e{exponent}"
    return r


def save_contacts_yaml(path: str, contacts: Iterable[Contact], comment: str | None = None) -> None:
    """Write contacts in the message layout, one flow-style header per item.

    Numbers are written exactly (:func:`yaml_float`) and names quoted, so that
    :func:`load_contacts_yaml` returns the same contacts.

    Parameters
    ----------
    path : str
    contacts : iterable of Contact
    comment : str, optional
        Written first, each line as a ``#`` comment.
    """
    lines: list[str] = []
    if comment:
        lines.extend(f"# {c}" for c in comment.splitlines())
    for c in contacts:
        d = c.to_msg_dict()
        h = d["header"]
        lines.append(f"- header: {{stamp: {{sec: {h['stamp']['sec']}, nanosec: {h['stamp']['nanosec']}}}, "
                     f"frame_id: {json.dumps(h['frame_id'])}}}")
        lines.append(f"  name: [{', '.join(json.dumps(n) for n in d['name'])}]")
        lines.append(f"  position: [{', '.join(yaml_float(v) for v in d['position'])}]")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
