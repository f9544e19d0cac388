"""Fast decoding of the plain PNG layouts the cameras and OpenCV write; None means "use OpenCV".

PNG decoding is the throughput floor of the tracking stage: ``cv2.imread`` takes about
13.5 ms per 960x720 colour frame here, about 10.5 ms of it in the system zlib's inflate.
isal's inflate (``isal.isal_zlib``) takes 3-4.5 ms for the same stream and releases the
GIL, so the frame reader's two decode threads really run in parallel; the row filters are
undone by one numba kernel (nogil too).

:func:`decode_png` returns exactly what ``cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)``
returns (BGR channel order, native-endian uint16) for grey and RGB images of 8 or 16 bits
per sample, not interlaced, whose chunks are IHDR, IDAT, IEND and the ones that cannot
change pixels (tEXt, zTXt, iTXt, tIME, pHYs). It returns None for anything else, so the
caller decodes with OpenCV: palette, alpha, < 8 bit, interlaced, chunks OpenCV may apply
to the pixels (tRNS, gAMA, sBIT, iCCP, ...), and every kind of damage (bad signature, CRC
mismatch, truncation, inflate error, wrong data length, unknown filter byte), so OpenCV
decides what a damaged file yields. It never raises for bad data.

Without isal the standard zlib inflates (same results, about 3x slower).
"""

from __future__ import annotations

import logging
import struct
import sys
import zlib
from typing import Iterator

import cv2
import numpy as np
from numba import njit

try:
    from isal import isal_zlib as _zlib
except ImportError:  # optional speed-up: the standard zlib gives the same bytes
    _zlib = zlib

