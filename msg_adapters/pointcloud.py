"""PointCloud2 used as a table: one point per row, named scalar fields, vectorised via structured dtypes."""
from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from .backend import MsgTypes, from_time, make_header, time_parts
from .cdr import Header, Reader, Writer
from .errors import DecodeError

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NP_CODE = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4",
            FLOAT32: "f4", FLOAT64: "f8"}
_TYPE_NAME = {INT8: "INT8", UINT8: "UINT8", INT16: "INT16", UINT16: "UINT16", INT32: "INT32",
              UINT32: "UINT32", FLOAT32: "FLOAT32", FLOAT64: "FLOAT64"}
FLOATS = (FLOAT32, FLOAT64)
INTEGERS = (INT8, UINT8, INT16, UINT16, INT32, UINT32)


@dataclass(frozen=True)
class Column:
    """One table field: wire datatype written by encoders, datatypes accepted by decoders."""

    name: str
    datatype: int
    accept: tuple[int, ...]


def float_column(name: str) -> Column:
    """A FLOAT32 column (FLOAT64 also accepted on decode)."""
    return Column(name, FLOAT32, FLOATS)


def int_column(name: str, datatype: int) -> Column:
    """An integer column (any integer type of at most 32 bits accepted on decode)."""
    return Column(name, datatype, INTEGERS)


@dataclass(frozen=True)
class Table:
    """Decoded table: columns (float64 for float columns, int64 otherwise; n rows each), stamp (s), frame_id."""

    columns: dict[str, np.ndarray]
    stamp: float
    frame_id: str
    rows: int


