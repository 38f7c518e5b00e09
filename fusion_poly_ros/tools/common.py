"""Shared plumbing for the DDS tools: an rclpy session with clean shutdown, topic names and discovery."""
from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Callable

from fusion_poly_ros.errors import UserError


@contextmanager
def ros_session(node_name: str) -> Iterator[Any]:
    """An rclpy node in a context of its own, destroyed and shut down on exit (also on Ctrl-C)."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node(node_name, context=context, start_parameter_services=False)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def absolute_topic(name: str) -> str:
    """"/"-prefixed topic name (tools run in the root namespace); UserError for "~/" names."""
    name = name.strip()
    if not name or name.startswith("~"):
        raise UserError(f"topic {name!r}: give the full name, e.g. /fusion_poly/tracks for the node's ~/tracks")
    return name if name.startswith("/") else "/" + name


def discover(node: Any, wait: float, settle: float = 0.0, poll: float = 0.05,
             clock: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], None] = time.sleep) -> dict[str, list[str]]:
    """Topic name -> types seen by `node`: once the list (names and types) has changed at least once (other
    participants found; the first list holds only this node's own topics) and then not for `settle` seconds, at
    the latest after `wait` seconds of discovery (settle 0: always `wait`)."""
    start = clock()
    topics, changed = dict(node.get_topic_names_and_types()), None
    while True:
        now = clock()
        if now - start >= wait or (settle > 0 and changed is not None and now - changed >= settle):
            return topics
        sleep(poll)
        seen = dict(node.get_topic_names_and_types())
        if seen != topics:
            topics, changed = seen, clock()


def wait_for_type(node: Any, topic: str, timeout: float) -> str | None:
    """The type of `topic` once discovered (None after `timeout`); UserError if it has several types."""
    deadline = time.monotonic() + timeout
    while True:
        types = dict(node.get_topic_names_and_types()).get(topic)
        if types:
            if len(types) > 1:
                raise UserError(f"topic {topic} has several types: {', '.join(types)}")
            return types[0]
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.05)


def message_class(type_name: str) -> type:
    """rclpy message class of "pkg/msg/Name"; UserError if it is not installed."""
    from msg_adapters.backend import get_msg_types
    try:
        return get_msg_types("rclpy").get(type_name)
    except (ImportError, AttributeError, KeyError) as exc:
        raise UserError(f"message type {type_name} is not available in this ROS install ({exc})") from exc
