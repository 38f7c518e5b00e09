"""Reading and writing bags: rosbag2 MCAP directories (rosbags) and single-file MCAP (mcap), typestore Jazzy."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

from msg_adapters import RosbagsTypes, get_msg_types

from fusion_poly_ros.errors import UserError

from .layout import TopicSpec

METADATA = "metadata.yaml"


@dataclass(frozen=True)
class BagMessage:
    """One message to write: topic, log time (ns) and a rosbags message object."""

    topic: str
    log_time: int
    msg: Any


@dataclass(frozen=True)
class ReadMessage:
    """One message read back: topic, type name, log time (ns), decoded rosbags object."""

    topic: str
    msgtype: str
    log_time: int
    msg: Any


def rosbags_types() -> RosbagsTypes:
    """The shared rosbags backend (typestore ROS2_JAZZY) of msg_adapters."""
    types = get_msg_types("rosbags")
    assert isinstance(types, RosbagsTypes)
    return types


def rosbags_qos(qos: dict) -> Any:
    """rosbags Qos of a msg_adapters.topics QoS dict (KEEP_LAST history, default durations)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, int(qos["depth"]), QosReliability[qos["reliability"].upper()],
               QosDurability[qos["durability"].upper()], zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def _ordered(messages: Iterable[BagMessage], specs: Sequence[TopicSpec]) -> list[BagMessage]:
    rank = {s.name: s.rank for s in specs}
    unknown = sorted({m.topic for m in messages} - set(rank))
    if unknown:
        raise ValueError(f"messages on topics without a spec: {unknown}")
    indexed = list(messages)
    order = sorted(range(len(indexed)), key=lambda i: (indexed[i].log_time, rank[indexed[i].topic], i))
    return [indexed[i] for i in order]


def write_rosbag2(path: str | Path, specs: Sequence[TopicSpec], messages: Iterable[BagMessage]) -> int:
    """Write a rosbag2 directory (format version 9, MCAP storage) in log-time order; returns the count.

    Only topics that carry messages get a connection; each records its QoS as offered_qos_profiles.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    types = rosbags_types()
    ordered = _ordered(messages, specs)
    used = {m.topic for m in ordered}
    path = Path(path)
    if path.exists():
        raise UserError(f"{path}: output bag exists already (remove it first)")
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        conns = {s.name: writer.add_connection(s.name, s.msgtype, typestore=types.store,
                                               offered_qos_profiles=[rosbags_qos(s.qos)])
                 for s in specs if s.name in used}
        for m in ordered:
            writer.write(conns[m.topic], m.log_time, types.serialize(m.msg))
    finally:
        writer.close()
    return len(ordered)


def write_mcap(path: str | Path, specs: Sequence[TopicSpec], messages: Iterable[BagMessage]) -> int:
    """Write one self-contained MCAP file (ros2 profile, ros2msg schemas, CDR), as Foxglove opens it."""
    from mcap.writer import CompressionType, Writer
    types = rosbags_types()
    ordered = _ordered(messages, specs)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="fusion_poly_ros")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for s in specs:
            if s.msgtype not in schemas:
                msgdef, _ = types.store.generate_msgdef(s.msgtype, ros_version=2)
                schemas[s.msgtype] = writer.register_schema(s.msgtype, "ros2msg", msgdef.encode())
            channels[s.name] = writer.register_channel(s.name, "cdr", schemas[s.msgtype])
        for seq, m in enumerate(ordered):
            writer.add_message(channels[m.topic], m.log_time, types.serialize(m.msg), m.log_time, seq)
        writer.finish()
    return len(ordered)


def is_bag(path: Path) -> bool:
    """A rosbag2 directory (with metadata.yaml) or a single .mcap file."""
    return (path.is_dir() and (path / METADATA).is_file()) or (path.is_file() and path.suffix == ".mcap")


def find_bags(paths: Sequence[str | Path]) -> list[Path]:
    """Expand arguments into bags: a bag itself, or a directory whose entries are bags (sorted by name)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if is_bag(p):
            found.append(p)
        elif p.is_dir():
            inner = sorted(q for q in p.iterdir() if is_bag(q))
            if not inner:
                raise UserError(f"{p}: neither a bag nor a directory of bags (no {METADATA} or *.mcap inside)")
            found += inner
        else:
            raise UserError(f"{p}: bag not found")
    names = [b.resolve() for b in found]
    if len(set(names)) != len(names):
        raise UserError("the same bag is given more than once")
    return found


def read_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[ReadMessage]:
    """Decoded messages of a bag in log-time order (ties: storage order); only `topics` if given."""
    from rosbags.rosbag2 import Reader
    types = rosbags_types()
    wanted = None if topics is None else set(topics)
    try:
        with Reader(Path(path)) as reader:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for conn, stamp, raw in reader.messages(connections=conns):
                yield ReadMessage(conn.topic, conn.msgtype, stamp, types.deserialize(raw, conn.msgtype))
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags and mcap raise many unrelated types for broken files
        raise UserError(f"{path}: cannot read bag ({type(exc).__name__}: {exc}); truncated, or not a rosbag2/MCAP "
                        "bag?") from exc


def check_output_path(path: str | Path, option: str) -> Path:
    """`path` as an output file: not a directory, and its parent a directory (created if missing)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{option} {path}: is a directory, expected a file name")
    if path.parent.exists() and not path.parent.is_dir():
        raise UserError(f"{option} {path}: {path.parent} is not a directory")
    return path


def topics_of(messages: Iterable[ReadMessage]) -> dict[str, int]:
    """Message count per topic."""
    counts: dict[str, int] = {}
    for m in messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


def topic_qos(path: str | Path) -> dict[str, list]:
    """Offered QoS profiles per topic as recorded in a rosbag2 directory's metadata."""
    from rosbags.rosbag2 import Reader
    with Reader(Path(path)) as reader:
        return {c.topic: list(c.ext.offered_qos_profiles) for c in reader.connections}
