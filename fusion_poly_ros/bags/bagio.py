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
    """Decoded messages of a bag in log-time order (ties: storage order); only `topics` if given.

    Uncompressed MCAP (a rosbag2 directory or a single file) is read with the mcap reader directly; other
    bags (sqlite3, compressed) with rosbags, whose Reader parses every topic's QoS YAML when it opens a bag
    (10 times slower on a converted nuScenes scene).
    """
    types = rosbags_types()
    wanted = None if topics is None else set(topics)
    try:
        files = _mcap_files(Path(path))
        raw = _read_mcap(files, wanted) if files is not None else _read_rosbags(Path(path), wanted)
        for topic, msgtype, stamp, data in raw:
            yield ReadMessage(topic, msgtype, stamp, types.deserialize(data, msgtype))
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags and mcap raise many unrelated types for broken files
        raise UserError(f"{path}: cannot read bag ({type(exc).__name__}: {exc}); truncated, or not a rosbag2/MCAP "
                        "bag?") from exc


def _mcap_files(path: Path) -> list[Path] | None:
    """The MCAP files of an uncompressed MCAP bag in storage order, or None for any other bag."""
    if path.is_file():
        return [path] if path.suffix == ".mcap" else None
    import yaml
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    info = yaml.load((path / METADATA).read_text(encoding="utf-8"), Loader=loader)["rosbag2_bagfile_information"]
    if info.get("storage_identifier") != "mcap" or info.get("compression_mode") or info.get("compression_format"):
        return None
    return [path / rel for rel in info["relative_file_paths"]]


def _read_mcap(files: Sequence[Path], wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, type, log time, CDR bytes) of MCAP files, merged in log-time order (ties: file order)."""
    import heapq
    return heapq.merge(*(_read_mcap_file(f, wanted) for f in files), key=lambda m: m[2])


def _read_mcap_file(file: Path, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
    """One file's messages in log-time order, ties in file order (chunk offset, then position in the chunk)."""
    from mcap.reader import make_reader
    with open(file, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in _log_time_ordered(reader, wanted):
            if schema is None:
                raise ValueError(f"channel {channel.topic} has no schema")
            yield channel.topic, schema.name, message.log_time, message.data


def _log_time_ordered(reader: Any, wanted: set[str] | None) -> Iterable[tuple[Any, Any, Any]]:
    """mcap's log-time order: when the chunk index lists the chunks in file order, the file-order messages
    stably sorted by log time (the same order; mcap's own ordering keeps a heap of every message); otherwise
    mcap's ordered iteration."""
    summary = reader.get_summary()
    offsets = [c.chunk_start_offset for c in summary.chunk_indexes] if summary is not None else []
    if not offsets or any(a >= b for a, b in zip(offsets, offsets[1:])):
        return reader.iter_messages(topics=wanted, log_time_order=True)
    messages = list(reader.iter_messages(topics=wanted, log_time_order=False))
    messages.sort(key=lambda m: m[2].log_time)
    return messages


def _read_rosbags(path: Path, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
    from rosbags.rosbag2 import Reader
    with Reader(path) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, stamp, data in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, stamp, data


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
