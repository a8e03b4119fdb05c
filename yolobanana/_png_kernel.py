"""Compiled (numba) kernel of :func:`yolobanana.png.decode_gray16`: PNG row filters undone for 16-bit grey.

Imported lazily by ``png.py`` (numba's import costs ~0.3 s); compiled once and cached on disk
(``cache=True``). The inflated image is a filter-type byte per row followed by two big-endian bytes per
sample; each filter (PNG specification §9.2: None, Sub, Up, Average, Paeth) predicts a byte from the
byte two to the left (``a``), the byte above (``b``) and the byte above and two to the left (``c``),
which are the same byte (high or low) of the neighbouring samples. The loops keep ``a`` and ``c`` for
both bytes in registers, so a row is one pass with no store-to-load chain, and write each sample as
``high << 8 | low`` straight into the output image.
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


@numba.njit(cache=True, nogil=True, boundscheck=False)
def unfilter_gray16(raw, out):
    """Undo the row filters of ``raw`` (uint8, H·(1 + 2W) bytes) into ``out`` ((H, W) uint16).

    Returns -1, or the index of the first row whose filter type is not 0–4 (``out`` is then partly
    written).
    """
    h, w = out.shape
    stride = 2 * w + 1
    for y in range(h):
        s = y * stride
        kind = raw[s]
        s += 1
        if kind == 0 or (kind == 2 and y == 0):  # None; Up on the first row predicts 0
            for j in range(w):
                out[y, j] = (np.int64(raw[s + 2 * j]) << 8) | raw[s + 2 * j + 1]
        elif kind == 1:  # Sub
            ah, al = 0, 0
            for j in range(w):
                ah = (ah + raw[s + 2 * j]) & 255
                al = (al + raw[s + 2 * j + 1]) & 255
                out[y, j] = (ah << 8) | al
        elif kind == 2:  # Up
            for j in range(w):
                up = np.int64(out[y - 1, j])
                hi = ((up >> 8) + raw[s + 2 * j]) & 255
                lo = ((up & 255) + raw[s + 2 * j + 1]) & 255
                out[y, j] = (hi << 8) | lo
        elif kind == 3:  # Average
            ah, al = 0, 0
            for j in range(w):
                up = np.int64(out[y - 1, j]) if y > 0 else 0
                ah = (raw[s + 2 * j] + ((ah + (up >> 8)) >> 1)) & 255
                al = (raw[s + 2 * j + 1] + ((al + (up & 255)) >> 1)) & 255
                out[y, j] = (ah << 8) | al
        elif kind == 4:  # Paeth
            ah, al, ch, cl = 0, 0, 0, 0
            for j in range(w):
                up = np.int64(out[y - 1, j]) if y > 0 else 0
                bh, bl = up >> 8, up & 255
                ah = (raw[s + 2 * j] + _paeth(ah, bh, ch)) & 255
                al = (raw[s + 2 * j + 1] + _paeth(al, bl, cl)) & 255
                ch, cl = bh, bl
                out[y, j] = (ah << 8) | al
        else:
            return y
    return -1
