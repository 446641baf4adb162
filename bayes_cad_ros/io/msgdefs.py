"""ROS 2 message types without rclpy: ``ros2msg`` schema text and CDR bytes of plain data.

Both come from one type store, rosbags' built-in ROS 2 Jazzy definitions
(``rosbags.typesys.Stores.ROS2_JAZZY``; rosbags is pinned in ``requirements.lock``): the
schema text is its :meth:`~rosbags.typesys.store.Typestore.generate_msgdef` (the rosbag2
layout ``mcap_ros2``, ``rosbags``, ``ros2 bag`` and Foxglove parse), the bytes its
``serialize_cdr`` (exact CDR).  Plain data is what :func:`bayes_cad_ros.ros.conversions.msg_to_dict`
makes of a message: nested dicts, lists, numbers and strings; a missing field is zero.
"""

import functools
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Nodetype, Typestore

NUMERIC = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
           "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
           "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """Return rosbags' ROS 2 Jazzy types, built once."""
    return get_typestore(Stores.ROS2_JAZZY)


def full_name(datatype: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type`` (KeyError for an unknown type)."""
    pkg, _, name = datatype.partition("/")
    full = f"{pkg}/msg/{name.split('/')[-1]}"
    if full not in typestore().fielddefs:
        raise KeyError(f"unknown message type {datatype!r}")
    return full


@functools.lru_cache(maxsize=None)
def schema_text(datatype: str) -> str:
    """Return the ``ros2msg`` schema text of a type with its dependencies.

    Parameters
    ----------
    datatype : str
        ``pkg/msg/Type`` or ``pkg/Type``.

    Returns
    -------
    str
        The type's definition, then one ``====``-separated ``MSG: pkg/Type`` block per dependency.
    """
    return typestore().generate_msgdef(full_name(datatype), ros_version=2)[0]


def _base(typ: str, v: Any) -> Any:
    if typ in ("string", "wstring"):
        return "" if v is None else str(v)
    if typ == "bool":
        return bool(v)
    return (float if typ.startswith("float") else int)(0 if v is None else v)


def _value(desc: tuple[Any, Any], v: Any, where: str) -> Any:
    kind, detail = desc
    if kind == Nodetype.BASE:
        return _base(detail[0], v)
    if kind == Nodetype.NAME:
        return _message(detail, v or {}, where)
    (sub, subdetail), length = detail                    # ARRAY (fixed length) or SEQUENCE
    items = list(v) if v is not None else []
    if sub == Nodetype.BASE and subdetail[0] in NUMERIC:
        return np.asarray(items if items or not length else [0] * length, dtype=NUMERIC[subdetail[0]])
    return [_value((sub, subdetail), x, f"{where}[{i}]") for i, x in enumerate(items)]


def _message(typename: str, data: dict[str, Any], where: str) -> Any:
    fields = typestore().fielddefs[typename][1]
    bad = set(data) - {name for name, _ in fields}
    if bad:
        raise ValueError(f"{where}: no field(s) {sorted(bad)} in {typename}")
    return typestore().types[typename](**{name: _value(desc, data.get(name), f"{where}.{name}") for name, desc in fields})


def encode(datatype: str, data: dict[str, Any]) -> bytes:
    """Serialise plain data to CDR.

    Parameters
    ----------
    datatype : str
        ``pkg/msg/Type`` or ``pkg/Type``.
    data : dict
        Field values (nested dicts and lists); missing fields are zero or empty.

    Returns
    -------
    bytes
        Exact CDR (little endian, with its encapsulation header).

    Raises
    ------
    ValueError
        A field the type does not have, naming its path.
    """
    name = full_name(datatype)
    return bytes(typestore().serialize_cdr(_message(name, data, name), name))
