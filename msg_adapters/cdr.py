"""Reading serialised ROS 2 messages (CDR, XCDR1 plain encapsulation, either byte order) without building
message objects: the node takes its stream topics raw and decodes them from these bytes.

Only the fields the decoders use are read; the rest is skipped by its size. Every read is bounds-checked: bytes
that do not hold the message raise DecodeError.
"""
from __future__ import annotations

import functools
import struct
from typing import Any, NamedTuple

import numpy as np

from .errors import DecodeError

_ORDER = {b"\x00\x00": ">", b"\x00\x01": "<"}     # CDR_BE, CDR_LE (the options bytes are ignored)


class Time(NamedTuple):
    """builtin_interfaces/Time."""

    sec: int
    nanosec: int


class Header(NamedTuple):
    """std_msgs/Header."""

    stamp: Time
    frame_id: str


class Reader:
    """A cursor over CDR bytes: alignment is relative to the end of the 4-byte encapsulation header."""

    def __init__(self, data: Any, what: str) -> None:
        try:
            self.data = memoryview(data).cast("B")
        except TypeError as exc:
            raise DecodeError(f"{what}: not serialised bytes ({exc})") from exc
        self.what = what
        order = _ORDER.get(bytes(self.data[:2]))
        if order is None or len(self.data) < 4:
            raise DecodeError(f"{what}: not a CDR message (encapsulation {bytes(self.data[:4])!r})")
        self.order, self.pos = order, 4

    def unpack(self, fmt: str, align: int) -> tuple:
        """Values of struct format `fmt` (no byte order in it) at the next `align`-aligned position."""
        pos = self.pos + (-(self.pos - 4) % align)
        layout = _struct(self.order + fmt)
        try:
            out = layout.unpack_from(self.data, pos)
        except struct.error:
            raise DecodeError(f"{self.what}: message ends at byte {len(self.data)}, reading at {pos}") from None
        self.pos = pos + layout.size
        return out

    def uint32(self) -> int:
        """One uint32."""
        return self.unpack("I", 4)[0]

    def string(self) -> str:
        """A string (uint32 length including its NUL, UTF-8 bytes, NUL)."""
        n = self.unpack("I", 4)[0]
        start = self.pos
        end = start + n
        if n == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise DecodeError(f"{self.what}: bad string of length {n} at byte {start}")
        try:
            text = str(self.data[start:end - 1], "utf-8")
        except UnicodeDecodeError as exc:
            raise DecodeError(f"{self.what}: string at byte {start} is not UTF-8") from exc
        self.pos = end
        return text

    def octets(self) -> memoryview:
        """A sequence<uint8> (uint32 length, bytes), not copied."""
        n = self.uint32()
        end = self.pos + n
        if end > len(self.data):
            raise DecodeError(f"{self.what}: {n} data bytes announced at byte {self.pos}, message has "
                              f"{len(self.data)}")
        out, self.pos = self.data[self.pos:end], end
        return out

    def header(self) -> Header:
        """A std_msgs/Header."""
        sec, nanosec = self.unpack("iI", 4)
        return Header(Time(sec, nanosec), self.string())

    def matches(self, block: bytes, mask: np.ndarray) -> bool:
        """Whether the bytes at the next 4-aligned position, ANDed with `mask` (uint8, 0 at padding bytes,
        whose content is arbitrary), are `block`; if so, step past them. Little-endian blocks: never matches
        a big-endian message."""
        pos = self.pos + (-(self.pos - 4) % 4)
        if self.order != "<" or len(self.data) - pos < len(block):
            return False
        if (np.frombuffer(self.data, np.uint8, len(block), pos) & mask).tobytes() != block:
            return False
        self.pos = pos + len(block)
        return True

    def need(self, size: int) -> None:
        """DecodeError unless at least `size` bytes follow the position."""
        if len(self.data) - self.pos < size:
            raise DecodeError(f"{self.what}: message ends at byte {len(self.data)}, {size} more bytes expected "
                              f"after byte {self.pos}")

    def count(self, min_size: int) -> int:
        """A sequence length whose elements need at least `min_size` bytes each (bounded by what is left)."""
        n = self.uint32()
        if n * min_size > len(self.data) - self.pos:
            raise DecodeError(f"{self.what}: a sequence of {n} elements at byte {self.pos} overruns the message")
        return n


@functools.lru_cache(maxsize=None)
def _struct(fmt: str) -> struct.Struct:
    return struct.Struct(fmt)


class Writer:
    """Builds CDR bytes (little endian, zero padding): alignment relative to the end of the encapsulation."""

    def __init__(self) -> None:
        self._parts: list[bytes] = [CDR_LE]
        self._pos = 0

    def pack(self, fmt: str, align: int, *values: Any) -> None:
        """`values` in struct format `fmt` (no byte order in it) at the next `align`-aligned position."""
        data = _PADDING[-self._pos % align] + _struct("<" + fmt).pack(*values)
        self._parts.append(data)
        self._pos += len(data)

    def string(self, text: str) -> None:
        """A string: uint32 length including the NUL, UTF-8 bytes, NUL."""
        raw = text.encode()
        data = _PADDING[-self._pos % 4] + _UINT32.pack(len(raw) + 1) + raw + b"\0"
        self._parts.append(data)
        self._pos += len(data)

    def raw(self, data: bytes) -> None:
        """Bytes already serialised, appended as they are (no alignment)."""
        self._parts.append(data)
        self._pos += len(data)

    def header(self, sec: int, nanosec: int, frame_id: str) -> None:
        """A std_msgs/Header."""
        self.pack("iI", 4, sec, nanosec)
        self.string(frame_id)

    def getvalue(self) -> bytes:
        """The message's bytes."""
        return b"".join(self._parts)


_PADDING = [b"\0" * n for n in range(8)]
_UINT32 = struct.Struct("<I")
CDR_LE = b"\0\1\0\0"        # encapsulation: CDR, little endian, no options
