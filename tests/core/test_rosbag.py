"""The stream transforms of a RealSense bag (``yolobanana.rosbag``): against pyrealsense2 on the real
recording, and on bags written here with known transforms."""

import bz2
import struct

import numpy as np
import pytest

from yolobanana.camera import Extrinsics
from yolobanana.errors import InputError
from yolobanana.rosbag import depth_to_color, stream_transforms

BAG = "librealsense-d435/single_depth_color_640x480.bag"


def test_real_bag_transform_is_librealsenses_depth_to_colour_extrinsics(real_data):
    rs = pytest.importorskip("pyrealsense2")
    pipe, config = rs.pipeline(), rs.config()
    config.enable_device_from_file(str(real_data / BAG), repeat_playback=False)
    profile = pipe.start(config)
    try:
        streams = {s.stream_type(): s for s in profile.get_streams()}
        truth = streams[rs.stream.depth].get_extrinsics_to(streams[rs.stream.color])
    finally:
        pipe.stop()
    ours = depth_to_color(real_data / BAG)
    np.testing.assert_allclose(ours.rotation, np.reshape(truth.rotation, (3, 3)).T, atol=1e-7)  # rs: column-major
    np.testing.assert_allclose(ours.translation_mm, 1000.0 * np.array(truth.translation), atol=1e-4)
    assert 14.0 < np.linalg.norm(ours.translation_mm) < 15.0  # the D435's colour camera beside the left imager


def _open3d_depth(path):
    """The bag's first aligned depth as Open3D gives it: the depth camera's z at each colour pixel (mm)."""
    import open3d as o3d

    reader = o3d.t.io.RSBagReader()
    assert reader.open(str(path))
    try:
        depth = np.asarray(reader.next_frame().depth).astype(np.float64)
        return (depth[..., 0] if depth.ndim == 3 else depth) * 1000.0 / reader.metadata.depth_scale  # units/m
    finally:
        reader.close()


def test_real_bag_frames_give_points_in_the_depth_cameras_frame_with_the_colour_cameras_z(real_data):
    """Open3D's depth is the depth camera's z at each colour pixel; the frame's depth is converted to the
    colour camera's z, so that its points, moved to the depth camera, have the z Open3D gave."""
    pytest.importorskip("open3d")
    from yolobanana.frames import load_frames

    (frame,) = load_frames(real_data / BAG)
    assert frame.camera_frame == "depth_camera" and frame.depth_to_color == depth_to_color(real_data / BAG)
    z_depth_camera = _open3d_depth(real_data / BAG)
    v, u = np.nonzero(frame.depth)
    xyz = frame.intrinsics.deproject(np.stack([u, v], axis=1).astype(np.float64), frame.depth_mm[v, u])
    off = frame.to_depth_camera(xyz)[:, 2] - z_depth_camera[v, u]
    assert len(off) > 250_000 and np.abs(off).max() < 0.6  # the 1 mm quantisation of the stored z_cc
    assert np.abs(frame.depth_mm[v, u] - z_depth_camera[v, u]).max() > 5  # the conversion did something


def test_a_bag_read_without_lz4_keeps_the_colour_cameras_frame_and_warns(real_data, monkeypatch):
    pytest.importorskip("open3d")
    import yolobanana.errors
    from yolobanana.errors import MissingExtraError
    from yolobanana.frames import load_frames

    def missing(module, extra, what=""):
        if module.startswith("lz4"):
            raise MissingExtraError("lz4", extra, what)
        return __import__(module)

    monkeypatch.setattr(yolobanana.errors, "require", missing)
    with pytest.warns(UserWarning, match="lz4 is needed .* its points stay in the colour camera's frame"):
        (frame,) = load_frames(real_data / BAG)
    assert frame.camera_frame == "color_camera"
    np.testing.assert_allclose(frame.depth_mm, _open3d_depth(real_data / BAG), atol=1e-3)


def _record(fields: dict, payload: bytes) -> bytes:
    header = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items())
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(payload)) + payload


