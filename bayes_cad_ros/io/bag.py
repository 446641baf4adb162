"""MCAP session files: ROS 2 schemas (``ros2msg``) and CDR messages, without rclpy.

Written with ``mcap.writer.Writer`` (profile ``ros2``; schemas and CDR from
:mod:`bayes_cad_ros.io.msgdefs`; readable by ``ros2 bag``, Foxglove, ``mcap`` and
``rosbags``), read with ``mcap`` + ``mcap_ros2``'s decoder, all through their public
APIs.  Every failure is a :class:`BagError` with a message that names the file and says
what is wrong.
"""

import os
from collections.abc import Iterable, Iterator
from typing import Any, BinaryIO

from ..errors import BayesCadError
from ..problems.contacts import Contact, contact_from_msg_dict
from .msgdefs import encode, full_name, schema_text

JOINT_STATE = "sensor_msgs/msg/JointState"
ACCEPTED_TOPIC = "/bayes_cad/accepted_contacts"


class BagError(BayesCadError, RuntimeError):
    """An MCAP file that cannot be used, with the reason."""


class BagWriter:
    """ROS 2 MCAP writer with small chunks (see the recorder for durability).

    Parameters
    ----------
    path : str
        The file, created (or truncated).
    chunk_size : int
        Bytes of messages per chunk: a cut-off file loses at most its last chunk.
    """

    def __init__(self, path: str, chunk_size: int = 4096) -> None:
        from mcap.writer import Writer
        self.path = path
        self._f: BinaryIO = open(path, "wb")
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
        if fsync:
            os.fsync(self._f.fileno())

    def finish(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if not self.closed:
            self.closed = True
            self._w.finish()
            self._f.close()


def joint_state_dict(contact: Contact) -> dict[str, Any]:
    """Convert a Contact to JointState plain data (for :meth:`BagWriter.write`)."""
    d = contact.to_msg_dict()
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
    from mcap_ros2.decoder import DecoderFactory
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
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        reader.get_summary()
    except (McapError, EOFError, ValueError, OSError) as exc:
        f.close()
        raise BagError(f"{path}: truncated or corrupted MCAP ({type(exc).__name__}: {exc}); "
                       f"run 'bayes-cad recover {path}' to rewrite its complete part") from None
    return f, reader, path


def read_messages(path: str, topics: Iterable[str] | None = None) -> list[tuple[str, str, int, Any]]:
    """Read every message (of ``topics``) of an MCAP file, decoded.

    Parameters
    ----------
    path : str
        A file, or a directory holding one.
    topics : iterable of str, optional

    Returns
    -------
    list of (topic, datatype, log_time_ns, plain data)
        In log-time order.

    Raises
    ------
    BagError
    """
    from mcap.exceptions import McapError
    f, reader, path = _open_reader(path)
    out = []
    try:
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            out.append((channel.topic, schema.name if schema else "", message.log_time, _decoded(decoded)))
    except (McapError, EOFError, ValueError) as exc:
        raise BagError(f"{path}: corrupted MCAP data ({type(exc).__name__}: {exc}); "
                       f"run 'bayes-cad recover {path}'") from None
    finally:
        f.close()
    return out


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
    interpolated from joint_states), so a replay reproduces the live solve.

    Parameters
    ----------
    path : str
        A session recording (or any bag with ``sensor_msgs/JointState`` on ``*contacts``).

    Returns
    -------
    list of Contact
        In log-time order.

    Raises
    ------
    BagError
        Not a readable MCAP, no contact topic, or a malformed contact message.
    """
    tp = topics(path)
    js = [t for t, d in tp.items() if d == JOINT_STATE]
    chosen = [ACCEPTED_TOPIC] if ACCEPTED_TOPIC in js else [t for t in js if t.rstrip("/").endswith("contacts")]
    if not chosen:
        raise BagError(f"{path}: no contact messages (sensor_msgs/msg/JointState on a '*contacts' topic); "
                       f"topics in the file: {sorted(tp) or 'none'}")
    contacts: list[Contact] = []
    for topic, _, _, msg in read_messages(path, topics=chosen):
        try:
            contacts.append(contact_from_msg_dict(
                {k: msg[k] for k in ("header", "name", "position")}, f"{path}: {topic} message {len(contacts)}"))
        except ValueError as exc:
            raise BagError(str(exc)) from None
    if not contacts:
        raise BagError(f"{path}: topic(s) {chosen} hold no messages")
    return contacts


def write_contacts(path: str, contacts: Iterable[Contact], topic: str = "/contacts") -> None:
    """Write contacts as ``sensor_msgs/JointState`` messages (log time = stamp) into a new MCAP file."""
    w = BagWriter(path)
    try:
        for c in contacts:
            w.write(topic, JOINT_STATE, joint_state_dict(c), int(round(c.stamp * 1e9)))
    finally:
        w.finish()


__all__ = ["BagError", "BagWriter", "Contact", "read_contacts", "read_messages", "write_contacts", "topics"]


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

    Returns a dict: messages recovered per topic, total, whether the input was complete,
    and how many bytes at the end could not be read.
    """
    from mcap.writer import Writer
    scan = ChunkScan(path)
    complete = True
    try:
        f, reader, _ = _open_reader(path)
        f.close()
    except BagError:
        complete = False
    per_topic: dict[str, int] = {}
    total = 0
    with open(out, "wb") as fo:
        w = Writer(fo, chunk_size=64 * 1024)
        w.start(profile="ros2", library="bayes_cad_ros recover")
        schemas, channels = {}, {}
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
    if total == 0 and not complete:
        raise BagError(f"{path}: no complete chunk could be read ({scan.error or 'truncated'})")
    return {"input": path, "output": out, "complete": complete, "messages": total, "topics": per_topic,
            "unreadable_tail": scan.error}