def layout(columns: Sequence[Column]) -> tuple[list[tuple[str, int, int]], int]:
    """(name, offset, datatype) per column with natural alignment, and the point_step (multiple of 4)."""
    offset, out = 0, []
    for col in columns:
        size = np.dtype(_NP_CODE[col.datatype]).itemsize
        offset = -(-offset // size) * size
        out.append((col.name, offset, col.datatype))
        offset += size
    return out, -(-offset // 4) * 4


def encode_table(types: MsgTypes, columns: Sequence[Column], values: Mapping[str, np.ndarray],
                 stamp: float, frame_id: str) -> Any:
    """PointCloud2 (height 1, little endian, dense) holding `values[name]` for every column."""
    return table_message(types, columns, *table_rows(columns, values), stamp, frame_id)


def table_message(types: MsgTypes, columns: Sequence[Column], n: int, rows: bytes, stamp: float,
                  frame_id: str) -> Any:
    """PointCloud2 (height 1, little endian, dense) of `n` packed rows in the layout of `columns`."""
    fields, step, _ = _encoding(tuple(columns))
    point_fields = [types.new("sensor_msgs/msg/PointField", name=name, offset=off, datatype=dt, count=1)
                    for name, off, dt in fields]
    return types.new(
        "sensor_msgs/msg/PointCloud2", header=make_header(types, stamp, frame_id), height=1, width=n,
        fields=point_fields, is_bigendian=False, point_step=step, row_step=step * n,
        data=_uint8_payload(types, rows), is_dense=True)


def table_cdr(columns: Sequence[Column], n: int, rows: bytes, stamp: float, frame_id: str) -> bytes:
    """The CDR serialisation (little endian, zero padding) of table_message's PointCloud2, without building
    it: what rclpy's Publisher.publish takes as a serialised message."""
    _, step, fields_block = _encoding(tuple(columns))
    out = Writer()
    out.header(*time_parts(stamp), str(frame_id))
    out.pack("II", 4, 1, n)                     # height, width
    out.raw(fields_block)                       # 4-aligned, and a multiple of 4 long
    out.pack("III", 4, step, step * n, len(rows))
    out.raw(rows)
    out.pack("?", 1, True)                      # is_dense
    return out.getvalue()


def table_rows(columns: Sequence[Column], values: Mapping[str, np.ndarray]) -> tuple[int, bytes]:
    """Row count and the packed little-endian rows (padding bytes zero) of `values[name]` for every column."""
    fields, step = layout(columns)
    dtype = _encode_dtype(tuple(columns))
    n = len(np.asarray(values[columns[0].name]))
    rows = np.zeros(n, dtype=dtype)
    for name, _, _ in fields:
        col = np.asarray(values[name]).reshape(-1)
        if len(col) != n:
            raise ValueError(f"column {name!r} has {len(col)} rows, expected {n}")
        rows[name] = col
    return n, rows.tobytes()


@functools.lru_cache(maxsize=32)
def _encoding(columns: tuple[Column, ...]) -> tuple[list[tuple[str, int, int]], int, bytes]:
    """The layout of a column set: fields, point_step and the CDR of PointCloud2's fields sequence and
    is_bigendian (False) up to point_step (it starts 4-aligned, as it follows height and width)."""
    fields, step = layout(columns)
    block, _ = fields_cdr([PointFieldView(name, offset, datatype, 1) for name, offset, datatype in fields])
    return fields, step, block + b"\0\0\0\0"        # is_bigendian, then padding to point_step


@functools.lru_cache(maxsize=32)
def _encode_dtype(columns: tuple[Column, ...]) -> np.dtype:
    fields, step, _ = _encoding(columns)
    return np.dtype({"names": [f[0] for f in fields], "formats": ["<" + _NP_CODE[f[2]] for f in fields],
                     "offsets": [f[1] for f in fields], "itemsize": step})


def _uint8_payload(types: MsgTypes, raw: bytes) -> Any:
    # rclpy converts bytes to array('B') cheaply; rosbags dataclasses carry uint8 ndarrays.
    return raw if types.backend == "rclpy" else np.frombuffer(raw, dtype=np.uint8)


def decode_table(msg: Any, columns: Sequence[Column], what: str = "PointCloud2") -> Table:
    """Validate the structure of a PointCloud2 table (a message, or its CDR bytes) and return its required
    columns; raises DecodeError."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        msg = cloud_from_cdr(msg, what)
    try:
        height, width = _uint(msg.height, "height", what), _uint(msg.width, "width", what)
        step, row_step = _uint(msg.point_step, "point_step", what), _uint(msg.row_step, "row_step", what)
        big = bool(msg.is_bigendian)
        key, dtype = _known_layout(columns, msg.fields, step, big)
        fields = _field_map(msg.fields, what) if dtype is None else None
        data = _as_bytes(msg.data, what)
        stamp, frame_id = from_time(msg.header.stamp), str(msg.header.frame_id)
    except (AttributeError, TypeError) as exc:
        raise DecodeError(f"{what}: not a PointCloud2-like message ({exc})") from exc
    n = height * width
    if n and step == 0:
        raise DecodeError(f"{what}: point_step is 0 for {n} points")
    if row_step < width * step:
        raise DecodeError(f"{what}: row_step {row_step} < width {width} * point_step {step}")
    if len(data) != row_step * height:
        raise DecodeError(f"{what}: data has {len(data)} bytes, expected row_step*height = {row_step * height}")
    if dtype is None:
        dtype = _row_dtype(columns, fields, step, big, what)
        if key is not None and len(_DTYPES) < _DTYPES_MAX:
            _DTYPES[key] = dtype
    if row_step != width * step:
        data = data.reshape(height, row_step)[:, :width * step].reshape(-1)
    rows = np.frombuffer(data.tobytes(), dtype=dtype, count=n)
    with np.errstate(invalid="ignore"):          # signalling-NaN bit patterns are fine: rows get dropped
        cols = {c.name: rows[c.name].astype(np.float64 if c.accept == FLOATS else np.int64) for c in columns}
    return Table(cols, stamp, frame_id, n)


class PointFieldView(NamedTuple):
    """sensor_msgs/PointField as read from CDR."""

    name: str
    offset: int
    datatype: int
    count: int


class CloudView(NamedTuple):
    """sensor_msgs/PointCloud2 as read from CDR (data not copied)."""

    header: Header
    height: int
    width: int
    fields: tuple[PointFieldView, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview
    is_dense: bool


def cloud_from_cdr(data: Any, what: str = "PointCloud2") -> CloudView:
    """A PointCloud2's fields from its CDR bytes; DecodeError if they do not hold one."""
    r = Reader(data, what)
    header = r.header()
    height, width = r.unpack("II", 4)
    fields = _read_fields(r)
    big, = r.unpack("?", 1)
    step, row_step = r.unpack("II", 4)
    payload = r.octets()
    dense, = r.unpack("?", 1)
    return CloudView(header, height, width, fields, big, step, row_step, payload, dense)


_FIELD_LISTS: list[tuple[bytes, np.ndarray, tuple[PointFieldView, ...]]] = []  # (CDR, its mask, fields) seen
_FIELD_LISTS_MAX = 8


def _read_fields(r: Reader) -> tuple[PointFieldView, ...]:
    """The fields sequence; a field list seen before is recognised by its bytes (padding masked)."""
    for block, mask, fields in _FIELD_LISTS:
        if r.matches(block, mask):
            return fields
    fields = tuple(PointFieldView(r.string(), *r.unpack("IB3xI", 4)) for _ in range(r.count(16)))
    if r.order == "<" and len(_FIELD_LISTS) < _FIELD_LISTS_MAX:
        _FIELD_LISTS.append((*fields_cdr(fields), fields))
    return fields


def fields_cdr(fields: Sequence[PointFieldView]) -> tuple[bytes, np.ndarray]:
    """Little-endian CDR of a PointField sequence (zero padding) and its mask (0 at the padding bytes)."""
    block, mask = [struct.pack("<I", len(fields))], [b"\xff" * 4]
    for f in fields:
        text = f.name.encode()
        pad = -(len(text) + 1) % 4
        block.append(struct.pack("<I", len(text) + 1) + text + b"\0" * (1 + pad) +
                     struct.pack("<IB3xI", f.offset, f.datatype, f.count))
        mask.append(b"\xff" * (5 + len(text)) + b"\0" * pad + b"\xff" * 5 + b"\0" * 3 + b"\xff" * 4)
    return b"".join(block), np.frombuffer(b"".join(mask), np.uint8)


_DTYPES: dict[tuple, np.dtype] = {}       # row dtypes of the field layouts seen (a few per process)
_DTYPES_MAX = 64


def _known_layout(columns: Sequence[Column], fields: Any, step: int, big: bool) -> tuple[tuple | None, Any]:
    """The layout key of a message (its raw field values) and the row dtype built for it before, or None (then
    the fields are validated and the dtype built as for a first message; unhashable layouts are not kept)."""
    try:
        key = (tuple(columns), step, big, tuple((f.name, f.datatype, f.offset, f.count) for f in fields))
        return key, _DTYPES.get(key)
    except (AttributeError, TypeError):
        return None, None


def _row_dtype(columns: Sequence[Column], fields: dict[str, Any], step: int, big: bool,
               what: str) -> np.dtype:
    names, formats, offsets = [], [], []
    order = ">" if big else "<"
    for col in columns:
        f = fields.get(col.name)
        if f is None:
            raise DecodeError(f"{what}: required field {col.name!r} is missing (have {sorted(fields)})")
        datatype, offset, count = f
        if datatype not in col.accept:
            allowed = "/".join(_TYPE_NAME[t] for t in col.accept)
            got = _TYPE_NAME.get(datatype, str(datatype))
            raise DecodeError(f"{what}: field {col.name!r} has datatype {got}, expected {allowed}")
        if count != 1:
            raise DecodeError(f"{what}: field {col.name!r} has count {count}, expected 1")
        size = np.dtype(_NP_CODE[datatype]).itemsize
        if offset + size > step:
            raise DecodeError(f"{what}: field {col.name!r} (offset {offset}, {size} bytes) exceeds "
                              f"point_step {step}")
        names.append(col.name)
        formats.append(order + _NP_CODE[datatype])
        offsets.append(offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": max(step, 1)})


def _field_map(fields: Any, what: str) -> dict[str, tuple[int, int, int]]:
    out: dict[str, tuple[int, int, int]] = {}
    for f in fields:
        name = str(f.name)
        if name in out:
            raise DecodeError(f"{what}: field {name!r} appears twice")
        out[name] = (_uint(f.datatype, f"fields[{name}].datatype", what),
                     _uint(f.offset, f"fields[{name}].offset", what),
                     _uint(f.count, f"fields[{name}].count", what))
    return out


def _uint(value: Any, name: str, what: str) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError) as exc:
        raise DecodeError(f"{what}: {name} is not an integer ({value!r})") from exc
    if v < 0 or v >= 2 ** 32:
        raise DecodeError(f"{what}: {name} = {v} is outside uint32")
    return v


def _as_bytes(data: Any, what: str) -> np.ndarray:
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise DecodeError(f"{what}: data has dtype {data.dtype}, expected uint8")
        return data.reshape(-1)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError):
        pass
    try:
        values = np.asarray(list(data), dtype=np.int64).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise DecodeError(f"{what}: data is not a byte sequence ({exc})") from exc
    if values.size and (values.min() < 0 or values.max() > 255):
        raise DecodeError(f"{what}: data holds values outside 0..255")
    return values.astype(np.uint8)
