"""RGB-D frame input (SPEC §4.1): Open3D RGB-D folders, frame folders, sequences and RealSense bags.

:func:`load_frames` turns a path into :class:`Frame` s, each with depth **aligned to the colour
image** (uint16, colour resolution) and the colour camera's intrinsics:

1. **Open3D RGB-D folder**: ``color/*.jpg|png``, ``depth/*.png`` and ``intrinsic.json`` (Open3D's
   ``PinholeCameraIntrinsic`` JSON, column-major ``intrinsic_matrix``; an optional ``depth_scale`` in
   Open3D's convention, *units per metre*, default 1000), depth already aligned. Also the Redwood
   layout ``RGBD/color``, ``RGBD/depth`` with the JSON (e.g. ``camera_primesense.json``) beside
   ``RGBD``, whether the path names the folder holding ``RGBD`` or ``RGBD`` itself. Colour and depth
   images are paired by name (``00000.jpg`` with ``00000.png``); when no name is in both folders (say
   timestamps of two clocks), in sorted order, as Open3D pairs them.
2. **Frame folder**: ``color.png|jpg``, ``depth.png`` and ``calibration.json``
   (``depth_scale`` in *metres per unit*, ``depth_intrinsics``, ``color_intrinsics``,
   ``depth_to_color``); the depth is in the depth camera's pixels and is aligned on load with
   :func:`yolobanana.camera.align_depth_to_color`, unless ``"aligned": true`` (then only
   ``depth_scale`` and ``color_intrinsics`` are needed). A folder of frame folders (or of Open3D
   folders) is a sequence, read in sorted name order.
3. **RealSense ROS1 ``.bag``** through Open3D's ``t.io.RSBagReader`` (needs the ``3d`` extra). Open3D
   aligns with librealsense, so that depth holds the depth camera's z rather than the colour camera's
   ``z_cc`` (up to 13 mm off on the D435 recording), its intrinsics carry no distortion coefficients
   (taken as ``none``), and it does not expose the depth-to-colour extrinsics. They are read from the
   bag's stream transforms (:mod:`yolobanana.rosbag`); with them the depth is converted to ``z_cc``
   (:func:`yolobanana.camera.depth_z_to_color_z`, as a frame folder's alignment gives it) and the
   points come out in the depth camera's frame. A bag that records no transforms, or read without the
   ``lz4`` package its chunks need (a warning says so), keeps Open3D's depth and gives points in the
   colour camera's frame (``Frame.depth_to_color`` is ``None``).

Bad input raises :class:`yolobanana.errors.InputError` naming the file: unreadable or truncated
images, depth that is not 16-bit, size mismatches, calibration with missing keys or non-finite
numbers, an empty folder, a file of unknown kind.
"""

from __future__ import annotations

import json
import math
import os
import struct
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from . import png, rosbag
from .camera import Extrinsics, Intrinsics, align_depth_to_color, depth_z_to_color_z
from .errors import InputError, MissingExtraError, path_argument

COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png",)
CALIBRATION = "calibration.json"


@dataclass
class Frame:
    """One RGB-D frame, depth aligned to colour.

    ``color``: (H, W, 3) uint8 RGB. ``depth``: (H, W) uint16 in ``depth_scale`` metres per unit,
    0 = no depth, on the colour image's pixels. ``intrinsics``: the colour camera's. ``source``:
    where the frame came from (a folder, an image path or ``bag#index``). ``index``: position in its
    sequence. ``depth_to_color``: the depth-to-colour transform, ``None`` when unknown or when the
    depth was recorded in the colour camera's frame; the output frame of SPEC §3 is the depth
    camera's, reached with :meth:`to_depth_camera`.
    """

    color: np.ndarray
    depth: np.ndarray
    depth_scale: float
    intrinsics: Intrinsics
    source: str
    index: int = 0
    depth_to_color: Extrinsics | None = None

    @property
    def depth_mm(self) -> np.ndarray:
        """Depth in millimetres, (H, W) float32, 0 = no depth."""
        return self.depth.astype(np.float32) * np.float32(self.depth_scale * 1000.0)

    @property
    def camera_frame(self) -> str:
        """``"depth_camera"`` when points can be put in the depth camera's frame, else ``"color_camera"``."""
        return "color_camera" if self.depth_to_color is None else "depth_camera"

    def to_depth_camera(self, xyz_mm) -> np.ndarray:
        """Colour-camera points (N, 3) mm -> depth-camera frame (identity when the transform is unknown)."""
        xyz = np.asarray(xyz_mm, dtype=np.float64)
        if self.depth_to_color is None:
            return xyz.copy()
        return self.depth_to_color.inverse().apply(xyz)

    def point_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """Deproject every valid depth pixel: ``xyz`` (N, 3) mm in the colour camera's frame and their
        colours (N, 3) uint8, in row-major pixel order."""
        valid = self.depth > 0
        v, u = np.nonzero(valid)
        xyz = self.intrinsics.deproject(np.stack([u, v], axis=-1).astype(np.float64), self.depth_mm[valid])
        return xyz, self.color[valid]


