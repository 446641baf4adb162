"""MCAP session files: ROS 2 schemas (``ros2msg``) and CDR messages, without rclpy.

Written with ``mcap.writer.Writer`` (profile ``ros2``; schemas and CDR from
:mod:`bayes_cad_ros.io.msgdefs`; readable by ``ros2 bag``, Foxglove, ``mcap`` and
``rosbags``), read with ``mcap`` + ``mcap_ros2``'s decoder, all through their public
APIs.  Every failure is a :class:`BagError` with a message that names the file and says
what is wrong.
"""

import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator
from typing import Any, BinaryIO

from ..errors import BayesCadError
from ..problems.contacts import Contact, contact_from_msg_dict
from .msgdefs import encode, full_name, schema_text

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
ACCEPTED_TOPIC = "/bayes_cad/accepted_contacts"
CLEARED_TOPIC = "/bayes_cad/cleared"        # ~/clear_measurements: the accepted contacts before it are dropped
INT32_MAX = 2 ** 31 - 1


class BagError(BayesCadError, RuntimeError):
    """An MCAP file that cannot be used, with the reason."""


class BagWriter:
    """ROS 2 MCAP writer with small chunks (see the recorder for durability).

    Parameters
    ----------
    path : str
        The file, created: an existing file is never truncated (``FileExistsError``).
    chunk_size : int
        Bytes of messages per chunk: a cut-off file loses at most its last chunk.
    """

    def __init__(self, path: str, chunk_size: int = 4096) -> None:
        from mcap.writer import Writer
        self.path = path
        self._f: BinaryIO = open(path, "xb")
        self._w = Writer(self._f, chunk_size=chunk_size)
        self._w.start(profile="ros2", library="bayes_cad_ros")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0
        self.closed = False

    def channel(self, topic: str, datatype: str) -> int:
        """Return the channel id of ``topic``, registering it and its type's schema once.

        Parameters
        ----------
        topic : str
        datatype : str
            ``pkg/msg/Type`` (or ``pkg/Type``).

        Returns
        -------
        int
        """
        cid = self._channels.get(topic)
        if cid is None:
            name = full_name(datatype)
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._w.register_schema(name, "ros2msg", schema_text(name).encode())
            cid = self._channels[topic] = self._w.register_channel(topic, "cdr", sid)
        return cid

    def write(self, topic: str, datatype: str, msg: dict[str, Any], log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Write one message given as plain data (dicts, lists, numbers, strings; see :func:`~.msgdefs.encode`)."""
        self._add(topic, datatype, encode(datatype, msg), log_time_ns, publish_time_ns)

    def write_raw(self, topic: str, datatype: str, data: bytes, log_time_ns: int) -> None:
        """Write an already CDR-serialised message (a raw subscription's bytes)."""
        self._add(topic, datatype, bytes(data), log_time_ns, None)

    def _add(self, topic: str, datatype: str, data: bytes, log_time_ns: int, publish_time_ns: int | None) -> None:
        self._w.add_message(self.channel(topic, datatype), log_time=int(log_time_ns), data=data,
                            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                            sequence=self.count)
        self.count += 1

    def flush(self, fsync: bool = False) -> None:
        """Close the chunk in progress and push it to the OS (``fsync``: and to the disk)."""
        self._w.flush()
        self._f.flush()
        if fsync:
            os.fsync(self._f.fileno())

    def tell(self) -> int:
        """Return the bytes written so far (after :meth:`flush`: the end of the last complete chunk)."""
        return self._f.tell()

    def abandon(self, keep: int) -> None:
        """Stop writing after a failure: cut the file back to ``keep`` bytes (a chunk boundary) and close it.

        No summary is written, so nothing half-written follows the last complete chunk;
        ``recover`` reads the file up to there.  Never raises.
        """
        self.closed = True
        try:
            self._f.close()                    # may flush part of the failed buffer again (it closes anyway) ...
        except OSError:
            pass
        try:
            os.truncate(self.path, keep)       # ... so cut what follows the last complete chunk afterwards
        except OSError:
            pass

    def finish(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if not self.closed:
            self.closed = True
            self._w.finish()
            self._f.close()


def stamp_parts(t: float) -> tuple[int, int]:
    """Return ``builtin_interfaces/Time`` (sec, nanosec) of float seconds, clamped to what it can hold.

    ``sec`` is an int32: the largest ROS time (2147483647 s + 999999999 ns) is one float
    2147483648.0, which would overflow; it is written back as that largest time, which
    reads back as the same float.

    Parameters
    ----------
    t : float
        Seconds (finite).

    Returns
    -------
    sec : int
        In [-2**31, 2**31 - 1].
    nanosec : int
        In [0, 999999999].
    """
    sec = int(math.floor(t))
    ns = int(round((t - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    if sec > INT32_MAX:
        return INT32_MAX, 999_999_999
    if sec < -INT32_MAX - 1:
        return -INT32_MAX - 1, 0
    return sec, ns


def joint_state_dict(contact: Contact) -> dict[str, Any]:
    """Convert a Contact to JointState plain data (for :meth:`BagWriter.write`)."""
    d = contact.to_msg_dict()
    sec, ns = stamp_parts(contact.stamp)
    d["header"]["stamp"] = {"sec": sec, "nanosec": ns}
    d.update(velocity=[], effort=[])
    return d


def _decoded(obj: Any) -> Any:
    """Convert a decoded dynamic ROS message to plain data."""
    if hasattr(obj, "__slots__") or hasattr(obj, "__dict__"):
        names = getattr(obj, "__slots__", None) or list(vars(obj))
        return {n: _decoded(getattr(obj, n)) for n in names}
    if isinstance(obj, (list, tuple)):
        return [_decoded(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


def _open_reader(path: str) -> tuple[BinaryIO, Any, str]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    if not os.path.exists(path):
        raise BagError(f"{path}: no such file")
    if os.path.isdir(path):
        mcaps = sorted(p for p in os.listdir(path) if p.endswith(".mcap"))
        if not mcaps:
            raise BagError(f"{path}: a directory without .mcap files")
        path = os.path.join(path, mcaps[0])
    if os.path.getsize(path) == 0:
        raise BagError(f"{path}: empty file")
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic != b"\x89MCAP0\r\n":
        raise BagError(f"{path}: not an MCAP file (bad magic bytes)")
    f = open(path, "rb")
    try:
        reader = make_reader(f)
        reader.get_summary()
    except (McapError, EOFError, ValueError, OSError) as exc:
        f.close()
        raise BagError(f"{path}: truncated or corrupted MCAP ({type(exc).__name__}: {exc}); "
                       f"run 'bayes-cad recover {path}' to rewrite its complete part") from None
    return f, reader, path


def read_messages(path: str, topics: Iterable[str] | None = None,
                  log_time_order: bool = True) -> list[tuple[str, str, int, Any]]:
    """Read every message (of ``topics``) of an MCAP file, decoded.

    Parameters
    ----------
    path : str
        A file, or a directory holding one.
    topics : iterable of str, optional
    log_time_order : bool
        False: in file order (the order a recorder wrote them).

    Returns
    -------
    list of (topic, datatype, log_time_ns, plain data)
        In log-time order.

    Raises
    ------
    BagError
        Not a readable MCAP, or a message that is not valid CDR of its channel's type
        (corrupt or foreign bytes), naming the topic and the message.
    """
    from mcap.exceptions import McapError
    f, reader, path = _open_reader(path)
    decode = _Decoder(path)
    out = []
    try:
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=log_time_order):
            out.append((channel.topic, schema.name if schema else "", message.log_time,
                        decode(schema, channel, message.data)))
    except (McapError, EOFError, ValueError) as exc:
        raise BagError(f"{path}: corrupted MCAP data ({type(exc).__name__}: {exc}); "
                       f"run 'bayes-cad recover {path}'") from None
    finally:
        f.close()
    return out


class _Decoder:
    """CDR of a channel's ``ros2msg`` schema to plain data; every failure a BagError naming topic and message."""

    def __init__(self, path: str) -> None:
        from mcap_ros2.decoder import DecoderFactory
        self.path = path
        self.factory = DecoderFactory()
        self.count: dict[str, int] = {}

    def __call__(self, schema: Any, channel: Any, data: bytes) -> Any:
        k = self.count[channel.topic] = self.count.get(channel.topic, -1) + 1
        name = schema.name if schema is not None else "(no schema)"
        try:
            fn = self.factory.decoder_for(channel.message_encoding, schema)
        except Exception as exc:   # noqa: B902 - the schema text is the file's: any parse failure is its fault
            raise BagError(f"{self.path}: the schema {name!r} of {channel.topic} cannot be parsed "
                           f"({type(exc).__name__}: {exc})") from None
        if fn is None:
            raise BagError(f"{self.path}: {channel.topic} holds {channel.message_encoding!r} messages with a "
                           f"{getattr(schema, 'encoding', 'missing')!r} schema; only ROS 2 CDR (ros2msg) is read")
        try:
            return _decoded(fn(data))
        except Exception as exc:   # noqa: B902 - foreign or corrupt bytes can fail anywhere in the decoder
            raise BagError(f"{self.path}: {channel.topic} message {k} is not a valid {name} (corrupt or foreign "
                           f"CDR: {type(exc).__name__}: {str(exc)[:200]})") from None


def topics(path: str) -> dict[str, str]:
    """Return ``{topic: datatype}`` of an MCAP file (BagError if it cannot be read)."""
    f, reader, path = _open_reader(path)
    try:
        s = reader.get_summary()
        if s is None:
            return {}
        return {c.topic: s.schemas[c.schema_id].name if c.schema_id in s.schemas else "" for c in s.channels.values()}
    finally:
        f.close()


def read_contacts(path: str) -> list[Contact]:
    """Read the contacts of a bag: the node's accepted contacts if recorded, else ``*contacts`` topics.

    Accepted contacts carry the joint readings the node used (from the message or
    interpolated from joint_states), so a replay reproduces the live solve; a recorded
    ``~/clear_measurements`` (``/bayes_cad/cleared``) drops the contacts accepted before
    it, as it did live.

    Parameters
    ----------
    path : str
        A session recording (or any bag with ``sensor_msgs/JointState`` on ``*contacts``).

    Returns
    -------
    list of Contact
        In recording order (a session) or log-time order (other bags).

    Raises
    ------
    BagError
        Not a readable MCAP, no contact topic, or a malformed contact message.
    """
    tp = topics(path)
    js = [t for t, d in tp.items() if d == JOINT_STATE]
    session = ACCEPTED_TOPIC in js
    chosen = [ACCEPTED_TOPIC] if session else [t for t in js if t.rstrip("/").endswith("contacts")]
    if not chosen:
        raise BagError(f"{path}: no contact messages (sensor_msgs/msg/JointState on a '*contacts' topic); "
                       f"topics in the file: {sorted(tp) or 'none'}")
    wanted = chosen + ([CLEARED_TOPIC] if session and CLEARED_TOPIC in tp else [])
    contacts: list[Contact] = []
    n = 0
    for topic, _, _, msg in read_messages(path, topics=wanted, log_time_order=not session):
        if topic == CLEARED_TOPIC:
            contacts = []
            continue
        contacts.append(_contact(msg, f"{path}: {topic} message {n}"))
        n += 1
    if not n:
        raise BagError(f"{path}: topic(s) {chosen} hold no messages")
    return contacts


def _contact(msg: Any, where: str) -> Contact:
    if not isinstance(msg, dict) or not {"header", "name", "position"} <= set(msg):
        raise BagError(f"{where}: not a sensor_msgs/msg/JointState (fields {sorted(msg) if isinstance(msg, dict) else msg})")
    try:
        return contact_from_msg_dict({k: msg[k] for k in ("header", "name", "position")}, where)
    except ValueError as exc:
        raise BagError(str(exc)) from None


def cleared_doc(n: int) -> dict[str, Any]:
    """Return the ``/bayes_cad/cleared`` message (std_msgs/String, JSON) of a clear that dropped ``n`` contacts."""
    return {"data": json.dumps({"cleared": int(n)})}


def write_contacts(path: str, contacts: Iterable[Contact], topic: str = "/contacts") -> None:
    """Write contacts as ``sensor_msgs/JointState`` messages (log time = stamp) into an MCAP file.

    The file is written beside ``path`` and renamed over it when complete, so a failure
    leaves any earlier file as it was.
    """
    tmp = _temporary_beside(path)
    try:
        w = BagWriter(tmp)
        try:
            for c in contacts:
                w.write(topic, JOINT_STATE, joint_state_dict(c), max(0, int(round(c.stamp * 1e9))))
        finally:
            w.finish()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _temporary_beside(path: str) -> str:
    fd, tmp = tempfile.mkstemp(prefix=".", suffix=".part.mcap", dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    os.unlink(tmp)                  # BagWriter creates it exclusively
    return tmp


__all__ = ["BagError", "BagWriter", "Contact", "cleared_doc", "read_contacts", "read_messages", "recover",
           "stamp_parts", "write_contacts", "topics"]


# ---------------------------------------------------------------------- raw records, recovery
def iter_raw(path: str, topics_: Iterable[str] | None = None, tolerate_truncation: bool = False) -> Iterator[Any]:
    """Yield the (schema, channel, message) records of an MCAP file.

    With ``tolerate_truncation`` a cut-off file yields its complete chunks (and stops at the
    first broken record) instead of failing.
    """
    from mcap.exceptions import McapError
    if not tolerate_truncation:
        f, reader, path = _open_reader(path)
        try:
            for rec in reader.iter_messages(topics=topics_):
                yield rec
        except (McapError, EOFError, ValueError) as exc:
            raise BagError(f"{path}: corrupted MCAP data ({type(exc).__name__}: {exc}); "
                           f"run 'bayes-cad recover {path}'") from None
        finally:
            f.close()
        return
    yield from ChunkScan(path, topics_)


class ChunkScan:
    """The complete records of a possibly cut-off MCAP file, in file order.

    Iterating yields ``(schema, channel, message)`` until the first record that cannot be
    read; ``error`` then says what stopped the scan (None: the whole file was read).
    """

    def __init__(self, path: str, topics: Iterable[str] | None = None) -> None:
        _check_magic(path)
        self.path = path
        self.topics = None if topics is None else list(topics)
        self.error: str | None = None

    def __iter__(self) -> Iterator[Any]:
        from mcap.reader import NonSeekingReader
        self.error = None
        with open(self.path, "rb") as f:
            reader = NonSeekingReader(f, validate_crcs=False)
            try:
                yield from reader.iter_messages(topics=self.topics, log_time_order=False)
            except Exception as exc:   # noqa: B902 - a cut can break any record: keep what was read
                self.error = f"{type(exc).__name__}: {exc}"


def _check_magic(path: str) -> None:
    if not os.path.exists(path):
        raise BagError(f"{path}: no such file")
    if os.path.getsize(path) == 0:
        raise BagError(f"{path}: empty file")
    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise BagError(f"{path}: not an MCAP file (bad magic bytes)")


def recover(path: str, out: str) -> dict[str, Any]:
    """Rewrite the complete chunks of a (possibly cut-off) MCAP into a valid file ``out``.

    ``out`` is written beside itself and renamed into place when complete; ``out`` naming
    the input (or a link to it) is refused, so the input is never touched.

    Returns a dict: messages recovered per topic, total, whether the input was complete,
    and how many bytes at the end could not be read.

    Raises
    ------
    BagError
        The input is not an MCAP file or nothing of it can be read; ``out`` is the input
        or a directory.
    """
    scan = ChunkScan(path)
    _check_output(path, out)
    complete = True
    try:
        f, reader, _ = _open_reader(path)
        f.close()
    except BagError:
        complete = False
    tmp = _temporary_beside(out)
    try:
        per_topic, total = _copy_records(scan, tmp)
        if total == 0 and not complete:
            raise BagError(f"{path}: no complete chunk could be read ({scan.error or 'truncated'})")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return {"input": path, "output": out, "complete": complete, "messages": total, "topics": per_topic,
            "unreadable_tail": scan.error}


def _check_output(path: str, out: str) -> None:
    if os.path.isdir(out):
        raise BagError(f"{out}: is a directory; give the recovered file's name with -o")
    if os.path.realpath(out) == os.path.realpath(path) or (os.path.exists(out) and os.path.samefile(out, path)):
        raise BagError(f"{out}: is the input file; recover writes a new file and never replaces its input "
                       f"(choose another -o)")


def _copy_records(scan: "ChunkScan", out: str) -> tuple[dict[str, int], int]:
    from mcap.writer import Writer
    per_topic: dict[str, int] = {}
    total = 0
    with open(out, "xb") as fo:
        w = Writer(fo, chunk_size=64 * 1024)
        w.start(profile="ros2", library="bayes_cad_ros recover")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in scan:
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                          message.sequence)
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
            total += 1
        w.finish()
    return per_topic, total
