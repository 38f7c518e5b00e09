"""`fusion-poly topics`: the equivalent of `ros2 topic list -t`."""
from __future__ import annotations

from .common import discover, ros_session


def list_topics(wait: float = 1.0, show_types: bool = True) -> list[str]:
    """Lines "name [type]" (sorted by name) of every topic discovered within `wait` seconds."""
    with ros_session("fusion_poly_topics") as node:
        topics = discover(node, wait)
    if not show_types:
        return sorted(topics)
    return [f"{name} [{', '.join(types)}]" for name, types in sorted(topics.items())]