@dataclass(frozen=True)
class FrameError:
    """A frame that could not be read (yielded by ``load_frames(..., errors="yield")``)."""

    source: str
    index: int
    error: InputError


# ------------------------------------------------------------------------------------------ images


def read_image(path: str | PathLike, what: str) -> np.ndarray:
    """Decode an image file as stored (``cv2.IMREAD_UNCHANGED``: BGR order, original bit depth).

    ``what`` ("colour image", "depth image") goes into error messages. PNG files are checked chunk by
    chunk and JPEG files for their end marker, so truncation is reported here by name. Grey, RGB and
    RGBA PNGs are decoded by :func:`yolobanana.png.decode`, to the same array in about half OpenCV's
    time.
    """
    import cv2

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{what} not found", path) from None
    except OSError as exc:
        raise InputError(f"cannot read {what}: {exc.strerror or exc}", path) from None
    if not data:
        raise InputError(f"{what} is an empty file", path)
    if data.startswith(png.SIGNATURE):
        image = png.decode(png.read_chunks(data, path))
        if image is not None:
            return image
    elif data.startswith(b"\xff\xd8"):
        if b"\xff\xd9" not in data[-64:]:
            raise InputError(f"{what} is a truncated JPEG (no end-of-image marker)", path)
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise InputError(f"{what} is not a readable image", path)
    return image


def read_color(path: str | PathLike) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 RGB (grey is expanded, alpha dropped)."""
    import cv2

    image = read_image(path, "colour image")
    if image.dtype != np.uint8:
        raise InputError(f"colour image is {image.dtype}, expected 8-bit", path)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    if image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    raise InputError(f"colour image has {image.shape[2]} channels, expected 3", path)


def read_depth(path: str | PathLike) -> np.ndarray:
    """Read a depth image as (H, W) uint16; 8-bit, multi-channel or float depth is an error."""
    image = read_image(path, "depth image")
    if image.ndim != 2:
        raise InputError(f"depth image has {image.shape[2]} channels, expected a single 16-bit channel", path)
    if image.dtype != np.uint16:
        bits = f"{image.dtype.itemsize * 8}-bit ({image.dtype})"
        raise InputError(f"depth image is {bits}, expected 16-bit (uint16) depth", path)
    return image


_DECODER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="yolobanana-depth")


def read_color_depth(color_path: str | PathLike, depth_path: str | PathLike) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_color` and :func:`read_depth` of one frame, decoded at the same time.

    The depth PNG is decoded on a worker thread while this thread decodes the colour image (OpenCV
    releases the GIL while it decodes), which takes a frame's load from the sum of the two to about
    the longer one. Errors are those of the two readers, the colour image's first.
    """
    depth = _DECODER.submit(read_depth, depth_path)
    color = read_color(color_path)  # an error here wins; the depth job then just ends unread
    return color, depth.result()


# ------------------------------------------------------------------------------------- calibration


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{what} not found", path) from None
    except UnicodeDecodeError:
        raise InputError(f"{what} is not UTF-8 text", path) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} is malformed JSON ({exc.msg} at line {exc.lineno})", path) from None


