"""The reliability suite (fusion_poly_ros/reliability.py) against a node subprocess, with a short 3x-density phase
(`fusion-poly reliability` runs it for 60 s): no crash, every message counted in, flat memory, /diagnostics
through the oversized tables, a prompt clean exit on SIGINT."""
from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from fusion_poly_ros.reliability import DIAG_PERIOD, format_report, run_suite  # noqa: E402


@pytest.fixture(scope="module")
def report():
    return run_suite(load_seconds=4.0)


def test_the_node_survives_every_case_and_counts_every_message(report):
    text = format_report(report)
    assert not report.crashed, text + report.stderr_tail
    assert len(report.cases) >= 30 and report.uncounted == 0, text
    assert report.received["/lidar/detections"] >= report.sent["/lidar/detections"], text
    drops = report.drops
    assert drops["lidar.decode_error"] >= 8 and drops["camera.CAM_FRONT.decode_error"] >= 8, text
    assert drops["buffer.implausible_stamp"] >= 120 and drops["tick.rows_over_cap_3d"] == 9000 + 199000, text
    assert not any(k.startswith("internal_error") or k == "tracker_error" for k in drops), text


def test_memory_stays_flat_and_diagnostics_keep_coming(report):
    text = format_report(report)
    assert report.rss_growth_mb < 10.0, text
    assert report.diag_gap_oversized_s < 10 * DIAG_PERIOD, text


def test_sigint_during_a_big_tick_exits_cleanly(report):
    assert report.exit_code == 0, format_report(report) + report.stderr_tail


def test_play_does_not_wait_for_subscribers_the_node_lacks(report):
    assert not any("waited for subscribers" in c for c in report.cases), format_report(report)
