"""Bookkeeping behind the node's /diagnostics (pure Python, no ROS): input rates, drop counters by reason,
tick latency percentiles and per-reason log throttling."""
from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

OK, WARN, ERROR = 0, 1, 2


class RateMeter:
    """Message rate over a sliding window of arrival times (seconds, monotonic)."""

    def __init__(self, window: float = 5.0) -> None:
        self.window = float(window)
        self._times: deque[float] = deque()
        self.total = 0
        self.last: float | None = None

    def tick(self, now: float) -> None:
        self._times.append(now)
        self.total += 1
        self.last = now
        self._trim(now)

    def rate(self, now: float) -> float:
        """Messages per second over the last `window` seconds (0 with fewer than two messages)."""
        self._trim(now)
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], self._times[-1] - self._times[0])
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def _trim(self, now: float) -> None:
        while self._times and self._times[0] < now - self.window:
            self._times.popleft()


class LatencyWindow:
    """The last `size` latencies (seconds) with nearest-rank percentiles."""

    def __init__(self, size: int = 1000) -> None:
        self._values: deque[float] = deque(maxlen=size)

    def add(self, seconds: float) -> None:
        self._values.append(float(seconds))

    def __len__(self) -> int:
        return len(self._values)

    def percentile(self, q: float) -> float:
        """Nearest-rank q-th percentile (NaN when empty)."""
        if not self._values:
            return math.nan
        ordered = sorted(self._values)
        rank = max(1, math.ceil(q / 100.0 * len(ordered)))
        return ordered[rank - 1]


def flatten_counts(prefix: str, stats: Mapping[str, Any]) -> dict[str, int]:
    """{"a": 1, "b": {"x": 2}} -> {"prefix.a": 1, "prefix.b.x": 2} (integers only, zeros kept)."""
    out: dict[str, int] = {}
    for key, value in stats.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            out.update(flatten_counts(name, value))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name] = int(value)
    return out


class LogThrottle:
    """Allows one log line per key every `period` seconds and reports how many were suppressed meanwhile."""

    def __init__(self, period: float = 5.0) -> None:
        self.period = float(period)
        self._last: dict[str, float] = {}
        self._suppressed: Counter = Counter()

    def allow(self, key: str, now: float) -> int | None:
        """None to suppress; else the number of suppressed messages since the last allowed one."""
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            self._suppressed[key] += 1
            return None
        self._last[key] = now
        return self._suppressed.pop(key, 0)


@dataclass
class StatusEntry:
    """One DiagnosticStatus before conversion to a message."""

    name: str
    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


def fmt(value: Any) -> str:
    """Diagnostic value text: floats with 3 decimals ("nan" when undefined)."""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.3f}"
    return str(value)


def drop_status(name: str, drops: Mapping[str, int], previous: Mapping[str, int]) -> StatusEntry:
    """Every drop counter; WARN while any of them grew since the previous report."""
    grew = sorted(k for k, v in drops.items() if v > previous.get(k, 0))
    level = WARN if grew else OK
    message = f"new drops: {', '.join(grew)}" if grew else "no new drops"
    return StatusEntry(name, level, message, {k: fmt(v) for k, v in sorted(drops.items())})


def input_status(name: str, meters: Mapping[str, RateMeter], now: float, stale_after: float) -> StatusEntry:
    """Rate and message count per input topic; WARN when a topic that delivered before went silent."""
    values: dict[str, str] = {}
    silent = []
    for topic, meter in sorted(meters.items()):
        rate = meter.rate(now)
        values[f"{topic} rate_hz"] = fmt(rate)
        values[f"{topic} received"] = fmt(meter.total)
        if meter.last is not None and now - meter.last > stale_after:
            silent.append(topic)
    level = WARN if silent else OK
    return StatusEntry(name, level, f"silent: {', '.join(silent)}" if silent else "receiving", values)


def tick_status(name: str, counts: Mapping[str, int], latency: LatencyWindow, tracks: int,
                extra: Iterable[tuple[str, Any]] = ()) -> StatusEntry:
    """Tick counts, latency p50/p99 (ms) over the recent window and the live track count."""
    values = {k: fmt(v) for k, v in counts.items()}
    values["latency_p50_ms"] = fmt(1e3 * latency.percentile(50))
    values["latency_p99_ms"] = fmt(1e3 * latency.percentile(99))
    values["latency_samples"] = fmt(len(latency))
    values["tracks"] = fmt(tracks)
    values.update({k: fmt(v) for k, v in extra})
    return StatusEntry(name, OK, f"{tracks} tracks", values)


def camera_statuses(prefix: str, health: Mapping[str, Mapping[str, Any]]) -> list[StatusEntry]:
    """One status per camera the health estimator has seen: reprojection_px, correction_deg, state (ok,
    correcting, excluded) and the pairs behind them; WARN while excluded."""
    out = []
    for cam, h in sorted(health.items()):
        state = str(h["state"])
        level = WARN if state == "excluded" else OK
        text = {"ok": "calibration fits", "correcting": f"extrinsic corrected by {h['correction_deg']:.2f} deg",
                "excluded": "excluded from fusion: reprojection error too large"}.get(state, state)
        out.append(StatusEntry(f"{prefix}: camera {cam}", level, text, {
            "state": state, "reprojection_px": fmt(float(h["reprojection_px"])),
            "correction_deg": fmt(float(h["correction_deg"])), "pairs": fmt(int(h["pairs"])),
            "match_rate": fmt(float(h["match_rate"]))}))
    return out


class Periodic:
    """Calls `fn()` every `period` s (monotonic clock) in a daemon thread of its own, from start until stop();
    a call that overran its period is followed by the next one at once, then the schedule goes on from there."""

    def __init__(self, period: float, fn: Callable[[], None], name: str) -> None:
        self.period = float(period)
        self._fn = fn
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due = time.monotonic() + self.period
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            self._fn()
            due = max(due + self.period, time.monotonic())

    def stop(self) -> None:
        """Stop, and wait for a running call to finish (unless called from that call)."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
