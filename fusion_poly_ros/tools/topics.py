"""`fusion-poly topics`: the equivalent of `ros2 topic list -t`."""
from __future__ import annotations

from .common import discover, ros_session


def list_topics(wait: float = 5.0, settle: float = 1.0, show_types: bool = True) -> list[str]:
    """Lines "name [type]" (sorted by name) of every topic discovered once the list has not changed for
    `settle` seconds (at the latest after `wait` seconds)."""
    with ros_session("fusion_poly_topics") as node:
        topics = discover(node, wait, settle)
    if not show_types:
        return sorted(topics)
    return [f"{name} [{', '.join(types)}]" for name, types in sorted(topics.items())]
