"""What keeps the node up (pure Python, no ROS): logging that cannot raise, and a watch on tick durations.

rclpy refuses a change of severity at one call site (ValueError "Logger severity cannot be changed between
calls"), so `log_safely` calls each severity from a line of its own, and any failure of the logger itself ends
up on stderr instead of in the caller.
"""
from __future__ import annotations

import sys
import threading
import time
from typing import Any

INFO, WARN, ERROR = "info", "warn", "error"


def log_safely(logger: Any, level: str, text: str) -> None:
    """Log `text` at `level` (INFO, WARN, ERROR) with `logger` (None: straight to stderr); never raises."""
    try:
        if level == ERROR:
            logger.error(text)
        elif level == WARN:
            logger.warning(text)
        else:
            logger.info(text)
    except Exception as exc:  # noqa: BLE001 - a broken logger must not take the node down
        try:
            print(f"[{level.upper()}] {text} (logger failed: {type(exc).__name__}: {exc})", file=sys.stderr)
        except Exception:  # noqa: BLE001 - stderr closed: nothing left to tell
            pass


class TickWatch:
    """Durations of ticks against a budget: overruns, the longest tick, and the one running now.

    `start()`/`stop()` come from the thread that runs ticks; `snapshot()` may be read from another one (the
    diagnostics timer), also while a tick runs.
    """

    def __init__(self, budget: float) -> None:
        self.budget = float(budget)
        self.overruns = 0
        self.longest = 0.0
        self._started: float | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        with self._lock:
            self._started = time.monotonic()

    def stop(self) -> float:
        """End the running tick; its duration (s)."""
        with self._lock:
            if self._started is None:
                return 0.0
            took, self._started = time.monotonic() - self._started, None
            self.longest = max(self.longest, took)
            if took > self.budget:
                self.overruns += 1
            return took

    def running(self) -> float:
        """Seconds the current tick has been running (0 when none runs)."""
        with self._lock:
            return 0.0 if self._started is None else time.monotonic() - self._started

    def snapshot(self) -> dict[str, float | int]:
        """tick_budget_ms, tick_overruns (a tick over budget now counts as one), tick_max_ms, tick_running_ms."""
        running = self.running()
        return {"tick_budget_ms": 1e3 * self.budget, "tick_overruns": self.overruns + int(running > self.budget),
                "tick_max_ms": 1e3 * max(self.longest, running), "tick_running_ms": 1e3 * running}
