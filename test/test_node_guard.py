"""The node's last line of defence: logging that cannot raise, a guard that cannot fail, the bag-only topics."""
from __future__ import annotations

import queue

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

from msg_adapters import encode_detections3d, get_msg_types  # noqa: E402

from fusion_poly_ros.core.types import CLASS_INDEX, Detections3D  # noqa: E402
from fusion_poly_ros.node import FusionPolyNode  # noqa: E402
from fusion_poly_ros.node_guard import ERROR, WARN, TickWatch, log_safely  # noqa: E402

TYPES = get_msg_types("rclpy")


def diagnostics_of(raw: bytes):
    """The DiagnosticArray the node published (as CDR bytes)."""
    return TYPES.deserialize(raw, "diagnostic_msgs/msg/DiagnosticArray")


def make_node(ctx):
    return FusionPolyNode(context=ctx, parameter_overrides=[Parameter("cameras", value=["CAM_FRONT"])])


def callback(node, topic):
    return next(s.callback for s in node.subscriptions if s.topic_name == topic)


def car_table(stamp):
    dets = Detections3D([[5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]], None, [0.9], [CLASS_INDEX["car"]])
    return encode_detections3d(dets, stamp, "map", TYPES)


def tracker_of(node):
    return node.pipeline.tracker


def test_rclpy_refuses_a_severity_change_at_one_call_site_and_log_safely_does_not_care(context):
    logger = rclpy.logging.get_logger("guard_test")

    def one_site(error):
        (logger.error if error else logger.warning)("x")

    one_site(False)
    with pytest.raises(ValueError, match="severity"):
        one_site(True)
    for level in (WARN, ERROR, WARN, ERROR):
        log_safely(logger, level, "no exception, whatever the order")


def test_an_error_after_a_warning_never_escapes_the_guard(context):
    node = make_node(context)
    callback(node, "/lidar/detections")(PointCloud2())          # undecodable: counted, a warning logged
    boom = node._guard("inject", lambda: 1 / 0)
    boom()
    boom()
    drops = node.drop_counts()
    assert drops["lidar.decode_error"] == 1 and drops["internal_error.inject"] == 2
    node.destroy_node()


def test_a_tracker_failure_after_warnings_resets_the_tracker_and_the_node_goes_on(context, monkeypatch):
    node = make_node(context)
    lidar = callback(node, "/lidar/detections")
    lidar(PointCloud2())                                         # a warning first
    monkeypatch.setattr(tracker_of(node), "step", lambda tick: 1 / 0)
    lidar(car_table(10.0))
    node.flush()                                                 # the tick is stepped: the tracker fails
    assert node.drop_counts()["tracker_error"] == 1
    monkeypatch.undo()
    lidar(car_table(10.5))
    node.flush()
    assert len(node.last_tracks) == 1
    node.destroy_node()


def test_the_guard_survives_a_logger_that_raises(context, monkeypatch, capsys):
    node = make_node(context)

    class Broken:
        def __getattr__(self, name):
            raise RuntimeError("logger gone")

    monkeypatch.setattr(node, "get_logger", lambda: Broken())
    callback(node, "/lidar/detections")(PointCloud2())
    node._guard("inject", lambda: 1 / 0)()
    assert node.drop_counts()["internal_error.inject"] == 1
    assert "logger gone" in capsys.readouterr().err
    node.destroy_node()


def test_the_node_subscribes_to_the_bag_only_topics(context):
    node = make_node(context)
    topics = {s.topic_name for s in node.subscriptions}
    assert {"/nuscenes/sample_token", "/nuscenes/gt"} <= topics
    node.destroy_node()


def test_tick_watch_counts_overruns_and_reports_a_tick_still_running(monkeypatch):
    now = [100.0]
    monkeypatch.setattr("fusion_poly_ros.node_guard.time.monotonic", lambda: now[0])
    watch = TickWatch(budget=0.1)
    watch.start()
    now[0] += 0.05
    assert watch.stop() == pytest.approx(0.05) and watch.overruns == 0
    watch.start()
    now[0] += 0.25
    snap = watch.snapshot()                                      # still running, already over budget
    assert snap["tick_overruns"] == 1 and snap["tick_running_ms"] == pytest.approx(250.0)
    watch.stop()
    assert watch.snapshot() == {"tick_budget_ms": 100.0, "tick_overruns": 1, "tick_max_ms": pytest.approx(250.0),
                                "tick_running_ms": 0.0}
    assert np.isclose(watch.longest, 0.25)


