"""The node's intake queue (pure Python, no ROS): input messages in the order they arrived.

The rclpy executor hands a node one ready subscription at a time, always the first ready one in creation
order. Had each callback done the pipeline's work for its own message, the LiDAR would starve the odometry and
the later cameras under load: their messages wait in DDS (a reliable reader's full history then overwrites
them, uncounted) while the LiDAR ticks expire without a pose. So the node takes every waiting message into this
queue first and works it off in arrival order (the DDS reception time). At most `depth` messages per source
wait; a newer one pushes out the oldest of its source, which the caller counts (`<source>.queue_overflow`).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Queued:
    """One message: its arrival key (ns), the node clock and perf_counter at arrival, and its work."""

    key: int
    now: float
    wall: float
    work: Callable[[float, float], Any]     # work(now, wall)


class IntakeQueue:
    """Per-source FIFO queues, popped in arrival-key order across sources (see module docstring)."""

    def __init__(self) -> None:
        self._queues: dict[str, deque[Queued]] = {}

    def __len__(self) -> int:
        return sum(len(q) for q in self._queues.values())

    def put(self, source: str, depth: int, item: Queued) -> Queued | None:
        """Queue `item` of `source`; the oldest item of that source when it already held `depth` (else None)."""
        queue = self._queues.setdefault(source, deque())
        pushed_out = queue.popleft() if len(queue) >= max(1, depth) else None
        queue.append(item)
        return pushed_out

    def pop(self) -> Queued | None:
        """The earliest-arrived item of all sources (None when empty); ties go to the source queued first."""
        heads = [(q[0].key, k, q) for k, q in enumerate(self._queues.values()) if q]
        if not heads:
            return None
        return min(heads, key=lambda h: (h[0], h[1]))[2].popleft()