def _depth_scale(value, path: Path, per_metre: bool = False) -> float:
    """``depth_scale`` as metres per unit; ``per_metre``: the file uses Open3D's units per metre."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or value <= 0:
        raise InputError(f"'depth_scale' must be a positive finite number, got {value!r}", path)
    return 1.0 / float(value) if per_metre else float(value)


def _intrinsics(d, key: str, path: Path) -> Intrinsics:
    try:
        return Intrinsics.from_dict(d)
    except ValueError as exc:
        raise InputError(f"'{key}': {exc}", path) from None


@dataclass(frozen=True)
class Calibration:
    """A frame folder's ``calibration.json`` (SPEC §4.1). When ``aligned``, ``depth_intrinsics`` is
    ``None`` and ``depth_to_color`` is optional (given, it puts output points in the depth camera's frame)."""

    depth_scale: float
    color_intrinsics: Intrinsics
    depth_intrinsics: Intrinsics | None
    depth_to_color: Extrinsics | None
    aligned: bool

    @classmethod
    def load(cls, path: str | PathLike) -> Calibration:
        path = path_argument(path, "Calibration.load")
        data = _read_json(path, "calibration")
        if not isinstance(data, dict):
            raise InputError("calibration must be a JSON object", path)
        aligned = data.get("aligned", False)
        if not isinstance(aligned, bool):
            raise InputError(f"'aligned' must be true or false, got {aligned!r}", path)
        needed = ["depth_scale", "color_intrinsics"]
        if not aligned:
            needed += ["depth_intrinsics", "depth_to_color"]
        missing = [k for k in needed if k not in data]
        if missing:
            raise InputError(f"calibration is missing key(s) {', '.join(missing)}", path)
        scale = _depth_scale(data["depth_scale"], path)
        color = _intrinsics(data["color_intrinsics"], "color_intrinsics", path)
        extr = None
        if "depth_to_color" in data:  # optional when aligned: then it only moves points to the depth camera
            try:
                extr = Extrinsics.from_dict(data["depth_to_color"])
            except ValueError as exc:
                raise InputError(f"'depth_to_color': {exc}", path) from None
        if aligned:
            return cls(scale, color, None, extr, True)
        depth = _intrinsics(data["depth_intrinsics"], "depth_intrinsics", path)
        return cls(scale, color, depth, extr, False)

    def to_dict(self) -> dict:
        out = {"depth_scale": self.depth_scale, "color_intrinsics": self.color_intrinsics.to_dict()}
        if self.aligned:
            out["aligned"] = True
        else:
            out["depth_intrinsics"] = self.depth_intrinsics.to_dict()
        if self.depth_to_color is not None:
            out["depth_to_color"] = self.depth_to_color.to_dict()
        return out


def _check_size(image: np.ndarray, intr: Intrinsics, what: str, path: Path) -> None:
    h, w = image.shape[:2]
    if (w, h) != (intr.width, intr.height):
        raise InputError(f"{what} is {w}x{h} but the calibration says {intr.width}x{intr.height}", path)


# ---------------------------------------------------------------------------------- readers by kind


def _find_one(folder: Path, stem: str, suffixes) -> Path | None:
    for suffix in suffixes:
        p = folder / f"{stem}{suffix}"
        if p.is_file():
            return p
    return None


def is_frame_folder(folder: Path) -> bool:
    return (
        (folder / CALIBRATION).is_file()
        and _find_one(folder, "color", COLOR_SUFFIXES) is not None
        and (folder / "depth.png").is_file()
    )


def read_frame_folder(folder: str | PathLike, index: int = 0) -> Frame:
    """Read one frame folder (``color.png|jpg``, ``depth.png``, ``calibration.json``), aligning depth."""
    folder = Path(folder)
    calib_path = folder / CALIBRATION
    color_path = _find_one(folder, "color", COLOR_SUFFIXES)
    depth_path = folder / "depth.png"
    if color_path is None:
        raise InputError("frame folder has no color.png or color.jpg", folder)
    calib = Calibration.load(calib_path)
    color, depth = read_color_depth(color_path, depth_path)
    _check_size(color, calib.color_intrinsics, "colour image", color_path)
    if calib.aligned:
        _check_size(depth, calib.color_intrinsics, "aligned depth image", depth_path)
        aligned = depth
    else:
        _check_size(depth, calib.depth_intrinsics, "depth image", depth_path)
        try:
            aligned = align_depth_to_color(
                depth, calib.depth_intrinsics, calib.color_intrinsics, calib.depth_to_color, calib.depth_scale
            )
        except ValueError as exc:
            raise InputError(f"cannot align depth: {exc}", depth_path) from None
    return Frame(color, aligned, calib.depth_scale, calib.color_intrinsics, str(folder), index,
                 calib.depth_to_color)


def _open3d_layout(folder: Path) -> tuple[Path, Path] | None:
    """``(image_root, json)`` of an Open3D RGB-D folder, or None when ``folder`` is not one."""
    for root in (folder, folder / "RGBD"):
        if (root / "color").is_dir() and (root / "depth").is_dir():
            # the camera JSON sits in the folder, or beside its color/ and depth/ one level up (as in
            # Open3D's test data: camera_primesense.json next to RGBD/)
            for place in (root, folder) if root != folder else (folder, folder.parent):
                if (place / "intrinsic.json").is_file():
                    return root, place / "intrinsic.json"
                for candidate in sorted(place.glob("*.json")):
                    try:
                        data = json.loads(candidate.read_text())
                    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                        continue
                    if isinstance(data, dict) and "intrinsic_matrix" in data:
                        return root, candidate
            raise InputError("Open3D RGB-D folder has no intrinsic.json (or other JSON with "
                             "'intrinsic_matrix') beside color/ and depth/ or one folder up", folder)
    return None


def _images(folder: Path, suffixes) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


def _open3d_loaders(folder: Path, root: Path, json_path: Path, start: int) -> list[tuple[str, Callable]]:
    data = _read_json(json_path, "intrinsics")
    if not isinstance(data, dict):
        raise InputError("intrinsics must be a JSON object", json_path)
    intr = _intrinsics(data, "intrinsics", json_path)
    scale = _depth_scale(data.get("depth_scale", 1000.0), json_path, per_metre=True)
    colors, depths = _images(root / "color", COLOR_SUFFIXES), _images(root / "depth", DEPTH_SUFFIXES)
    if not colors and not depths:
        raise InputError("Open3D RGB-D folder has no images in color/ and depth/", folder)
    color_names, depth_names = [p.stem for p in colors], [p.stem for p in depths]
    if color_names != depth_names and set(color_names) & set(depth_names):
        # named alike (00000.jpg / 00000.png): pair by name, not by place in the sorted lists
        alone = sorted(set(color_names) ^ set(depth_names))
        listed = ", ".join(alone[:5]) + (", ..." if len(alone) > 5 else "")
        raise InputError(f"colour and depth images pair by name, and {len(alone)} have no partner of the same "
                         f"name in the other folder: {listed}", folder)
    if len(colors) != len(depths):
        raise InputError(f"{len(colors)} colour images but {len(depths)} depth images", folder)

    def loader(color_path: Path, depth_path: Path, index: int) -> Callable[[], Frame]:
        def load() -> Frame:
            color, depth = read_color_depth(color_path, depth_path)
            if color.shape[:2] != depth.shape:
                raise InputError(
                    f"depth is {depth.shape[1]}x{depth.shape[0]} but its colour image {color_path.name} is "
                    f"{color.shape[1]}x{color.shape[0]}", depth_path)
            _check_size(color, intr, "colour image", color_path)
            return Frame(color, depth, scale, intr, str(color_path), index, None)

        return load

    return [(str(c), loader(c, d, start + i)) for i, (c, d) in enumerate(zip(colors, depths, strict=True))]


# Open3D's reader plays a bag back in real time and gives up after ten frame intervals without a frameset:
# on a busy CPU a whole pass can deliver nothing (seen: 1 read in 12 with three busy loops on two cores).
BAG_ATTEMPTS = 3


def _open_bag(path: Path) -> Iterator[Frame]:
    """Open a bag now (so a bad file fails at once); the returned iterator reads its frames.

    A pass that delivers no frame at all is played again, up to ``BAG_ATTEMPTS`` passes; frames the
    real-time playback drops in the middle of a recording cannot be recovered this way.
    """
    from .errors import require

    o3d = require("open3d", "3d", "reading RealSense .bag files")
    quiet = o3d.utility.VerbosityLevel.Error  # Open3D logs to stdout, which holds our results

    def open_reader():  # a new reader each time: reopening one that was not read to its end can replay a frame
        reader = o3d.t.io.RSBagReader()
        with o3d.utility.VerbosityContextManager(quiet):
            return reader if reader.open(str(path)) else None

    reader = open_reader()
    if reader is None:
        raise InputError("not a readable RealSense .bag recording", path)
    meta = reader.metadata
    m = np.asarray(meta.intrinsics.intrinsic_matrix, dtype=np.float64)
    try:
        intr = Intrinsics(meta.width, meta.height, m[0, 0], m[1, 1], m[0, 2], m[1, 2])
    except ValueError as exc:
        reader.close()
        raise InputError(f"bag has unusable colour intrinsics: {exc}", path) from None
    scale = _depth_scale(float(meta.depth_scale), path, per_metre=True)
    try:
        extrinsics = rosbag.depth_to_color(path)
    except MissingExtraError as exc:  # open3d without lz4 (an install from before lz4 joined the extra)
        warnings.warn(f"{path}: {exc}; its points stay in the colour camera's frame, with the depth camera's z",
                      stacklevel=2)
        extrinsics = None
    except (InputError, ValueError, KeyError, struct.error) as exc:
        reader.close()
        if isinstance(exc, InputError):
            raise
        raise InputError(f"bag's stream transforms cannot be read ({type(exc).__name__}: {exc})", path) from None

    def one_pass(reader) -> Iterator[Frame]:
        index = 0
        try:
            while True:
                with o3d.utility.VerbosityContextManager(quiet):
                    if reader.is_eof():
                        break
                    rgbd = reader.next_frame()
                color, depth = np.asarray(rgbd.color), np.asarray(rgbd.depth)
                if color.size == 0 or depth.size == 0:
                    continue
                if depth.ndim == 3:
                    depth = depth[..., 0]
                if depth.dtype != np.uint16 or color.dtype != np.uint8:
                    raise InputError(f"frame {index}: colour {color.dtype} / depth {depth.dtype}, "
                                     "expected uint8 RGB and uint16 depth", path)
                if extrinsics is not None:  # the depth camera's z at each colour pixel -> the colour camera's
                    depth = depth_z_to_color_z(depth, intr, extrinsics, scale)
                yield Frame(np.ascontiguousarray(color[..., :3]), np.ascontiguousarray(depth), scale, intr,
                            f"{path}#{index}", index, extrinsics)
                index += 1
        finally:
            with o3d.utility.VerbosityContextManager(quiet):
                reader.close()
        return index

    def frames() -> Iterator[Frame]:
        reading = reader
        for attempt in range(1, BAG_ATTEMPTS + 1):
            if (yield from one_pass(reading)):
                return
            if attempt == BAG_ATTEMPTS or (reading := open_reader()) is None:
                break
        raise InputError(f"bag holds no synchronised colour and depth frames ({attempt} playbacks)", path)

    return frames()


def _incomplete_frame_folder(folder: Path) -> InputError | None:
    """An error naming what is missing when ``folder`` holds part of a frame folder, else None."""
    parts = {
        "color.png|jpg": _find_one(folder, "color", COLOR_SUFFIXES) is not None,
        "depth.png": (folder / "depth.png").is_file(),
        CALIBRATION: (folder / CALIBRATION).is_file(),
    }
    if not any(parts.values()):
        return None
    missing = [name for name, present in parts.items() if not present]
    return InputError(f"incomplete frame folder: missing {', '.join(missing)}", folder)


def _raiser(error: InputError) -> Callable[[], Frame]:
    def load() -> Frame:
        raise error

    return load


def _folder_loaders(folder: Path, start: int = 0, nested: bool = False) -> list[tuple[str, Callable]]:
    """``(source, load)`` pairs for the frames under ``folder`` (sequence members when ``nested``)."""
    if is_frame_folder(folder):
        return [(str(folder), lambda: read_frame_folder(folder, start))]
    layout = _open3d_layout(folder)
    if layout is not None:
        return _open3d_loaders(folder, *layout, start)
    partial = _incomplete_frame_folder(folder)
    if partial is not None:
        if nested:
            return [(str(folder), _raiser(partial))]
        raise partial
    if nested:
        return []
    entries = sorted(folder.iterdir())
    if not entries:
        raise InputError("folder is empty", folder)
    loaders: list[tuple[str, Callable]] = []
    for sub in entries:
        if sub.is_dir():
            loaders += _folder_loaders(sub, start + len(loaders), nested=True)
    if not loaders:
        names = ", ".join(p.name for p in entries[:5]) + (", ..." if len(entries) > 5 else "")
        hint = ""
        if (folder / "frames").is_dir() and (folder / "dataset.json").is_file():
            hint = f"; a 'yolobanana synth' set keeps its RGB-D frames in {folder / 'frames'}"
        raise InputError(
            f"no frames: not a frame folder (color.png, depth.png, calibration.json), an Open3D RGB-D "
            f"folder (color/, depth/, intrinsic.json) or a folder of those (found: {names}){hint}", folder)
    return loaders


def frame_key(source: str) -> str:
    """A frame's identity across spellings of its path: the ``source`` with its path resolved, so that
    ``bad/f`` and ``/data/bad/f`` (run from ``/data``) are one frame; a ``.bag`` frame keeps its ``#index``.
    ``--resume`` compares frames by it (relative paths resolve against the current folder)."""
    path, sep, index = source.rpartition("#")
    if sep and index.isdigit() and path.lower().endswith(".bag"):
        return f"{os.path.realpath(path)}#{index}"
    return os.path.realpath(source)


def load_frames(path: str | PathLike, errors: str = "raise", skip=frozenset()) -> Iterator[Frame | FrameError]:
    """Frames from a frame folder, a sequence of them, an Open3D RGB-D folder or a RealSense ``.bag``.

    The path is examined now (an :class:`InputError` for a missing path, an empty folder or a file of
    unknown kind is raised by this call); frames are read lazily as the iterator advances. With
    ``errors="raise"`` a bad frame raises its :class:`InputError`; with ``errors="yield"`` it is
    yielded as a :class:`FrameError` and the iteration goes on (a batch survives a bad frame).
    Frames whose :func:`frame_key` is in ``skip`` are left out without being read (a resumed batch); a
    ``.bag`` is read in order, so its skipped frames are decoded and dropped.
    """
    if errors not in ("raise", "yield"):
        raise ValueError(f"errors must be 'raise' or 'yield', got {errors!r}")
    if not isinstance(path, (str, PathLike)):
        raise InputError(f"load_frames takes one path (a frame folder, an Open3D RGB-D folder, a folder of those "
                         f"or a .bag), got {type(path).__name__}")
    path = Path(path)
    if not path.exists():
        raise InputError("no such file or folder", path)
    if path.is_file():
        if path.suffix.lower() == ".bag":
            return (f for f in _open_bag(path) if not skip or frame_key(f.source) not in skip)
        kind = path.suffix or "without a suffix"
        raise InputError(f"unknown input file kind '{kind}': expected a frame folder, an Open3D RGB-D "
                         "folder, a folder of frame folders or a RealSense .bag", path)
    loaders = _folder_loaders(path)
    return _iterate(loaders, errors, skip)


def _iterate(loaders, errors: str, skip) -> Iterator[Frame | FrameError]:
    for index, (source, load) in enumerate(loaders):
        if skip and frame_key(source) in skip:
            continue
        try:
            yield load()
        except InputError as exc:
            if errors == "raise":
                raise
            yield FrameError(source, index, exc)


def load_frame(path: str | PathLike, index: int = 0) -> Frame:
    """The ``index``-th frame of :func:`load_frames` (an :class:`InputError` if there are fewer)."""
    for i, frame in enumerate(load_frames(path)):
        if i == index:
            return frame
    raise InputError(f"has no frame {index}", path)
