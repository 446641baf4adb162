"""Reading untrusted input files: regular files only, sizes capped, a strict YAML reader.

Scene files, URDF files, contact files and result documents come from users (and, through
the node's parameters, from anyone who can set them).  Everything that reads them goes
through here, so that every file is refused the same way, at once, with one message naming
it, instead of hanging, filling memory or ending in a traceback:

* :func:`read_file` opens without blocking and refuses anything but a regular file (the zero
  device, a FIFO, a directory) and files larger than a cap, before reading a byte;
* :func:`decode_text` requires UTF-8;
* :func:`parse_yaml` builds plain data (dict, list, str, int, float, bool, None) from YAML
  events, refusing aliases (an "alias bomb" expands a few lines into billions of nodes),
  duplicate keys (which would silently override), non-scalar keys, tags other than YAML's
  standard scalar, sequence and mapping tags (no constructors run), more than one document,
  nesting deeper than a bound and more nodes than a bound, each error naming the file, the
  key path and the line.

Plain scalars resolve as YAML 1.1 does for null, booleans and integers, and as YAML 1.2
does for floats (``1e-05`` is a float, as JSON and every YAML 1.2 reader read it, where
PyYAML's 1.1 resolver reads a string).
"""

import os
import re
import stat
from dataclasses import dataclass
from typing import Any

import yaml

from .errors import BayesCadError


class InputError(BayesCadError, ValueError):
    """An input file refused before or while reading it; the message names the file."""


ErrorType = type[Exception]

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"))


def _mib(n: int) -> str:
    return f"{n / 2 ** 20:g} MiB"