def test_a_tick_over_budget_is_reported_on_diagnostics_while_it_runs_and_after(context, monkeypatch):
    node = make_node(context)
    sent = []
    monkeypatch.setattr(node.diagnostics_pub, "publish", lambda raw: sent.append(diagnostics_of(raw)))
    now = [500.0]
    monkeypatch.setattr("fusion_poly_ros.node_guard.time.monotonic", lambda: now[0])

    def ticks_status():
        status = next(s for s in sent[-1].status if s.name.endswith(": ticks"))
        return status.level, status.message, {kv.key: kv.value for kv in status.values}

    node.publish_diagnostics()
    level, _, values = ticks_status()
    assert level == b"\x00" and values["tick_overruns"] == "0" and values["tick_budget_ms"] == "100.000"
    with node._busy:                                  # a callback holds the node: a long tick is running
        node.watch.start()
        now[0] += 0.5
        node.publish_diagnostics()                    # does not wait for it
        level, message, values = ticks_status()
        assert level == b"\x01" and "running for 500 ms" in message and values["tick_running_ms"] == "500.000"
        node.watch.stop()
    node.publish_diagnostics()
    level, message, values = ticks_status()
    assert level == b"\x01" and values["tick_overruns"] == "1" and values["tick_max_ms"] == "500.000"
    node.publish_diagnostics()                        # reported once: back to OK
    assert ticks_status()[0] == b"\x00"
    node.destroy_node()


def test_the_diagnostics_thread_publishes_while_a_callback_holds_the_node(context, monkeypatch):
    # fusion_poly_node spins a single-threaded executor: /diagnostics come from a thread of their own
    node = FusionPolyNode(diagnostics_thread=True, context=context, parameter_overrides=[
        Parameter("cameras", value=["CAM_FRONT"]), Parameter("diagnostics_period", value=0.05)])
    assert len(list(node.timers)) == 1                      # the poll timer only: no diagnostics timer
    sent: queue.Queue = queue.Queue()
    monkeypatch.setattr(node.diagnostics_pub, "publish", lambda raw: sent.put(diagnostics_of(raw)))
    sent.get(timeout=20.0)                            # a first report with the node free: the counters

    def running_ms(msg) -> float:
        ticks = next(s for s in msg.status if s.name.endswith(": ticks"))
        return float({kv.key: kv.value for kv in ticks.values}["tick_running_ms"])

    with node._busy:                                  # a callback holds the node: a long tick is running
        node.watch.start()
        reports = [sent.get(timeout=20.0)]
        while running_ms(reports[-1]) == 0.0 and len(reports) < 100:     # those begun before the tick
            reports.append(sent.get(timeout=20.0))
        node.watch.stop()
    assert running_ms(reports[-1]) > 0.0
    node.destroy_node()
    assert not node._diagnostics_thread._thread.is_alive()


def test_without_the_thread_diagnostics_come_from_a_timer(context):
    node = make_node(context)
    assert len(list(node.timers)) == 2 and node._diagnostics_thread is None
    node.destroy_node()


def test_reset_warnings_are_throttled_and_ids_keep_counting(context, monkeypatch):
    node = make_node(context)
    lines = []

    class Recorder:
        def warning(self, text):
            lines.append(text)

        error = info = warning

    monkeypatch.setattr(node, "get_logger", lambda: Recorder())
    lidar = callback(node, "/lidar/detections")
    ids = []
    for stamp in (100.0, 102.0, 100.5, 102.5, 100.6, 102.6, 100.7):   # every jump back of > 1 s: a reset
        lidar(car_table(stamp))
        node.flush()
        ids.append(int(node.last_tracks.id[0]) if len(node.last_tracks) else None)
    resets = [line for line in lines if "jumped back in time" in line]
    assert node.pipeline.events["tracker_resets"] == 3 and len(resets) == 1
    assert ids == [0, 0, 1, 1, 2, 2, 3]                     # one track per timeline, a fresh id after each reset
    node.destroy_node()


def test_startup_objects_are_frozen_out_of_the_collector():
    """After start, a full collection only scans objects made later (the start's ~125k are frozen)."""
    import gc
    from fusion_poly_ros.node import freeze_startup_objects
    before = len(gc.get_objects())
    try:
        freeze_startup_objects()
        assert gc.get_freeze_count() >= before // 2
        kept = [object() for _ in range(10)] + [[i] for i in range(10)]
        assert len(gc.get_objects()) < before // 10
        assert any(o is kept[-1] for o in gc.get_objects())      # new objects are still collected normally
    finally:
        gc.unfreeze()
