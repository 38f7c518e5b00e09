"""Fuzzing the table decoders: only DecodeError may escape, and rows are never lost silently."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

import msg_adapters as ma
from msg_adapters import pointcloud as pc
from msg_adapters.detections import DET2D_COLUMNS, DET3D_COLUMNS
from msg_adapters.tracks import TRACK_COLUMNS

TYPES = ma.get_msg_types("rosbags")
DECODERS = {"3d": (ma.decode_detections3d, DET3D_COLUMNS), "2d": (ma.decode_detections2d, DET2D_COLUMNS),
            "tracks": (ma.decode_tracks, TRACK_COLUMNS)}
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def cloud(fields, height, width, point_step, row_step, data, big=False):
    return TYPES.new("sensor_msgs/msg/PointCloud2", header=ma.make_header(TYPES, 1.0, "map"), height=height,
                     width=width, fields=fields, is_bigendian=big, point_step=point_step, row_step=row_step,
                     data=np.frombuffer(bytes(data), np.uint8), is_dense=True)


def point_field(name, offset, datatype, count):
    return TYPES.new("sensor_msgs/msg/PointField", name=name, offset=offset, datatype=datatype, count=count)


def valid_structure(columns, width, height, pad):
    fields, step = pc.layout(columns)
    row_step = step * width + pad
    return [point_field(n, o, d, 1) for n, o, d in fields], step, row_step, row_step * height


@st.composite
def arbitrary_clouds(draw):
    """Anything goes: random field lists, datatypes, offsets, counts, sizes and data lengths."""
    kind = draw(st.sampled_from(sorted(DECODERS)))
    names = [c.name for c in DECODERS[kind][1]] + ["junk"]
    fields = draw(st.lists(st.builds(point_field, st.sampled_from(names), st.integers(0, 80),
                                     st.integers(0, 10), st.integers(0, 3)), max_size=22))
    height, width = draw(st.integers(0, 4)), draw(st.integers(0, 6))
    step, row_step = draw(st.integers(0, 90)), draw(st.integers(0, 400))
    if draw(st.booleans()):
        row_step = step * width
    length = draw(st.sampled_from([row_step * height, max(row_step * height - 1, 0), row_step * height + 3]))
    data = draw(st.binary(min_size=length, max_size=length))
    return kind, cloud(fields, height, width, step, row_step, data, draw(st.booleans()))


@st.composite
def structurally_valid_clouds(draw):
    """Correct fields and sizes, arbitrary payload bytes (NaN/inf/huge/negative values, any class id)."""
    kind = draw(st.sampled_from(sorted(DECODERS)))
    width, height = draw(st.integers(0, 8)), draw(st.integers(0, 3))
    pad, big = draw(st.sampled_from([0, 0, 4])), draw(st.booleans())
    fields, step, row_step, length = valid_structure(DECODERS[kind][1], width, height, pad)
    extra = draw(st.booleans())
    if extra:       # an unrelated field with a bogus datatype must be ignored
        fields.append(point_field("intensity", 0, 99, 1))
    data = draw(st.binary(min_size=length, max_size=length))
    return kind, cloud(fields, height, width, step, row_step, data, big), width * height


@SETTINGS
@given(arbitrary_clouds())
def test_arbitrary_tables_raise_only_decode_error(case):
    kind, msg = case
    decode = DECODERS[kind][0]
    try:
        out = decode(msg)
    except ma.DecodeError:
        return
    rows = msg.width * msg.height
    kept = len(out.tracks) if kind == "tracks" else len(out.dets)
    assert kept + sum(out.dropped.values()) == rows


@SETTINGS
@given(structurally_valid_clouds())
def test_valid_tables_decode_and_account_for_every_row(case):
    kind, msg, rows = case
    out = DECODERS[kind][0](msg)
    if kind == "tracks":
        assert len(out.tracks) + sum(out.dropped.values()) == rows
        assert np.isfinite(out.tracks.boxes).all() and (out.tracks.label >= 0).all()
        return
    d = out.dets
    assert len(d) + sum(out.dropped.values()) == rows == out.rows
    assert all(v > 0 for v in out.dropped.values())
    assert np.isfinite(d.boxes).all() and np.isfinite(d.score).all()
    assert ((d.score >= 0) & (d.score <= 1)).all() and ((d.label >= 0) & (d.label < 7)).all()
    if kind == "3d":
        assert (d.boxes[:, 3:6] > 0).all() and np.isfinite(d.velocity).all()
    else:
        assert ((d.boxes[:, 2] > d.boxes[:, 0]) & (d.boxes[:, 3] > d.boxes[:, 1])).all()


@SETTINGS
@given(st.binary(max_size=200))
def test_random_cdr_bytes_never_reach_decoders_as_other_errors(blob):
    """Random bytes that happen to deserialise as a PointCloud2 decode or raise DecodeError only."""
    try:
        msg = TYPES.deserialize(blob, "sensor_msgs/msg/PointCloud2")
    except Exception:   # the CDR layer may reject garbage in its own way; that is not our decoder
        return
    for decode, _ in DECODERS.values():
        try:
            decode(msg)
        except ma.DecodeError:
            pass


# ------------------------------------------------------------------ the same messages as CDR bytes (the node's raw takes)
def decode_outcome(decode, msg):
    """What a decoder makes of a message: its fields, or the DecodeError's text."""
    try:
        out = decode(msg)
    except ma.DecodeError as exc:
        return "DecodeError", str(exc)
    body = out.tracks if hasattr(out, "tracks") else out.dets
    arrays = {k: (v.dtype.str, v.tobytes()) for k, v in vars(body).items() if isinstance(v, np.ndarray)}
    return out.stamp, out.frame_id, out.dropped, arrays


def serialised(msg, little_endian):
    return bytes(TYPES.store.serialize_cdr(msg, msg.__msgtype__, little_endian=little_endian))


@SETTINGS
@given(st.one_of(arbitrary_clouds(), structurally_valid_clouds().map(lambda case: case[:2])), st.booleans())
def test_cdr_bytes_decode_as_the_message(case, little_endian):
    """Every table, valid or not, decodes from its CDR bytes (either byte order) as from the message: the same
    arrays, drops and header, or the same DecodeError."""
    kind, msg = case
    decode = DECODERS[kind][0]
    assert decode_outcome(decode, serialised(msg, little_endian)) == decode_outcome(decode, msg)


@SETTINGS
@given(structurally_valid_clouds(), st.data())
def test_damaged_cdr_bytes_raise_only_decode_error(case, data):
    """Truncated, extended or bit-flipped CDR bytes of a table decode or raise DecodeError, nothing else; a
    truncated message never decodes."""
    kind, msg, _ = case
    blob = bytearray(serialised(msg, data.draw(st.booleans())))
    cut = data.draw(st.integers(0, len(blob) - 1))
    try:
        DECODERS[kind][0](bytes(blob[:cut]))
        raise AssertionError(f"{cut} of {len(blob)} bytes decoded")
    except ma.DecodeError:
        pass
    for _ in range(data.draw(st.integers(1, 4))):
        blob[data.draw(st.integers(0, len(blob) - 1))] ^= 1 << data.draw(st.integers(0, 7))
    try:
        DECODERS[kind][0](bytes(blob) + data.draw(st.binary(max_size=3)))
    except ma.DecodeError:
        pass


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes_decode_or_raise_decode_error(blob):
    for decode, _ in DECODERS.values():
        try:
            decode(blob)
        except ma.DecodeError:
            pass
    try:
        ma.decode_odometry(blob)
    except ma.DecodeError:
        pass
