"""/diagnostics (diagnostic_msgs/DiagnosticArray) written as CDR bytes: the node publishes ~120 key-value
pairs a second, which as rclpy message objects cost it ~6 ms of CPU each time (building and converting them)."""
from __future__ import annotations

from typing import Mapping, NamedTuple, Sequence

from .cdr import Writer


class Status(NamedTuple):
    """One diagnostic_msgs/DiagnosticStatus."""

    level: int                      # OK 0, WARN 1, ERROR 2, STALE 3
    name: str
    message: str
    hardware_id: str
    values: Mapping[str, str]


def encode_diagnostics_cdr(sec: int, nanosec: int, statuses: Sequence[Status], frame_id: str = "") -> bytes:
    """The CDR bytes of a DiagnosticArray stamped (sec, nanosec) with these statuses (what Publisher.publish
    takes as a serialised message)."""
    out = Writer()
    out.header(sec, nanosec, frame_id)
    out.pack("I", 4, len(statuses))
    for s in statuses:
        out.pack("B", 1, s.level)
        for text in (s.name, s.message, s.hardware_id):
            out.string(text)
        out.pack("I", 4, len(s.values))
        for key, value in s.values.items():
            out.string(key)
            out.string(value)
    return out.getvalue()
