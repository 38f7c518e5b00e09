"""`fusion-poly echo TOPIC`: print messages like `ros2 topic echo`; PointCloud2 tables as readable rows."""
from __future__ import annotations

import array
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, TextIO

import numpy as np
import yaml

from msg_adapters.classes import ClassMap, get_class_map
from msg_adapters.errors import DecodeError
from msg_adapters.pointcloud import FLOATS, INTEGERS, Column, Table, decode_table

from fusion_poly_ros.errors import UserError

from .common import absolute_topic, message_class, ros_session, wait_for_type

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ARRAY_LIMIT = 128


@dataclass
class EchoOptions:
    """What to print and for how long."""

    once: bool = False
    csv: bool = False
    timeout: float | None = None
    full_length: bool = False
    tables: bool = True
    max_rows: int = 100
    classes: ClassMap | None = None


# ----------------------------------------------------------------------------- message -> plain data
def to_plain(value: Any, full_length: bool = False) -> Any:
    """rclpy message -> nested dicts/lists of Python scalars (arrays cut at 128 items unless full_length)."""
    if hasattr(value, "get_fields_and_field_types"):
        return {name: to_plain(getattr(value, name), full_length) for name in value.get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)) and len(value) == 1:
        return value[0]
    if isinstance(value, (list, tuple, array.array, np.ndarray, bytes, bytearray)):
        items = list(value)
        cut = not full_length and len(items) > ARRAY_LIMIT
        out = [to_plain(v, full_length) for v in (items[:ARRAY_LIMIT] if cut else items)]
        return out + ["..."] if cut else out
    if isinstance(value, np.generic):
        return value.item()
    return value


def flatten(value: Any) -> list[Any]:
    """Leaf values of plain data in field order (for --csv of non-table messages)."""
    if isinstance(value, dict):
        return [leaf for v in value.values() for leaf in flatten(v)]
    if isinstance(value, list):
        return [leaf for v in value for leaf in flatten(v)]
    return [value]


def to_yaml(plain: Any) -> str:
    """YAML text as `ros2 topic echo` prints it (block style, field order kept)."""
    return yaml.safe_dump(plain, default_flow_style=False, sort_keys=False, allow_unicode=True)


# ----------------------------------------------------------------------------- PointCloud2 tables
def cloud_table(msg: Any) -> Table:
    """Every scalar (count 1, known datatype) field of a PointCloud2 as a column; DecodeError if malformed."""
    columns = [Column(str(f.name), int(f.datatype), FLOATS if int(f.datatype) in FLOATS else INTEGERS)
               for f in msg.fields if int(f.count) == 1 and int(f.datatype) in FLOATS + INTEGERS]
    if not columns:
        raise DecodeError("PointCloud2: no scalar fields")
    return decode_table(msg, columns, "PointCloud2")


def table_rows(table: Table, classes: ClassMap) -> tuple[list[str], list[list[str]]]:
    """Column names and formatted cells; a "class" name column follows "class_id" when present."""
    names, cells = [], []
    for name, values in table.columns.items():
        names.append(name)
        cells.append([_cell(v) for v in values.tolist()])
        if name == "class_id":
            names.append("class")
            cells.append([_class_name(int(v), classes) for v in values.tolist()])
    return names, [list(row) for row in zip(*cells)]


def _cell(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _class_name(wire_id: int, classes: ClassMap) -> str:
    return classes.names[wire_id] if 0 <= wire_id < len(classes.names) else "?"


def format_table(names: list[str], rows: list[list[str]], max_rows: int) -> str:
    """Right-aligned fixed-width text table, cut after `max_rows` rows."""
    shown = rows[:max_rows]
    widths = [max([len(n)] + [len(r[i]) for r in shown]) for i, n in enumerate(names)]
    lines = ["  ".join(n.rjust(w) for n, w in zip(names, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in shown]
    if len(rows) > max_rows:
        lines.append(f"... ({len(rows) - max_rows} more rows)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- printers
class Printer:
    """Formats successive messages of one topic to a stream (YAML, rows or CSV)."""

    def __init__(self, type_name: str, options: EchoOptions, out: TextIO = sys.stdout) -> None:
        self.is_cloud = type_name == POINTCLOUD2 and options.tables
        self.options, self.out = options, out
        self.classes = options.classes or get_class_map()
        self._csv_header: list[str] | None = None

    def __call__(self, msg: Any) -> None:
        table = self._table(msg)
        if self.options.csv:
            self._print_csv(msg, table)
        else:
            self._print_yaml(msg, table)
        self.out.flush()

    def _table(self, msg: Any) -> Table | None:
        if not self.is_cloud:
            return None
        try:
            return cloud_table(msg)
        except DecodeError as exc:
            print(f"# not printable as a table: {exc}", file=self.out)
            return None

    def _print_yaml(self, msg: Any, table: Table | None) -> None:
        if table is None:
            self.out.write(to_yaml(to_plain(msg, self.options.full_length)) + "---\n")
            return
        head = {"header": to_plain(msg.header), "rows": table.rows}
        names, rows = table_rows(table, self.classes)
        self.out.write(to_yaml(head) + format_table(names, rows, self.options.max_rows) + "\n---\n")

    def _print_csv(self, msg: Any, table: Table | None) -> None:
        if table is None:
            self.out.write(",".join(str(v) for v in flatten(to_plain(msg, True))) + "\n")
            return
        names, rows = table_rows(table, self.classes)
        header = ["stamp", "frame_id"] + names
        if header != self._csv_header:
            self.out.write(",".join(header) + "\n")
            self._csv_header = header
        prefix = [f"{table.stamp:.9f}", table.frame_id]
        self.out.writelines(",".join(prefix + row) + "\n" for row in rows)


# ----------------------------------------------------------------------------- the command
def echo(topic: str, options: EchoOptions, out: TextIO = sys.stdout) -> int:
    """Print messages of `topic` until Ctrl-C, --once or --timeout; 0 if any message was printed, else 1."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    topic = absolute_topic(topic)
    deadline = None if options.timeout is None else time.monotonic() + options.timeout
    with ros_session("fusion_poly_echo") as node:
        type_name = wait_for_type(node, topic, options.timeout if options.timeout is not None else 5.0)
        if type_name is None:
            raise UserError(f"topic {topic} not found (is a publisher running in this ROS_DOMAIN_ID?)")
        printer = Printer(type_name, options, out)
        count = [0]

        def on_message(msg: Any) -> None:
            if options.once and count[0]:
                return
            printer(msg)
            count[0] += 1

        node.create_subscription(message_class(type_name), topic, on_message, echo_qos())
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        try:
            _spin(executor, lambda: (options.once and count[0] > 0) or _past(deadline))
        except ExternalShutdownException:
            pass
        finally:
            executor.shutdown()
    return 0 if count[0] else 1


def echo_qos() -> Any:
    """Adapts to the publishers (BEST_AVAILABLE): reliable/transient-local publishers are received as such."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_AVAILABLE,
                      durability=DurabilityPolicy.BEST_AVAILABLE)


def _spin(executor: Any, done: Callable[[], bool]) -> None:
    while executor.context.ok() and not done():
        executor.spin_once(timeout_sec=0.1)


def _past(deadline: float | None) -> bool:
    return deadline is not None and time.monotonic() >= deadline
