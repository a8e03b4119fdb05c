"""yolobanana.png: the decoder against OpenCV (libpng), on every row filter and pixel layout."""

import zlib

import cv2
import numpy as np
import pytest

from yolobanana import png
from yolobanana.errors import InputError
from yolobanana.frames import read_color, read_depth, read_image


def _chunk(kind: bytes, body: bytes) -> bytes:
    return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")


def _filter_row(kind: int, row: np.ndarray, up: np.ndarray, bpp: int) -> np.ndarray:
    """PNG filter ``kind`` (specification §9.2) of one row of bytes, given the row above."""
    x, b = row.astype(np.int32), up.astype(np.int32)
    a = np.concatenate([np.zeros(bpp, np.int32), x[:-bpp]])
    c = np.concatenate([np.zeros(bpp, np.int32), b[:-bpp]])
    if kind == 0:
        pred = 0
    elif kind == 1:
        pred = a
    elif kind == 2:
        pred = b
    elif kind == 3:
        pred = (a + b) // 2
    else:
        p = a + b - c
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
        pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
    return ((x - pred) % 256).astype(np.uint8)


_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # PNG colour type -> samples a pixel


def _encode(image: np.ndarray, filters, *, colour_type=0, interlace=0, extra=(), idat_piece=997,
            raw_override=None) -> bytes:
    """A PNG of ``image`` (uint8 or uint16; (H, W) grey or (H, W, C) in stored, RGB(A) order) with the
    given filter type per row (cycled), its IDAT split into pieces of ``idat_piece`` bytes, and
    ``extra`` chunks before it."""
    h, w = image.shape[:2]
    depth = 8 * image.dtype.itemsize
    rows = image.astype(">u2" if depth == 16 else np.uint8).reshape(h, -1).view(np.uint8)
    bpp = _CHANNELS[colour_type] * depth // 8
    up = np.zeros(rows.shape[1], np.uint8)
    raw = bytearray()
    for y in range(h):
        kind = filters[y % len(filters)]
        raw += bytes([kind]) + _filter_row(kind, rows[y], up, bpp).tobytes()
        up = rows[y]
    stream = zlib.compress(bytes(raw if raw_override is None else raw_override(raw)), 6)
    header = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([depth, colour_type, 0, 0, interlace])
    out = png.SIGNATURE + _chunk(b"IHDR", header)
    for kind, body in extra:
        out += _chunk(kind, body)
    for i in range(0, len(stream), idat_piece):
        out += _chunk(b"IDAT", stream[i:i + idat_piece])
    return out + _chunk(b"IEND", b"")


def _depth_like(h, w, seed=0):
    rng = np.random.default_rng(seed)
    image = (800 + 40 * rng.standard_normal((h, w)).cumsum(1)).clip(0, 65535).astype(np.uint16)
    image[rng.random((h, w)) < 0.1] = 0  # holes
    image.flat[:2] = (65535, 0)
    return image


def _opencv(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _layout_image(layout: str, h: int, w: int) -> tuple[np.ndarray, int]:
    """A test image of ``layout`` in stored (RGB) order, and its PNG colour type."""
    grey16 = _depth_like(h, w)
    rng = np.random.default_rng(1)
    if layout == "grey16":
        return grey16, 0
    if layout == "grey8":
        return (grey16 >> 4).astype(np.uint8), 0
    channels = 4 if layout == "rgba8" else 3
    image = rng.integers(0, 256 if layout != "rgb16" else 65536, (h, w, channels))
    image[:, :, 0] = np.arange(w) * 7 % 256  # smooth ramps beside noise, as in a photograph
    return image.astype(np.uint16 if layout == "rgb16" else np.uint8), 6 if channels == 4 else 2


@pytest.mark.parametrize("layout", ["grey16", "grey8", "rgb8", "rgba8", "rgb16"])
@pytest.mark.parametrize(
    "filters", [[0], [1], [2], [3], [4], [4, 3, 2, 1, 0, 2, 4]],
    ids=["none", "sub", "up", "average", "paeth", "mixed"],
)
def test_every_row_filter_and_layout_decodes_to_the_image_opencv_decodes(filters, layout):
    image, colour_type = _layout_image(layout, 23, 37)
    data = _encode(image, filters, colour_type=colour_type)
    expected = _opencv(data)
    stored = expected if expected.ndim == 2 else expected[:, :, [2, 1, 0, 3][:expected.shape[2]]]
    np.testing.assert_array_equal(stored, image)  # the peer reads the hand-made file as meant (BGR order)
    got = png.decode(png.read_chunks(data, "x.png"))
    assert got is not None and got.dtype == expected.dtype and got.shape == expected.shape
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (480, 848)])
@pytest.mark.parametrize("level", [0, 1, 9])
def test_depth_pngs_written_by_opencv_read_as_opencv_reads_them(tmp_path, shape, level):
    image = _depth_like(*shape, seed=shape[0] + level)
    path = tmp_path / "depth.png"
    cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, level])
    assert png.decode(png.read_chunks(path.read_bytes(), path)) is not None  # the fast path ran
    np.testing.assert_array_equal(read_depth(path), cv2.imread(str(path), cv2.IMREAD_UNCHANGED))


