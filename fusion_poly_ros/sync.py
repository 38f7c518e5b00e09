"""Timestamp buffer: turns LiDAR-detection and per-camera 2D-detection messages, arriving in any order, into
ticks in strictly increasing stamp order (pure Python, no ROS).

Tick kinds
- sync: one LiDAR message at stamp t plus, per camera, its message closest to t within `sync_tolerance`
  (ties: the earlier one). Other messages of that camera inside the window are dropped ("superseded").
- async: camera messages that belong to no sync tick, grouped when they lie within the async window of the
  group's earliest message, at most one per camera (a second message of a camera starts the next group), never
  reaching into the +-tolerance window of a pending LiDAR message. The window is `async_cycle_fraction` of the
  camera period (the median of each camera's last stamp intervals, the fastest camera's), at least
  `async_window`: one cycle of all cameras makes one tick even when their trigger offsets spread wider than a
  fixed window, at any camera rate. The tick stamp is the group's LATEST camera
  stamp; every camera keeps its own stamp in `RawTick.cameras`. With `use_async=False` such groups are still
  formed (so they cannot block sync ticks) but dropped and counted as "async_disabled".

Emission (`poll(now)`), always of the earliest pending tick first:
- complete: no future message can still join it or form an earlier tick, assuming each source delivers in
  stamp order. A sync tick at t needs every camera's watermark (latest stamp seen) >= t + tolerance, or
  >= t + |dt| of the camera's chosen message (a later message could not be closer). An async group needs
  the watermark of each camera outside it past the group's closing bound, of each member camera past the
  group's latest stamp, and of the LiDAR >= latest + tolerance (no later LiDAR message can claim a member); or
- expired: `now - arrival of the tick's newest message >= max_latency`. Arrival times come from the caller
  (node clock, or bag log time); if omitted the stamp is used. Cameras left out of a sync tick are counted in
  missing_camera[cam].

Drops (all counted in `stats`): unknown source, non-finite stamp, implausible stamp (<= 0, more than
`reset_jump` before the first accepted stamp of the timeline, or more than `max_forward_jump` after the newest
one), exact duplicate (same source and stamp), late (a LiDAR stamp <= the last finalised tick, a camera stamp
<= the last finalised async tick or <= a finalised sync stamp + tolerance). A LiDAR stamp more than
`reset_jump` behind the latest LiDAR stamp seen but not before the timeline's first stamp (a looped bag) first
emits everything pending (forced), then clears the buffer; the next emitted tick has `reset_before=True`.
`timeline_confirm` consecutive implausible LiDAR stamps that follow each other (increasing, gaps <= reset_jump)
start a new timeline the same way (an earlier or much later bag); lone stray stamps never reset. Camera messages of the new timeline that arrive before that LiDAR message are dropped
(counted as late or duplicate). Stamps are strictly increasing between resets. Same pushes and polls -> same
ticks.
"""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

LIDAR = "lidar"
PERIOD_MEMORY = 9          # stamp intervals per camera behind its period estimate (their median)


@dataclass(frozen=True)
class RawTick:
    """One tick before calibration: payloads as pushed, each camera with its own stamp."""

    stamp: float
    sync: bool
    lidar: Any = None                                         # LiDAR payload (sync ticks only)
    cameras: Mapping[str, tuple[float, Any]] = field(default_factory=dict)   # camera -> (stamp, payload)
    reset_before: bool = False                                # caller must reset the tracker first
    missing: tuple[str, ...] = ()                             # configured cameras absent (sync ticks)
    forced: bool = False                                      # emitted by max_latency or flush()


@dataclass(frozen=True, eq=False)
class _Msg:
    stamp: float
    order: int          # camera index (0 for LiDAR): deterministic tie-break
    source: str
    payload: Any
    arrival: float

    def key(self) -> tuple[float, int]:
        return (self.stamp, self.order)


@dataclass
class _Candidate:
    stamp: float
    sync: bool
    lidar: _Msg | None
    members: dict[str, _Msg]
    complete: bool

    def newest_arrival(self) -> float:
        arrivals = [m.arrival for m in self.members.values()]
        if self.lidar is not None:
            arrivals.append(self.lidar.arrival)
        return max(arrivals)


