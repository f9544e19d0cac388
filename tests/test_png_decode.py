"""pipeline.png_decode: bit-exact with cv2.imdecode(IMREAD_UNCHANGED) where it decodes, None elsewhere."""

from __future__ import annotations

import io
import logging
import struct
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

import pipeline.frames
from pipeline import png_decode
from pipeline.frames import open_frames
from pipeline.png_decode import decode_png
from test_frames import _frames, _png_camera

SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CV2_STRATEGIES = ("DEFAULT", "FILTERED", "HUFFMAN_ONLY", "RLE", "FIXED")
_CV2_FILTERS = ("NONE", "SUB", "UP", "AVG", "PAETH", "FAST_FILTERS", "ALL_FILTERS")


def _opencv(data: bytes):
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _image(shape, dtype, seed=0) -> np.ndarray:
    """Noise in the top third (filters None/Sub win there), smooth gradients below (Up/Average/Paeth win)."""
    top = np.iinfo(dtype).max
    h, w = shape[:2]
    grad = np.add.outer(np.arange(h) * 0.6, np.arange(w)) / (0.6 * h + w) * top
    if len(shape) == 3:
        grad = np.stack([grad, grad[::-1], grad[:, ::-1]], axis=-1)
    img = grad.astype(dtype)
    img[: (h + 2) // 3] = np.random.default_rng(seed).integers(0, top + 1, img[: (h + 2) // 3].shape, dtype=dtype)
    return img


def _encodings(img: np.ndarray):
    """(label, PNG bytes) of img written by OpenCV (default, every strategy and filter) and by Pillow."""
    yield "cv2 default", cv2.imencode(".png", img)[1].tobytes()
    for name in _CV2_STRATEGIES:
        strategy = getattr(cv2, f"IMWRITE_PNG_STRATEGY_{name}")
        yield f"cv2 strategy {name}", cv2.imencode(".png", img, [cv2.IMWRITE_PNG_STRATEGY, strategy])[1].tobytes()
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        for name in _CV2_FILTERS:
            flag = getattr(cv2, f"IMWRITE_PNG_{name}" if name.endswith("FILTERS") else f"IMWRITE_PNG_FILTER_{name}")
            yield f"cv2 filter {name}", cv2.imencode(".png", img, [cv2.IMWRITE_PNG_FILTER, flag])[1].tobytes()
    if img.ndim == 2 or img.dtype == np.uint8:  # Pillow writes no 16-bit RGB; uint16 grey is its mode I;16
        pil = Image.fromarray(img)
        for optimize in (False, True):  # adaptive filters: all five types
            out = io.BytesIO()
            pil.save(out, format="PNG", optimize=optimize)
            yield f"Pillow {pil.mode} optimize={optimize}", out.getvalue()


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _split(data: bytes) -> list[tuple[bytes, bytes]]:
    """(type, body) of every chunk of a well-formed PNG."""
    chunks, pos = [], len(SIGNATURE)
    while pos < len(data):
        length, kind = struct.unpack_from(">I4s", data, pos)
        chunks.append((kind, data[pos + 8:pos + 8 + length]))
        pos += 12 + length
    return chunks


def _join(chunks) -> bytes:
    return SIGNATURE + b"".join(_chunk(kind, body) for kind, body in chunks)


def _png(width, height, colour, scanlines: bytes, depth=8, interlace=0, extra=()) -> bytes:
    """A PNG from already filtered scanlines, with the extra chunks after IHDR."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, interlace)
    return _join([(b"IHDR", ihdr), *extra, (b"IDAT", zlib.compress(scanlines)), (b"IEND", b"")])


def _adam7(img: np.ndarray) -> bytes:
    """img (H, W) or (H, W, 3) uint8 as an interlaced PNG (filter None on every row)."""
    passes = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
    lines = [b"\0" + row.tobytes() for x0, y0, dx, dy in passes for row in img[y0::dy, x0::dx] if row.size]
    return _png(img.shape[1], img.shape[0], 0 if img.ndim == 2 else 2, b"".join(lines), interlace=1)


def _filter_types(data: bytes) -> set[int]:
    """The filter bytes of the rows of a non-interlaced grey or RGB PNG."""
    chunks = _split(data)
    width, _, depth, colour = struct.unpack(">IIBB", chunks[0][1][:10])
    rows = zlib.decompress(b"".join(body for kind, body in chunks if kind == b"IDAT"))
    stride = 1 + width * (1 if colour == 0 else 3) * depth // 8
    return set(rows[::stride])


SHAPES = [(37, 53), (37, 53, 3), (1, 7, 3), (6, 1)]


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("shape", SHAPES)
def test_bit_exact_with_opencv_on_the_fast_path(shape, dtype):
    for label, data in _encodings(_image(shape, dtype)):
        expected, got = _opencv(data), decode_png(data)
        assert got is not None, f"{label}: fell back"
        assert got.dtype == expected.dtype and got.shape == expected.shape, label
        assert got.flags.c_contiguous and got.flags.writeable, label
        np.testing.assert_array_equal(got, expected, err_msg=label)


def test_every_filter_type_is_exercised():
    seen = set()
    for shape in SHAPES:
        for dtype in (np.uint8, np.uint16):
            for _, data in _encodings(_image(shape, dtype)):
                seen |= _filter_types(data)
    assert seen == {0, 1, 2, 3, 4}


def test_metadata_chunks_and_split_idat_stay_on_the_fast_path():
    data = cv2.imencode(".png", _image((37, 53, 3), np.uint8))[1].tobytes()
    (ihdr, ihdr_body), *idat, iend = _split(data)
    stream = b"".join(body for _, body in idat)
    pieces = [(b"IDAT", stream[k:k + 97]) for k in range(0, len(stream), 97)] + [(b"IDAT", b"")]
    meta = [(b"tEXt", b"Software\0test"), (b"pHYs", struct.pack(">IIB", 3780, 3780, 1)),
            (b"tIME", struct.pack(">HBBBBB", 2024, 5, 1, 12, 0, 0))]
    late = [(b"zTXt", b"Comment\0\0" + zlib.compress(b"zipped")), (b"iTXt", b"Title\0\0\0en\0\0rig")]
    crafted = _join([(ihdr, ihdr_body), *meta, *pieces, *late, iend])
    got = decode_png(crafted)
    assert got is not None
    np.testing.assert_array_equal(got, _opencv(crafted))
    np.testing.assert_array_equal(got, _opencv(data))


def test_without_isal_the_standard_zlib_decodes(monkeypatch):
    monkeypatch.setattr(png_decode, "_zlib", zlib)
    for _, data in _encodings(_image((37, 53, 3), np.uint16)):
        np.testing.assert_array_equal(decode_png(data), _opencv(data))


def _pillow(img: Image.Image, **kwargs) -> bytes:
    out = io.BytesIO()
    img.save(out, format="PNG", **kwargs)
    return out.getvalue()


def _fallback_cases() -> dict[str, bytes]:
    grey = _image((37, 53), np.uint8)
    good = cv2.imencode(".png", grey)[1].tobytes()
    chunks = _split(good)
    at = good.index(b"IDAT") + 4 + 10  # a byte of the compressed data; its chunk CRC no longer matches
    rows = b"".join(b"\0" + row.tobytes() for row in grey)
    return {
        "palette": _pillow(Image.fromarray(grey).convert("P")),
        "RGBA": cv2.imencode(".png", np.dstack([_image((37, 53, 3), np.uint8), grey]))[1].tobytes(),
        "grey+alpha": _pillow(Image.fromarray(grey).convert("LA")),
        "1 bit": _pillow(Image.fromarray(grey).convert("1")),
        "tRNS": _pillow(Image.fromarray(grey), transparency=5),
        "gAMA": _join([chunks[0], (b"gAMA", struct.pack(">I", 45455)), *chunks[1:]]),
        "interlaced": _adam7(_image((37, 53, 3), np.uint8)),
        "interlaced, 1 wide": _adam7(_image((9, 1), np.uint8)),  # as many bytes as not interlaced
        "truncated": good[: len(good) // 2],
        "no IEND": good[:-12],
        "IDAT byte flipped": good[:at] + bytes([good[at] ^ 0x01]) + good[at + 1:],
        "IHDR CRC wrong": good[:29] + bytes([good[29] ^ 0x01]) + good[30:],
        "unknown filter byte": _png(53, 37, 0, b"\5" + rows[1:]),
        "one row too many": _png(53, 37, 0, rows + rows[: 54]),
        "one byte short": _png(53, 37, 0, rows[:-1]),
        "zlib stream cut": _join([chunks[0], (b"IDAT", zlib.compress(rows)[:-6]), chunks[-1]]),
        "data after the zlib stream": _join([chunks[0], (b"IDAT", zlib.compress(rows) + b"\0\0"), chunks[-1]]),
        "IDAT split by another chunk": _join([chunks[0], (b"IDAT", chunks[1][1][:20]), (b"tEXt", b"a\0b"),
                                              (b"IDAT", chunks[1][1][20:]), chunks[-1]]),
        "not a PNG": b"not a PNG file at all",
        "empty": b"",
    }


@pytest.mark.parametrize("case", list(_fallback_cases()))
def test_falls_back_to_opencv(case):
    assert decode_png(_fallback_cases()[case]) is None


def test_frames_decode_fast_fall_back_and_report_bad_files(tmp_path, monkeypatch, caplog):
    """Good frames take the fast path, an interlaced one OpenCV's; damaged or unreadable ones are reported."""
    images = _frames(5, shape=(24, 32, 3))
    cam = _png_camera(tmp_path / "cam0", images, range(5))
    folder = tmp_path / "cam0"
    good = (folder / "frame_000000.png").read_bytes()
    at = good.index(b"IDAT") + 4 + 10
    (folder / "frame_000001.png").write_bytes(good[:at] + bytes([good[at] ^ 0x01]) + good[at + 1:])
    (folder / "frame_000002.png").write_bytes(_adam7(images[2][..., ::-1]))  # RGB on disk, BGR in memory
    (folder / "frame_000003.png").unlink()
    (folder / "frame_000003.png").mkdir()  # listed, but reading it is an OSError
    fast = []

    def spy(data):
        fast.append(decode_png(data))
        return fast[-1]

    monkeypatch.setattr(pipeline.frames, "decode_png", spy)
    with caplog.at_level(logging.WARNING):
        frames = list(open_frames(cam, 0.1))
    assert [f.image is None for f in frames] == [False, True, False, True, False]
    assert frames[1].error == "frame_000001.png: missing, truncated or not a PNG"
    assert frames[3].error == "frame_000003.png: missing, truncated or not a PNG"
    assert "frame 1:" in caplog.text and "frame 3:" in caplog.text
    for k in (0, 2, 4):
        np.testing.assert_array_equal(frames[k].image, images[k])
    assert sum(image is not None for image in fast) == 2  # frames 0 and 4; frame 2 fell back
