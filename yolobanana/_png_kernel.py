"""Compiled (numba) kernel of :func:`yolobanana.png.decode`: the PNG row filters undone.

Imported lazily by ``png.py`` (numba's import costs ~0.3 s); compiled once and cached on disk
(``cache=True``). The inflated image is a filter-type byte per row followed by the row's bytes; each
filter (PNG specification §9.2: None, Sub, Up, Average, Paeth) predicts a byte from the byte one pixel
to the left (``a``), the byte above (``b``) and the byte above and one pixel to the left (``c``), each
of the same channel.

The kernel writes every byte straight to where OpenCV's decoder puts it: ``order[k]`` is the output
offset, within its pixel, of the pixel's ``k``-th stored byte. So one pass also turns RGB into OpenCV's
BGR (``order = (2, 1, 0)``) and 16-bit big-endian samples into native ones (``(1, 0)`` on a
little-endian CPU). A byte's left and upper neighbours are then one pixel and one output row back, as
they are in the stored row. It runs one channel at a time along a row, so that the left neighbour
stays in a register; a channel's chain of dependent additions then runs alone. The commonest row,
Sub on big-endian 16-bit grey to little-endian (OpenCV writes every row of a depth map so), has a
loop of its own that runs both bytes' chains at once and stores whole samples: 1.5 ms for a 1280×720
depth map, against 2.0 ms one channel at a time (ad hoc, 2026-12-22; a kernel for that one layout
alone took 1.1 ms).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def _sub_big_endian_16(raw, s, pixels, out16, o):
    """A Sub-filtered row of big-endian 16-bit samples into native little-endian ``out16[o:]``, both
    bytes' chains in one loop (how OpenCV writes depth: every row Sub)."""
    hi, lo = 0, 0
    for j in range(pixels):
        hi = (hi + raw[s + 2 * j]) & 255
        lo = (lo + raw[s + 2 * j + 1]) & 255
        out16[o + j] = (hi << 8) | lo


@numba.njit(cache=True, nogil=True, boundscheck=False)
def unfilter(raw, height, order, out):
    """Undo the row filters of ``raw`` (uint8: ``height`` rows, each a filter byte and the row's bytes)
    into ``out`` (flat uint8 of ``height + 1`` rows, the first all zeros: the row "above" the image,
    which the filters read as 0), placing byte ``k`` of each pixel at offset ``order[k]``.

    Returns -1, or the index of the first row whose filter type is not 0–4 (``out`` is then partly
    written).
    """
    bpp = order.shape[0]
    stride = out.shape[0] // (height + 1)
    pixels = stride // bpp
    for y in range(height):
        s = y * (stride + 1) + 1
        kind = raw[s - 1]
        if kind > 4:
            return y
        if kind == 1 and bpp == 2 and order[0] == 1 and order[1] == 0:
            _sub_big_endian_16(raw, s, pixels, out.view(np.uint16), (y + 1) * pixels)
            continue
        for k in range(bpp):  # one channel at a time: its left neighbours stay in registers
            src = s + k
            dst = (y + 1) * stride + order[k]
            if kind == 0:  # None
                for j in range(pixels):
                    out[dst + j * bpp] = raw[src + j * bpp]
            elif kind == 1:  # Sub
                a = 0
                for j in range(pixels):
                    a = (a + raw[src + j * bpp]) & 255
                    out[dst + j * bpp] = a
            elif kind == 2:  # Up
                for j in range(pixels):
                    out[dst + j * bpp] = (raw[src + j * bpp] + out[dst + j * bpp - stride]) & 255
            elif kind == 3:  # Average
                a = 0
                for j in range(pixels):
                    a = (raw[src + j * bpp] + ((a + out[dst + j * bpp - stride]) >> 1)) & 255
                    out[dst + j * bpp] = a
            else:  # Paeth
                a, c = 0, 0
                for j in range(pixels):
                    b = np.int64(out[dst + j * bpp - stride])
                    a = (raw[src + j * bpp] + _paeth(a, b, c)) & 255
                    c = b
                    out[dst + j * bpp] = a
    return -1