def _bag(transforms: dict[str, tuple], compression: str = "none", other_topic: bool = True) -> bytes:
    """A ROS bag v2.0 as librealsense lays it out: one chunk of connections and messages, then the index
    (connection records and chunk infos) that ``index_pos`` points to."""
    topics = [f"{stream}/tf/0" for stream in transforms] + (["/device_0/sensor_0/Depth_0/image/data"] * other_topic)
    conns = [_record({"op": b"\x07", "conn": struct.pack("<I", i), "topic": t.encode()}, b"") for i, t in
             enumerate(topics)]
    msgs = [_record({"op": b"\x02", "conn": struct.pack("<I", i), "time": struct.pack("<Q", 0)},
                    struct.pack("<7d", *transforms[stream])) for i, stream in enumerate(transforms)]
    if other_topic:
        msgs.append(_record({"op": b"\x02", "conn": struct.pack("<I", len(transforms)),
                             "time": struct.pack("<Q", 0)}, b"\x00" * 40))
    inside = b"".join(conns + msgs)
    packed = bz2.compress(inside) if compression == "bz2" else inside
    header_len = len(_record({"op": b"\x03", "index_pos": b"\x00" * 8, "conn_count": b"\x00" * 4,
                              "chunk_count": b"\x00" * 4}, b" " * 64))
    chunk_pos = 13 + header_len
    chunk = _record({"op": b"\x05", "compression": compression.encode(), "size": struct.pack("<I", len(inside))},
                    packed)
    info = _record({"op": b"\x06", "ver": struct.pack("<I", 1), "chunk_pos": struct.pack("<Q", chunk_pos),
                    "start_time": b"\x00" * 8, "end_time": b"\x00" * 8, "count": struct.pack("<I", len(topics))},
                   b"".join(struct.pack("<II", i, 1) for i in range(len(topics))))
    index_pos = chunk_pos + len(chunk)
    head = _record({"op": b"\x03", "index_pos": struct.pack("<Q", index_pos), "conn_count": struct.pack(
        "<I", len(topics)), "chunk_count": struct.pack("<I", 1)}, b" " * 64)
    return b"#ROSBAG V2.0\n" + head + chunk + b"".join(conns) + info


def _quaternion(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    half = np.radians(degrees) / 2
    return (*(np.sin(half) * axis), np.cos(half))


def _rotation(axis, degrees) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.radians(degrees) * np.asarray(axis, float) / np.linalg.norm(axis))[0]


@pytest.mark.parametrize("compression", ["none", "bz2"])
def test_transforms_compose_to_depth_to_colour_when_neither_stream_is_the_reference(tmp_path, compression):
    """Each stream's transform maps the reference frame into the stream's; depth-to-colour is the colour
    one after the inverse of the depth one."""
    depth = Extrinsics(_rotation([0, 1, 0], 10), [5.0, -2.0, 1.0])
    color = Extrinsics(_rotation([1, 0.2, 0], -4), [20.0, 1.0, -3.0])
    transforms = {"/device_0/sensor_0/Depth_0": (0.005, -0.002, 0.001, *_quaternion([0, 1, 0], 10)),
                  "/device_0/sensor_1/Color_0": (0.020, 0.001, -0.003, *_quaternion([1, 0.2, 0], -4))}
    path = tmp_path / "rec.bag"
    path.write_bytes(_bag(transforms, compression))
    found = stream_transforms(path)
    assert sorted(found) == sorted(transforms)
    np.testing.assert_allclose(found["/device_0/sensor_0/Depth_0"].rotation, depth.rotation, atol=1e-12)
    rng = np.random.default_rng(0)
    p_ref = rng.uniform(-1000, 1000, (20, 3))
    p_depth, p_color = depth.apply(p_ref), color.apply(p_ref)
    np.testing.assert_allclose(depth_to_color(path).apply(p_depth), p_color, atol=1e-9)


def test_a_bag_without_both_transforms_gives_none_and_a_non_bag_is_refused(tmp_path):
    only_depth = tmp_path / "d.bag"
    only_depth.write_bytes(_bag({"/device_0/sensor_0/Depth_0": (0, 0, 0, 0, 0, 0, 1)}))
    assert depth_to_color(only_depth) is None
    none = tmp_path / "n.bag"
    none.write_bytes(_bag({}))
    assert stream_transforms(none) == {} and depth_to_color(none) is None
    other = tmp_path / "x.bag"
    other.write_bytes(b"#ROSBAG V1.2\n" + b"\x00" * 64)
    with pytest.raises(InputError, match="not a ROS bag of version 2.0"):
        stream_transforms(other)
    odd = tmp_path / "z.bag"
    odd.write_bytes(_bag({"/device_0/sensor_1/Color_0": (0, 0, 0, 0, 0, 0, 1)}).replace(b"compression=none",
                                                                                      b"compression=zst0"))
    with pytest.raises(InputError, match="bag chunk compressed as 'zst0', which this reader does not know"):
        stream_transforms(odd)
