"""Just enough of the ROS 1 bag format (v2.0) to read the stream transforms a RealSense recording holds.

librealsense records each stream's pose as a ``geometry_msgs/Transform`` on the topic
``/device_0/sensor_N/<Stream>_0/tf/0``: the map from the device's reference frame into that stream's
frame (translation in metres, rotation as a quaternion x, y, z, w). Open3D's ``RSBagReader``, which reads
the frames, does not expose them; with them :func:`depth_to_color` gives the transform that puts a bag's
points in the depth camera's frame (SPEC §3), as a frame folder's ``depth_to_color`` does.

The file is read through its index (the connection and chunk-info records at ``index_pos``): only the
chunks that hold a transform are read and decompressed, so a recording of gigabytes costs a few reads.
Chunks are ``none``, ``bz2`` or ``lz4`` (ROS's ``roslz4`` writes LZ4 frames) compressed.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from .camera import Extrinsics
from .errors import InputError

MAGIC = b"#ROSBAG V2.0\n"
OP_MESSAGE, OP_BAG_HEADER, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 0x02, 0x03, 0x05, 0x06, 0x07
TF_SUFFIX = "/tf/0"


def _fields(header: bytes) -> dict[str, bytes]:
    """A record header's ``name=value`` fields, each preceded by its length."""
    out, i = {}, 0
    while i + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, i)
        name, _, value = header[i + 4: i + 4 + n].partition(b"=")
        out[name.decode("ascii", "replace")] = value
        i += 4 + n
    return out


def _records(data: bytes, start: int = 0):
    """``(fields, payload)`` of each record in ``data`` from ``start`` (a chunk's inside, or the index)."""
    i = start
    while i + 8 <= len(data):
        (header_len,) = struct.unpack_from("<I", data, i)
        header = data[i + 4: i + 4 + header_len]
        i += 4 + header_len
        (data_len,) = struct.unpack_from("<I", data, i)
        yield _fields(header), data[i + 4: i + 4 + data_len]
        i += 4 + data_len


def _op(fields: dict[str, bytes]) -> int:
    return fields.get("op", b"\x00")[0]


def _u32(value: bytes) -> int:
    return struct.unpack("<I", value[:4])[0]


def _decompress(fields: dict[str, bytes], payload: bytes, path: Path) -> bytes:
    kind = fields.get("compression", b"none").decode("ascii", "replace")
    if kind == "none":
        return payload
    if kind == "bz2":
        import bz2

        return bz2.decompress(payload)
    if kind == "lz4":
        from .errors import require

        return require("lz4.frame", "3d", "reading RealSense .bag files").decompress(payload)
    raise InputError(f"bag chunk compressed as {kind!r}, which this reader does not know", path)


def stream_transforms(path: str | Path) -> dict[str, Extrinsics]:
    """Each recorded stream's transform from the device's reference frame, by its topic's stream part
    (``"/device_0/sensor_1/Color_0"``). Empty when the bag records none."""
    path = Path(path)
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise InputError("not a ROS bag of version 2.0 (the format RealSense recordings use)", path)
        bag_header = next(_records(f.read(8192)), None)
        if bag_header is None or _op(bag_header[0]) != OP_BAG_HEADER:
            raise InputError("ROS bag without its header record", path)
        (index_pos,) = struct.unpack("<Q", bag_header[0]["index_pos"][:8])
        f.seek(index_pos)
        index = f.read()
        topics, chunks = {}, []
        for fields, payload in _records(index):
            if _op(fields) == OP_CONNECTION:
                topics[_u32(fields["conn"])] = fields["topic"].decode("utf-8", "replace")
            elif _op(fields) == OP_CHUNK_INFO:
                conns = {struct.unpack_from("<I", payload, 8 * k)[0] for k in range(_u32(fields["count"]))}
                chunks.append((struct.unpack("<Q", fields["chunk_pos"][:8])[0], conns))
        tf = {conn: topic[: -len(TF_SUFFIX)] for conn, topic in topics.items() if topic.endswith(TF_SUFFIX)}
        out = {}
        for pos, conns in chunks:
            if not conns & tf.keys():
                continue
            f.seek(pos)
            (header_len,) = struct.unpack("<I", f.read(4))
            fields = _fields(f.read(header_len))
            (data_len,) = struct.unpack("<I", f.read(4))
            inside = _decompress(fields, f.read(data_len), path)
            for msg_fields, msg in _records(inside):
                if _op(msg_fields) == OP_MESSAGE and _u32(msg_fields["conn"]) in tf and len(msg) >= 56:
                    out.setdefault(tf[_u32(msg_fields["conn"])], _transform(msg, path))
    return out


def _transform(msg: bytes, path: Path) -> Extrinsics:
    """A serialised ``geometry_msgs/Transform``: translation x, y, z (m), rotation x, y, z, w."""
    tx, ty, tz, qx, qy, qz, qw = struct.unpack_from("<7d", msg)
    q = np.array([qw, qx, qy, qz])
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-6:
        raise InputError("bag holds a stream transform whose rotation is not a quaternion", path)
    w, x, y, z = q / norm
    rotation = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return Extrinsics(rotation, 1000.0 * np.array([tx, ty, tz]))


def depth_to_color(path: str | Path) -> Extrinsics | None:
    """The depth camera's frame to the colour camera's, from a RealSense bag's stream transforms; ``None``
    when the bag lacks either stream's."""
    transforms = stream_transforms(path)
    depth = next((e for s, e in sorted(transforms.items()) if s.rsplit("/", 1)[-1].startswith("Depth")), None)
    color = next((e for s, e in sorted(transforms.items()) if s.rsplit("/", 1)[-1].startswith("Color")), None)
    if depth is None or color is None:
        return None
    return Extrinsics(color.rotation @ depth.rotation.T,
                      color.translation_mm - color.rotation @ depth.rotation.T @ depth.translation_mm)