log = logging.getLogger(__name__)

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_HEAD = struct.Struct(">I4s")  # chunk length, chunk type
_IHDR = struct.Struct(">IIBBBBB")  # width, height, bit depth, colour type, compression, filter, interlace
_HARMLESS = frozenset((b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs"))  # metadata only: pixels as without them
_CHANNELS = {0: 1, 2: 3}  # colour type -> samples per pixel: grey, RGB
_MAX_SIDE, _MAX_PIXELS = 1_000_000, 1 << 30  # libpng's and OpenCV's default limits: beyond them OpenCV decides
_INFLATE_ERRORS = (zlib.error, _zlib.error)


class _Fallback(Exception):
    """Not a layout this module decodes, or damaged: the caller decodes with OpenCV."""


def decode_png(data: bytes) -> np.ndarray | None:
    """PNG file bytes -> (H, W) or (H, W, 3) BGR, uint8 or native uint16, C-contiguous; None to use OpenCV.

    The array equals ``cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)``.
    """
    try:
        width, height, depth, colour, stream = _parse(data)
        channels = _CHANNELS[colour]
        bpp = channels * depth // 8  # bytes per pixel: the distance of the left neighbour in the filters
        filtered = _inflate(stream, height * (1 + width * bpp))
        return _pixels(filtered, width, height, depth, channels)
    except _Fallback as exc:
        log.debug("PNG not on the fast path (%s): OpenCV decodes it", exc)
    except (struct.error, ValueError, MemoryError, *_INFLATE_ERRORS) as exc:
        log.debug("PNG not on the fast path (%s: %s): OpenCV decodes it", type(exc).__name__, exc)
    return None


def _chunks(data: bytes) -> Iterator[tuple[bytes, memoryview]]:
    """(type, body) of every chunk after the signature, up to IEND; _Fallback on truncation or a bad CRC."""
    view = memoryview(data)
    pos = len(_SIGNATURE)
    while True:
        if pos + 12 > len(view):
            raise _Fallback("truncated: no IEND chunk")
        length, kind = _HEAD.unpack_from(view, pos)
        end = pos + 8 + length
        if end + 4 > len(view):
            raise _Fallback(f"truncated in a {kind!r} chunk")
        if _zlib.crc32(view[pos + 4:end]) != int.from_bytes(view[end:end + 4], "big"):
            raise _Fallback(f"CRC mismatch in a {kind!r} chunk")
        yield kind, view[pos + 8:end]
        if kind == b"IEND":
            return
        pos = end + 4


def _parse(data: bytes) -> tuple[int, int, int, int, bytes]:
    """(width, height, bit depth, colour type, zlib stream) of a PNG this module decodes; _Fallback otherwise."""
    if data[:len(_SIGNATURE)] != _SIGNATURE:
        raise _Fallback("not a PNG signature")
    chunks = _chunks(data)
    kind, body = next(chunks)
    if kind != b"IHDR" or len(body) != _IHDR.size:
        raise _Fallback("first chunk is not a valid IHDR")
    width, height, depth, colour, compression, filtering, interlace = _IHDR.unpack(body)
    if colour not in _CHANNELS or depth not in (8, 16) or interlace != 0 or compression != 0 or filtering != 0:
        raise _Fallback(f"colour type {colour}, {depth} bit, interlace {interlace}")
    if not (0 < width <= _MAX_SIDE and 0 < height <= _MAX_SIDE and width * height <= _MAX_PIXELS):
        raise _Fallback(f"size {width}x{height}")
    idat: list[memoryview] = []
    idat_ended = False
    for kind, body in chunks:
        if kind == b"IDAT":
            if idat_ended:
                raise _Fallback("IDAT chunks not consecutive")
            idat.append(body)
        elif kind == b"IEND" or kind in _HARMLESS:
            idat_ended = bool(idat)
        else:
            raise _Fallback(f"{kind!r} chunk")
    if not idat:
        raise _Fallback("no IDAT chunk")
    return width, height, depth, colour, b"".join(idat)


def _inflate(stream: bytes, size: int) -> bytes:
    """The filtered scanlines, exactly ``size`` bytes; _Fallback when the stream yields more, less or extra data."""
    inflater = _zlib.decompressobj()
    raw = inflater.decompress(stream, size + 1)  # max_length: a damaged stream cannot balloon past the image
    if len(raw) != size or not inflater.eof or inflater.unused_data:
        raise _Fallback(f"image data inflates to {len(raw)} bytes (complete: {inflater.eof}), expected {size}")
    return raw


def _pixels(filtered: bytes, width: int, height: int, depth: int, channels: int) -> np.ndarray:
    """Filtered scanlines (H rows of 1 + W * bpp bytes) -> the image as OpenCV returns it; _Fallback on a bad filter."""
    bpp = channels * depth // 8
    rows = np.frombuffer(filtered, np.uint8).reshape(height, 1 + width * bpp)
    out = np.empty((height, width * bpp), np.uint8)
    if not _unfilter(rows, out, bpp):
        raise _Fallback("unknown filter type")
    shape = (height, width) if channels == 1 else (height, width, 3)
    if depth == 8:
        image = out.reshape(shape)
    else:
        image = out.view(np.uint16).reshape(shape)
        if sys.byteorder == "little":
            image.byteswap(inplace=True)  # PNG samples are big-endian
    return cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if channels == 3 else image


# The kernel reads the inflated rows (read-only: the inflater returns bytes) and writes the
# unfiltered rows to ``out``, so it needs no writable copy of the inflated data. Sums are
# taken in int and masked to a byte. The left-neighbour filters (Sub, Average, Paeth) are a
# running sum per byte lane; the lanes are walked with the carry in a register (a carry read
# back from ``out`` costs a store-to-load round trip per byte, 3-4x slower). Sub is the
# filter OpenCV writes on every row; for 8-bit RGB it walks the three lanes together.


@njit(nogil=True, cache=True)
def _unfilter(rows, out, bpp):
    """Undo the filter of each of the H rows (H, 1 + S) into out (H, S); False on an unknown filter byte."""
    zeros = np.zeros(out.shape[1], np.uint8)  # the row above the first row
    for r in range(out.shape[0]):
        kind = rows[r, 0]
        line, up, dst = rows[r, 1:], (zeros if r == 0 else out[r - 1]), out[r]
        if kind == 0:
            dst[:] = line
        elif kind == 1:
            _sub(line, dst, bpp)
        elif kind == 2:
            for i in range(dst.size):
                dst[i] = (int(line[i]) + int(up[i])) & 0xFF
        elif kind == 3:
            _average(line, up, dst, bpp)
        elif kind == 4:
            _paeth(line, up, dst, bpp)
        else:
            return False
    return True


@njit(nogil=True, cache=True)
def _sub(line, dst, bpp):
    """Sub filter of one row: dst[i] = line[i] + dst[i - bpp]."""
    if bpp == 3:
        _sub3(line, dst)
        return
    for k in range(bpp):
        a = 0
        for i in range(k, dst.size, bpp):
            a = (a + int(line[i])) & 0xFF
            dst[i] = a


@njit(nogil=True, cache=True)
def _sub3(line, dst):
    """_sub for 8-bit RGB, OpenCV's colour frames: three lanes at once, the step a literal (2x faster)."""
    a0 = a1 = a2 = 0
    for j in range(dst.size // 3):
        i = 3 * j
        a0 = (a0 + int(line[i])) & 0xFF
        a1 = (a1 + int(line[i + 1])) & 0xFF
        a2 = (a2 + int(line[i + 2])) & 0xFF
        dst[i] = a0
        dst[i + 1] = a1
        dst[i + 2] = a2


@njit(nogil=True, cache=True)
def _average(line, up, dst, bpp):
    """Average filter of one row: dst[i] = line[i] + (dst[i - bpp] + up[i]) // 2."""
    for k in range(bpp):
        a = 0
        for i in range(k, dst.size, bpp):
            a = (int(line[i]) + ((a + int(up[i])) >> 1)) & 0xFF
            dst[i] = a


@njit(nogil=True, cache=True)
def _paeth(line, up, dst, bpp):
    """Paeth filter of one row: dst[i] = line[i] + the one of left, up, up-left nearest to left + up - up-left."""
    for k in range(bpp):
        a = c = 0  # left and up-left: zero left of the first pixel
        for i in range(k, dst.size, bpp):
            b = int(up[i])
            pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
            pred = b if pb <= pc else c  # selects, not branches: noise makes the choice unpredictable
            pred = a if (pa <= pb) & (pa <= pc) else pred
            a = (int(line[i]) + pred) & 0xFF
            dst[i] = a
            c = b
