"""PNG files: a chunk check that names a damaged file, and a decoder faster than OpenCV's.

:func:`read_chunks` walks a PNG's chunks, checks their lengths and CRCs and returns its header and
image data. :func:`decode` decodes a non-interlaced grey (8- or 16-bit), RGB or RGBA PNG: the forms
RealSense tools, OpenCV and ``yolobanana synth`` write depth maps and colour images in. It gives the
same array as ``cv2.imread(path, cv2.IMREAD_UNCHANGED)`` (the tests check it on every PNG row filter)
in 0.5–0.7× of its time (``docs/speed.md``). OpenCV's decoder inflates with zlib, and the inflate is most of a PNG's
decode. Here libdeflate (the ``deflate`` package) inflates, to the size the header implies, when it
is installed, and zlib otherwise; a compiled kernel (``yolobanana._png_kernel``, numba) undoes the row
filters and puts the bytes in OpenCV's order (BGR, native-endian samples) in one pass.

For anything else, or when it meets something it does not expect (a palette or grey-alpha image,
interlacing, a chunk that could change the decoded values, a stream that does not inflate to the
expected size, an unknown filter type, numba missing), :func:`decode` returns ``None`` and the caller
decodes with OpenCV, whose result and errors are then the ones the user sees.
"""

from __future__ import annotations

import functools
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

SIGNATURE = b"\x89PNG\r\n\x1a\n"

# Chunks that leave the stored sample values alone (text, time, physical pixel size, colour-space
# notes a decoder may ignore when it returns raw samples; OpenCV ignores them all with
# IMREAD_UNCHANGED). Any other ancillary chunk (tRNS, sBIT, gAMA, ...) sends the file to OpenCV.
_INERT_CHUNKS = frozenset({b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs"})

# Set to False to leave every PNG to OpenCV (``yolobanana bench detector`` times both ways).
ENABLED = True

# Images whose inflated data would exceed this go to OpenCV, which has its own limits: a header is
# not trusted with an allocation of any size.
MAX_BYTES = 1 << 30


@dataclass(frozen=True)
class Png:
    """A PNG's header fields (``None`` if it had no valid IHDR), its IDAT payloads and whether any
    chunk other than IHDR, IDAT, IEND and the inert ones appeared."""

    width: int | None
    height: int | None
    bit_depth: int | None
    colour_type: int | None
    interlace: int | None
    idat: list[memoryview]
    other_chunks: bool


def read_chunks(data: bytes, path: str | Path) -> Png:
    """Walk a PNG's chunks (``data`` starts with :data:`SIGNATURE`), verifying lengths and CRCs.

    Raises :class:`InputError` naming ``path`` for a chunk whose CRC does not match ("PNG is damaged")
    and for a file that ends before its IEND chunk ("PNG is truncated"), so a bad file is named here
    (libpng would print its own error and OpenCV return nothing).
    """
    view = memoryview(data)
    pos, n, seen_end = len(SIGNATURE), len(data), False
    header = (None,) * 5
    idat: list[memoryview] = []
    other = False
    while pos + 12 <= n:
        length = int.from_bytes(data[pos:pos + 4], "big")
        ctype = bytes(data[pos + 4:pos + 8])
        end = pos + 12 + length
        if end > n:
            break
        crc = int.from_bytes(data[end - 4:end], "big")
        if zlib.crc32(view[pos + 4:end - 4]) != crc:
            raise InputError(f"PNG is damaged (bad CRC in its {ctype.decode('latin-1')} chunk)", path)
        body = view[pos + 8:end - 4]
        if ctype == b"IHDR" and length == 13:
            b = bytes(body)
            compression, filter_method = b[10], b[11]
            header = (int.from_bytes(b[0:4], "big"), int.from_bytes(b[4:8], "big"), b[8], b[9], b[12])
            other |= compression != 0 or filter_method != 0
        elif ctype == b"IDAT":
            idat.append(body)
        elif ctype == b"IEND":
            seen_end = True
            break
        elif ctype not in _INERT_CHUNKS:
            other = True
        pos = end
    if not seen_end:
        raise InputError("PNG is truncated (no IEND chunk)", path)
    return Png(*header, idat=idat, other_chunks=other)


# (bit depth, colour type) -> (samples a pixel, bytes a sample, where each stored byte of a pixel goes
# in OpenCV's layout: BGR(A) channel order, native byte order).
_LITTLE = sys.byteorder == "little"
_LAYOUTS = {
    (16, 0): (1, 2, (1, 0) if _LITTLE else (0, 1)),  # grey, 16 bits: depth
    (8, 0): (1, 1, (0,)),  # grey
    (8, 2): (3, 1, (2, 1, 0)),  # RGB -> BGR
    (8, 6): (4, 1, (2, 1, 0, 3)),  # RGBA -> BGRA
    (16, 2): (3, 2, (5, 4, 3, 2, 1, 0) if _LITTLE else (4, 5, 2, 3, 0, 1)),  # RGB, 16 bits -> BGR
}


def decode(png: Png) -> np.ndarray | None:
    """The image of a non-interlaced grey, RGB or RGBA PNG as OpenCV's ``IMREAD_UNCHANGED`` gives it
    ((H, W) or (H, W, channels), BGR(A) order, uint8 or uint16), or ``None`` (see the module)."""
    layout = _LAYOUTS.get((png.bit_depth, png.colour_type))
    if not ENABLED or layout is None or png.interlace != 0 or png.other_chunks:
        return None
    h, w = png.height, png.width
    if not h or not w or not png.idat:
        return None
    kernel = _kernel()
    if kernel is None:
        return None
    channels, sample_bytes, order = layout
    stride = w * channels * sample_bytes
    size = h * (stride + 1)  # a filter-type byte, then the row's bytes, for every row
    if size > MAX_BYTES:
        return None
    raw = _inflate(b"".join(png.idat), size)
    if raw is None or len(raw) != size:
        return None
    out = np.zeros((h + 1) * stride, dtype=np.uint8)  # a row of zeros first: the row above the image
    if kernel.unfilter(np.frombuffer(raw, dtype=np.uint8), h, np.array(order, dtype=np.int64), out) >= 0:
        return None  # an unknown filter type: a damaged file, for OpenCV to report
    image = out[stride:].view(np.uint16 if sample_bytes == 2 else np.uint8)
    return image.reshape((h, w) if channels == 1 else (h, w, channels))


def _inflate(stream: bytes, size: int) -> bytes | None:
    """The zlib ``stream`` inflated (libdeflate if installed, else zlib), or ``None`` if it does not
    inflate to exactly ``size`` bytes."""
    libdeflate = _libdeflate()
    try:
        if libdeflate is not None:
            return libdeflate.zlib_decompress(stream, size)
        inflater = zlib.decompressobj()
        raw = inflater.decompress(stream, size + 1)
        return raw if inflater.eof else None
    except Exception:  # noqa: BLE001 - zlib.error, deflate.DeflateError or the like: not ours to decode
        return None


@functools.cache
def _libdeflate():
    try:
        import deflate
    except ImportError:
        return None
    return deflate


@functools.cache
def _kernel():
    try:
        from . import _png_kernel
    except ImportError:  # numba missing
        return None
    return _png_kernel