class TimestampBuffer:
    """Reorders and groups detection messages into RawTicks (see module docstring)."""

    def __init__(self, cameras: Sequence[str], sync_tolerance: float = 0.05, async_window: float = 0.06,
                 max_latency: float = 0.3, use_async: bool = True, reset_jump: float = 1.0,
                 duplicate_memory: int = 512, max_forward_jump: float = 10.0, timeline_confirm: int = 3,
                 async_cycle_fraction: float = 0.9) -> None:
        cameras = tuple(cameras)
        if len(set(cameras)) != len(cameras) or LIDAR in cameras:
            raise ValueError(f"camera names must be unique and not {LIDAR!r}: {list(cameras)}")
        if min(sync_tolerance, async_window, max_latency, reset_jump, max_forward_jump) < 0 or timeline_confirm < 1:
            raise ValueError("sync_tolerance, async_window, max_latency, reset_jump and max_forward_jump must be "
                             ">= 0, timeline_confirm >= 1")
        if not 0 <= async_cycle_fraction < 1:
            raise ValueError("async_cycle_fraction must be in [0, 1)")
        self.async_cycle_fraction = float(async_cycle_fraction)
        self.cameras = cameras
        self.sync_tolerance, self.async_window = float(sync_tolerance), float(async_window)
        self.max_latency, self.use_async, self.reset_jump = float(max_latency), bool(use_async), float(reset_jump)
        self._order = {LIDAR: 0, **{c: i for i, c in enumerate(cameras)}}
        self._memory = duplicate_memory
        self.max_forward_jump, self.timeline_confirm = float(max_forward_jump), int(timeline_confirm)
        self._first: float | None = None          # first accepted stamp of the timeline
        self._newest = -math.inf                  # newest accepted stamp of any source
        self._candidates: list[float] = []        # consecutive implausible LiDAR stamps (a new timeline?)
        self._counts: dict[str, int] = {}
        self.last_drop = ""                       # the reason push() last returned False for
        self._missing = {c: 0 for c in cameras}
        self._late = {s: 0 for s in self._order}
        self._out: list[RawTick] = []
        self._clear()
        self._reset_pending = False

    # ----------------------------------------------------------------- input
    def push(self, source: str, stamp: float, payload: Any, arrival: float | None = None) -> bool:
        """Offer one message; returns False if it was dropped (and counted; the reason in `last_drop`)."""
        if source not in self._order:
            return self._drop("unknown_source")
        stamp = float(stamp)
        if not math.isfinite(stamp):
            return self._drop("bad_stamp")
        if not self._plausible(source, stamp):
            return self._drop("implausible_stamp")
        if source == LIDAR and stamp < self._watermark[LIDAR] - self.reset_jump:
            self._reset()
            self._newest = stamp
        if stamp in self._seen[source][1]:
            return self._drop("duplicate")
        if stamp <= (self._lidar_closed if source == LIDAR else self._camera_closed):
            self._late[source] += 1
            return self._drop("late")
        self._remember(source, stamp)
        if source != LIDAR and stamp > self._watermark[source] > -math.inf:
            self._intervals[source].append(stamp - self._watermark[source])
        msg = _Msg(stamp, self._order[source], source, payload, stamp if arrival is None else float(arrival))
        queue = self._lidar if source == LIDAR else self._pending[source]
        bisect.insort(queue, msg, key=_Msg.key)
        self._candidate = None
        self._watermark[source] = max(self._watermark[source], stamp)
        self._newest = max(self._newest, stamp)
        if self._first is None:
            self._first = stamp
        self._count("accepted")
        return True

    def poll(self, now: float) -> list[RawTick]:
        """Ticks that are complete, or whose newest message arrived at least max_latency before `now`."""
        while True:
            cand = self._next_candidate()
            if cand is None or not (cand.complete or now - cand.newest_arrival() >= self.max_latency):
                break
            self._finalise(cand)
        return self._take()

    def flush(self) -> list[RawTick]:
        """Emit everything still pending (end of input)."""
        self._drain()
        return self._take()

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: sync_ticks, async_ticks, async_disabled, forced, late (+ late_by_source), duplicate,
        missing_camera[cam], superseded, resets, unknown_source, bad_stamp, implausible_stamp, accepted."""
        keys = ("accepted", "sync_ticks", "async_ticks", "async_disabled", "forced", "late", "duplicate",
                "superseded", "resets", "unknown_source", "bad_stamp", "implausible_stamp")
        out: dict[str, Any] = {k: self._counts.get(k, 0) for k in keys}
        out["late_by_source"] = dict(self._late)
        out["missing_camera"] = dict(self._missing)
        return out

    # --------------------------------------------------------------- internals
    def _plausible(self, source: str, stamp: float) -> bool:
        """Stamp inside the timeline; LiDAR stamps outside it may confirm a new timeline (then it resets)."""
        if stamp <= 0:
            return False
        if self._first is None or self._first - self.reset_jump <= stamp <= self._newest + self.max_forward_jump:
            if source == LIDAR:
                self._candidates.clear()
            return True
        if source != LIDAR:
            return False
        last = self._candidates[-1] if self._candidates else None
        if last is not None and not last < stamp <= last + self.reset_jump:
            self._candidates.clear()
        self._candidates.append(stamp)
        if len(self._candidates) < self.timeline_confirm:
            return False
        self._reset()
        self._first, self._newest = self._candidates[0], stamp
        self._candidates.clear()
        return True

    def _clear(self) -> None:
        self._lidar: list[_Msg] = []
        self._pending: dict[str, list[_Msg]] = {c: [] for c in self.cameras}
        self._watermark = {s: -math.inf for s in self._order}
        self._seen = {s: (deque(), set()) for s in self._order}
        self._intervals = {c: deque(maxlen=PERIOD_MEMORY) for c in self.cameras}
        self._lidar_closed = -math.inf
        self._camera_closed = -math.inf
        self._candidate: tuple[_Candidate | None] | None = None      # _next_candidate's, while valid

    def _reset(self) -> None:
        self._drain()
        self._clear()
        self._reset_pending = True
        self._count("resets")

    def _drain(self) -> None:
        while (cand := self._next_candidate()) is not None:
            self._finalise(cand)

    def _take(self) -> list[RawTick]:
        out, self._out = self._out, []
        return out

    def _drop(self, reason: str) -> bool:
        self._count(reason)
        self.last_drop = reason
        return False

    def _count(self, key: str, n: int = 1) -> None:
        self._counts[key] = self._counts.get(key, 0) + n

    def _remember(self, source: str, stamp: float) -> None:
        order, members = self._seen[source]
        order.append(stamp)
        members.add(stamp)
        if len(order) > self._memory:
            members.discard(order.popleft())

    def _next_candidate(self) -> _Candidate | None:
        """The next tick to form (kept until a message is accepted or a tick finalised: polls in between see the
        same queues and watermarks, so they only re-check its age)."""
        if self._candidate is None:
            self._candidate = (self._find_candidate(),)
        return self._candidate[0]

    def _find_candidate(self) -> _Candidate | None:
        heads = [q[0] for q in self._pending.values() if q]
        first_cam = min(heads, key=_Msg.key) if heads else None
        lidar = self._lidar[0] if self._lidar else None
        if lidar is not None and (first_cam is None or first_cam.stamp >= lidar.stamp - self.sync_tolerance):
            return self._sync_candidate(lidar)
        if first_cam is not None:
            limit = lidar.stamp - self.sync_tolerance if lidar is not None else math.inf
            return self._async_candidate(first_cam, limit)
        return None

    def _sync_candidate(self, lidar: _Msg) -> _Candidate:
        t, tol = lidar.stamp, self.sync_tolerance
        members, complete = {}, True
        for cam, queue in self._pending.items():
            inside = [m for m in queue if abs(m.stamp - t) <= tol]
            best = min(inside, key=lambda m: (abs(m.stamp - t), m.stamp)) if inside else None
            if best is not None:
                members[cam] = best
            # a later message of this camera (stamp > watermark) can no longer be closer to t
            reach = tol if best is None else min(tol, abs(best.stamp - t))
            complete = complete and self._watermark[cam] >= t + reach
        return _Candidate(t, True, lidar, members, complete)

    def async_window_now(self) -> float:
        """The current async window: a fraction of the fastest camera's period, at least `async_window`."""
        periods = [sorted(q)[len(q) // 2] for q in self._intervals.values() if q]
        return max(self.async_window, self.async_cycle_fraction * min(periods)) if periods else self.async_window

    def _async_candidate(self, first: _Msg, limit: float) -> _Candidate:
        bound = min(first.stamp + self.async_window_now(), limit)
        members: dict[str, _Msg] = {}
        candidates = sorted((m for q in self._pending.values() for m in q if m.stamp <= bound and m.stamp < limit),
                            key=_Msg.key)
        for m in candidates:
            if m.source in members:
                # the repeat opens the next group; members at its stamp go with it, so stamps stay increasing
                bound = m.stamp
                members = {c: x for c, x in members.items() if x.stamp < bound}
                break
            members[m.source] = m
        latest = max(m.stamp for m in members.values())
        # a member camera's next message only matters if it would precede `latest` (it truncates the group)
        complete = (all(self._watermark[c] >= (latest if c in members else bound) for c in self.cameras)
                    and self._watermark[LIDAR] >= latest + self.sync_tolerance)
        return _Candidate(latest, False, None, members, complete)

    def _finalise(self, cand: _Candidate) -> None:
        self._candidate = None
        for cam, m in cand.members.items():
            self._pending[cam].remove(m)
        if cand.sync:
            self._lidar.pop(0)
            self._drop_superseded(cand.stamp + self.sync_tolerance)
            self._lidar_closed = max(self._lidar_closed, cand.stamp)
            self._camera_closed = max(self._camera_closed, cand.stamp + self.sync_tolerance)
        else:
            self._lidar_closed = max(self._lidar_closed, cand.stamp)
            self._camera_closed = max(self._camera_closed, cand.stamp)
        if not cand.sync and not self.use_async:
            self._count("async_disabled")
            return
        self._emit(cand)

    def _drop_superseded(self, upto: float) -> None:
        for cam, queue in self._pending.items():
            cut = bisect.bisect_right(queue, upto, key=lambda m: m.stamp)
            if cut:
                self._count("superseded", cut)
                del queue[:cut]

    def _emit(self, cand: _Candidate) -> None:
        cameras = {c: (cand.members[c].stamp, cand.members[c].payload) for c in self.cameras if c in cand.members}
        missing = tuple(c for c in self.cameras if c not in cand.members) if cand.sync else ()
        for c in missing:
            self._missing[c] += 1
        self._count("sync_ticks" if cand.sync else "async_ticks")
        if not cand.complete:
            self._count("forced")
        self._out.append(RawTick(
            stamp=cand.stamp, sync=cand.sync, lidar=cand.lidar.payload if cand.lidar else None, cameras=cameras,
            reset_before=self._reset_pending, missing=missing, forced=not cand.complete))
        self._reset_pending = False