def test_the_kernels_general_path_agrees_with_its_fast_path_for_16_bit_sub_rows():
    from yolobanana import _png_kernel

    image = _depth_like(5, 11)
    data = _encode(image, [1])  # every row Sub: the fast path on a little-endian CPU
    raw = np.frombuffer(zlib.decompress(b"".join(png.read_chunks(data, "x.png").idat)), np.uint8)
    stored, native = np.zeros(6 * 22, np.uint8), np.zeros(6 * 22, np.uint8)
    assert _png_kernel.unfilter(raw, 5, np.array([0, 1]), stored) == -1  # the bytes as stored: general path
    assert _png_kernel.unfilter(raw, 5, np.array([1, 0]), native) == -1
    np.testing.assert_array_equal(stored[22:].view(">u2").reshape(5, 11), image)
    np.testing.assert_array_equal(native[22:].view("<u2").reshape(5, 11), image)


def test_colour_pngs_written_by_opencv_read_as_opencv_reads_them(tmp_path):
    rng = np.random.default_rng(3)
    bgr = cv2.GaussianBlur(rng.integers(0, 256, (90, 160, 3), dtype=np.uint8), (5, 5), 0)
    for name, image in (("c.png", bgr), ("a.png", cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)),
                        ("g.png", bgr[:, :, 1].copy())):
        path = tmp_path / name
        cv2.imwrite(str(path), image)
        assert png.decode(png.read_chunks(path.read_bytes(), path)) is not None, name  # the fast path ran
        np.testing.assert_array_equal(read_image(path, "colour image"), image)
    np.testing.assert_array_equal(read_color(tmp_path / "c.png"), bgr[:, :, ::-1])


def test_inert_chunks_are_skipped_and_zlib_inflates_when_libdeflate_is_missing(monkeypatch):
    image = _depth_like(16, 20)
    data = _encode(image, [1, 4], extra=[(b"tEXt", b"Software\0test"), (b"pHYs", bytes(9))])
    np.testing.assert_array_equal(png.decode(png.read_chunks(data, "x.png")), image)
    monkeypatch.setattr(png, "_libdeflate", lambda: None)
    np.testing.assert_array_equal(png.decode(png.read_chunks(data, "x.png")), image)
    short = _encode(image, [1], raw_override=lambda raw: raw[:-5])
    assert png.decode(png.read_chunks(short, "x.png")) is None
    long = _encode(image, [1], raw_override=lambda raw: raw + b"\0" * 40)
    assert png.decode(png.read_chunks(long, "x.png")) is None


@pytest.mark.parametrize(
    "case", ["grey-alpha", "palette", "interlaced", "tRNS", "sBIT", "no numba", "switched off", "too large"],
)
def test_other_pngs_are_left_to_opencv_which_reads_them_as_before(tmp_path, monkeypatch, case):
    image = _depth_like(12, 14)
    if case == "grey-alpha":
        data = _encode(np.dstack([image, image // 2]), [1], colour_type=4)
    elif case == "palette":  # one-byte indices into a PLTE of 256 greys
        data = _encode((image >> 8).astype(np.uint8), [1], colour_type=3,
                       extra=[(b"PLTE", bytes(np.repeat(np.arange(256, dtype=np.uint8), 3)))])
    elif case == "interlaced":  # the header alone says Adam7: no decoder of ours may read it as plain rows
        data = _encode(image, [1], interlace=1)
    elif case in ("tRNS", "sBIT"):  # chunks that could change what a decoder returns
        data = _encode(image, [1], extra=[(case.encode(), b"\0\7" if case == "tRNS" else b"\x0c")])
    else:
        data = _encode(image, [1])
        if case == "no numba":
            monkeypatch.setattr(png, "_kernel", lambda: None)
        elif case == "too large":
            monkeypatch.setattr(png, "MAX_BYTES", 12 * (1 + 2 * 14) - 1)
        else:
            monkeypatch.setattr(png, "ENABLED", False)
    assert png.decode(png.read_chunks(data, "x.png")) is None
    path = tmp_path / "x.png"
    path.write_bytes(data)
    expected = _opencv(data)
    if expected is None:
        with pytest.raises(InputError, match="not a readable image"):
            read_image(path, "depth image")
    else:
        np.testing.assert_array_equal(read_image(path, "depth image"), expected)


def test_an_unknown_filter_type_is_reported_as_opencv_reports_it(tmp_path):
    image = _depth_like(8, 8)

    def bad_filter(raw):
        raw[5 * (1 + 16)] = 7  # row 5's filter type: there are five (0-4)
        return raw

    data = _encode(image, [1], raw_override=bad_filter)
    assert png.decode(png.read_chunks(data, "x.png")) is None
    assert _opencv(data) is None
    path = tmp_path / "bad.png"
    path.write_bytes(data)
    with pytest.raises(InputError, match="bad.png: depth image is not a readable image"):
        read_depth(path)


def test_damaged_and_truncated_files_are_named():
    data = _encode(_depth_like(8, 8), [1])
    damaged = bytearray(data)
    damaged[-20] ^= 0xFF  # inside the last IDAT piece
    with pytest.raises(InputError, match=r"d.png: PNG is damaged \(bad CRC in its IDAT chunk\)"):
        png.read_chunks(bytes(damaged), "d.png")
    with pytest.raises(InputError, match=r"t.png: PNG is truncated \(no IEND chunk\)"):
        png.read_chunks(data[:-12], "t.png")


def test_the_real_pngs_of_three_datasets_read_as_opencv_reads_them(real_data):
    # Redwood (Open3D's sample RGB-D folder), TUM and SUN RGB-D depth maps and TUM's colour image,
    # written by other tools
    files = sorted((real_data / "open3d-rgbd").rglob("*.png"))
    assert len(files) >= 9 and any("color" in p.name for p in files)
    for path in files:
        data = path.read_bytes()
        got = png.decode(png.read_chunks(data, path))
        assert got is not None, path
        np.testing.assert_array_equal(got, _opencv(data), err_msg=str(path))