def read_file(path: str, max_bytes: int, error: ErrorType = InputError, label: str | None = None,
              head: int | None = None) -> bytes:
    """Return the bytes of a regular file of at most ``max_bytes``.

    The file is opened without blocking (a FIFO with no writer would block ``open``) and
    checked with ``fstat`` on the open descriptor (no race between the check and the read).

    Parameters
    ----------
    path : str
    max_bytes : int
        The cap; a larger file is refused before it is read.
    error : exception type
        Raised with the message (e.g. the caller's own ``SceneError``).
    label : str, optional
        How messages name the file (default ``path``).
    head : int, optional
        Return only the first ``head`` bytes (a file's magic), whatever its size.

    Returns
    -------
    bytes

    Raises
    ------
    error
        Cannot be opened, not a regular file, or larger than the cap.
    """
    name = label or path
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except (OSError, ValueError) as exc:          # ValueError: a NUL byte in the path
        raise error(f"{name}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        mode = os.fstat(fd).st_mode
        for test, kind in _KINDS:
            if test(mode):
                raise error(f"{name}: not a regular file ({kind})")
        if not stat.S_ISREG(mode):
            raise error(f"{name}: not a regular file")
        if head is not None:
            return os.read(fd, head)
        size = os.fstat(fd).st_size
        if size > max_bytes:
            raise error(f"{name}: too large ({size} bytes; the limit is {_mib(max_bytes)})")
        chunks, total = [], 0
        while total <= max_bytes:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:                  # it grew while we read it
            raise error(f"{name}: too large (more than {_mib(max_bytes)})")
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"{name}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def decode_text(data: bytes, name: str, error: ErrorType = InputError) -> str:
    """Return ``data`` decoded as UTF-8 (a byte-order mark dropped), or raise ``error`` naming ``name``."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{name}: not UTF-8 text (invalid byte at offset {exc.start})") from None


def read_text(path: str, max_bytes: int, error: ErrorType = InputError, label: str | None = None) -> str:
    """Return a regular UTF-8 text file of at most ``max_bytes`` (see :func:`read_file`)."""
    return decode_text(read_file(path, max_bytes, error, label), label or path, error)


# ---------------------------------------------------------------------- YAML
@dataclass(frozen=True)
class YamlLimits:
    """Bounds on one YAML document.

    Attributes
    ----------
    max_depth : int
        Deepest nesting of sequences and mappings.
    max_nodes : int
        Scalars, sequences and mappings in the document.
    max_root_items : int or None
        Items of a top-level sequence (None: no bound but ``max_nodes``).
    root_items : str
        What the top-level items are called in messages (``contacts``).
    """

    max_depth: int = 64
    max_nodes: int = 1_000_000
    max_root_items: int | None = None
    root_items: str = "items"


_NULL = {"", "~", "null", "Null", "NULL"}
_BOOL = {"yes": True, "Yes": True, "YES": True, "no": False, "No": False, "NO": False, "true": True, "True": True,
         "TRUE": True, "false": False, "False": False, "FALSE": False, "on": True, "On": True, "ON": True,
         "off": False, "Off": False, "OFF": False}
_INT = [(re.compile(r"[-+]?(?:0|[1-9][0-9_]*)"), 10), (re.compile(r"[-+]?0x[0-9a-fA-F_]+"), 16),
        (re.compile(r"[-+]?0b[01_]+"), 2), (re.compile(r"[-+]?0[0-7_]+"), 8)]
_FLOAT = re.compile(r"[-+]?(?:\.[0-9][0-9_]*|[0-9][0-9_]*(?:\.[0-9_]*)?)(?:[eE][-+]?[0-9]+)?")
_SPECIAL = {".inf": "inf", ".Inf": "inf", ".INF": "inf", "+.inf": "inf", "+.Inf": "inf", "+.INF": "inf",
            "-.inf": "-inf", "-.Inf": "-inf", "-.INF": "-inf", ".nan": "nan", ".NaN": "nan", ".NAN": "nan"}
_TAG = "tag:yaml.org,2002:"


def _number(v: str) -> int | float | str:
    """Return an int or float when the plain scalar ``v`` is one, else ``v`` itself."""
    for pattern, base in _INT:
        if pattern.fullmatch(v):
            digits = v.replace("_", "")
            sign = -1 if digits[0] == "-" else 1
            digits = digits.lstrip("+-")
            if base != 10:
                digits = digits[2:] if base in (2, 16) else digits[1:]
            return sign * int(digits or "0", base)
    if v in _SPECIAL:
        return float(_SPECIAL[v])
    if _FLOAT.fullmatch(v) and any(c.isdigit() for c in v):
        return float(v.replace("_", ""))
    return v


def _plain(v: str) -> Any:
    if v in _NULL:
        return None
    if v in _BOOL:
        return _BOOL[v]
    if v[0] in "+-.0123456789":
        return _number(v)
    return v


def _tagged(tag: str, v: str) -> Any:
    """Return a scalar with an explicit standard tag (``!!str 12``, ``!!float 1``)."""
    kind = tag[len(_TAG):] if tag.startswith(_TAG) else None
    if kind == "str":
        return v
    out = _plain(v)
    if kind == "null" and out is None or kind == "bool" and isinstance(out, bool):
        return out
    if kind == "int" and isinstance(out, int) and not isinstance(out, bool):
        return out
    if kind == "float" and isinstance(out, (int, float)) and not isinstance(out, bool):
        return float(out)
    raise ValueError(f"the tag {tag!r} does not fit the value {v[:40]!r}" if kind in ("null", "bool", "int", "float")
                     else f"not valid YAML here: tag {tag!r} is not allowed (plain data only: no tags but YAML's "
                     "standard ones)")


class _Frame:
    """An open sequence or mapping while the events are read."""

    __slots__ = ("value", "key", "has_key")

    def __init__(self, value: Any) -> None:
        self.value = value
        self.key: Any = None
        self.has_key = False


class _Builder:
    """Plain data from a stream of YAML events, with the bounds of :class:`YamlLimits`."""

    def __init__(self, name: str, error: ErrorType, limits: YamlLimits) -> None:
        self.name, self.error, self.limits = name, error, limits
        self.stack: list[_Frame] = []
        self.root: Any = None
        self.nodes = self.documents = 0

    def path(self) -> str:
        parts = []
        for f in self.stack:
            if isinstance(f.value, list):
                parts.append(str(len(f.value)))
            elif f.has_key:
                parts.append(str(f.key))
        return ".".join(parts) or "(top level)"

    def fail(self, event: Any, what: str) -> Exception:
        mark = getattr(event, "start_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        return self.error(f"{self.name}: {self.path()}{line}: {what}")

    def add(self, value: Any, event: Any) -> None:
        if not self.stack:
            self.root = value
            return
        top = self.stack[-1]
        if isinstance(top.value, list):
            if len(self.stack) == 1 and self.limits.max_root_items is not None \
                    and len(top.value) >= self.limits.max_root_items:
                line = event.start_mark.line + 1 if getattr(event, "start_mark", None) is not None else "?"
                raise self.error(f"{self.name}: more than {self.limits.max_root_items} {self.limits.root_items} "
                                 f"(at line {line}; the limit of one file)")
            top.value.append(value)
        elif not top.has_key:
            if isinstance(value, (list, dict)):
                raise self.fail(event, "a mapping key must be a plain value, not a sequence or a mapping")
            if value in top.value:
                top.key, top.has_key = value, True
                raise self.fail(event, f"duplicate key {value!r} (a key may appear once per mapping)")
            top.key, top.has_key = value, True
        else:
            top.value[top.key] = value
            top.has_key = False

    def open(self, value: Any, event: Any) -> None:
        if len(self.stack) >= self.limits.max_depth:
            raise self.fail(event, f"nested deeper than {self.limits.max_depth} levels")
        self.stack.append(_Frame(value))

    def close(self, event: Any) -> None:
        self.add(self.stack.pop().value, event)

    def scalar(self, event: Any) -> Any:
        if event.tag is not None and event.tag != "!":
            try:
                return _tagged(event.tag, event.value)
            except ValueError as exc:
                raise self.fail(event, str(exc)) from None
        if not event.style and event.implicit[0]:          # plain (C parser: '', Python: None)
            try:
                return _plain(event.value)
            except ValueError:             # more digits than int() converts
                raise self.fail(event, f"a number with too many digits ({len(event.value)} characters)") from None
        return event.value

    def feed(self, event: Any) -> None:
        kind = type(event)
        if kind is yaml.ScalarEvent:
            self.count(event)
            self.add(self.scalar(event), event)
        elif kind is yaml.SequenceEndEvent or kind is yaml.MappingEndEvent:
            self.close(event)
        elif kind is yaml.SequenceStartEvent or kind is yaml.MappingStartEvent:
            self.count(event)
            if event.tag is not None and event.tag not in ("!", _TAG + "seq", _TAG + "map", _TAG + "omap"):
                raise self.fail(event, f"not valid YAML here: tag {event.tag!r} is not allowed (plain data only)")
            self.open([] if kind is yaml.SequenceStartEvent else {}, event)
        elif kind is yaml.AliasEvent:
            raise self.fail(event, f"aliases (*{event.anchor}) are not allowed: write the value out")
        elif kind is yaml.DocumentStartEvent:
            self.documents += 1
            if self.documents > 1:
                raise self.fail(event, "more than one YAML document ('---')")

    def count(self, event: Any) -> None:
        self.nodes += 1
        if self.nodes > self.limits.max_nodes:
            raise self.fail(event, f"too large: more than {self.limits.max_nodes} YAML nodes")


# the C parser when PyYAML was built with libyaml: the events are the same, several times faster
_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def parse_yaml(text: str, name: str, error: ErrorType = InputError, limits: YamlLimits = YamlLimits()) -> Any:
    """Return the plain data of one YAML document, refusing what plain data does not need.

    Parameters
    ----------
    text : str
        The document.
    name : str
        The file, for messages (``FILE: KEY.PATH (line N): what``).
    error : exception type
        Raised with the message.
    limits : YamlLimits
        Nesting depth, node count and top-level item count bounds.

    Returns
    -------
    dict, list, str, int, float, bool or None
        None for an empty document.

    Raises
    ------
    error
        Not valid YAML; an alias, a duplicate or non-scalar key, a tag, a second document;
        deeper, larger or longer than ``limits``.
    """
    b = _Builder(name, error, limits)
    loader = _LOADER(text)
    try:
        while loader.check_event():
            b.feed(loader.get_event())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise error(f"{name}: not valid YAML{where}: {getattr(exc, 'problem', None) or exc}") from None
    finally:
        loader.dispose()
    return b.root
