"""Robust image loading: every odd file either becomes a plain BGR uint8 picture
or raises :class:`~pipeline.errors.ImageFileError` naming the file and the problem.

- EXIF orientation is applied (a phone photo taken sideways comes out upright);
- 16-bit images are scaled to 8 bits (÷ 257), float images clipped from [0, 1];
- grayscale and palette images become 3-channel, alpha is dropped;
- a truncated JPEG or PNG is refused rather than read with a grey band;
- images over ``max_pixels`` are refused before decoding, from the size in the
  header of every accepted format (JPEG, PNG, BMP, TIFF, WebP: a 3.5 MB TIFF of
  30 000 × 30 000 would take 5 GB); bytes of any other format, or a header whose
  size cannot be read, are refused without decoding;
- only regular files up to :data:`MAX_FILE_BYTES` are read (not ``/dev/zero``).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from .errors import ImageFileError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
MAX_IMAGE_PIXELS = 150_000_000
MAX_FILE_BYTES = 1 << 30
"""No photo a camera takes is larger than a gigabyte."""


def _png_size(data: bytes) -> tuple[int, int] | None:
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        w, h = struct.unpack(">II", data[16:24])
        return w, h
    return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
            i += 1 if marker == 0xFF else 2
            continue
        seg_len = struct.unpack(">H", data[i + 2 : i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        i += 2 + seg_len
    return None


def _bmp_size(data: bytes) -> tuple[int, int] | None:
    if data[:2] != b"BM" or len(data) < 26:
        return None
    w, h = struct.unpack("<ii", data[18:26])
    return abs(w), abs(h)


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    """Width and height of the first image of a TIFF (tags 256 and 257 of IFD 0)."""
    order = {b"II*\x00": "<", b"MM\x00*": ">"}.get(data[:4])
    if order is None or len(data) < 8:
        return None
    try:
        (ifd,) = struct.unpack(order + "I", data[4:8])
        (n,) = struct.unpack(order + "H", data[ifd : ifd + 2])
        size = {}
        for k in range(n):
            tag, typ, _count = struct.unpack(order + "HHI", data[ifd + 2 + 12 * k : ifd + 10 + 12 * k])
            raw = data[ifd + 10 + 12 * k : ifd + 14 + 12 * k]
            if tag in (256, 257):
                size[tag] = struct.unpack(order + ("H" if typ == 3 else "I"), raw[: 2 if typ == 3 else 4])[0]
    except struct.error:
        return None
    return (size[256], size[257]) if 256 in size and 257 in size else None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    if data[:4] != b"RIFF" or data[8:12] != b"WEBP" or len(data) < 30:
        return None
    chunk = data[12:16]
    if chunk == b"VP8X":  # extended: 24-bit canvas width - 1 and height - 1
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return w, h
    if chunk == b"VP8L" and data[20] == 0x2F:  # lossless: 14 + 14 bits
        bits = int.from_bytes(data[21:25], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8 " and data[23:26] == b"\x9d\x01\x2a":  # lossy key frame
        w, h = struct.unpack("<HH", data[26:30])
        return w & 0x3FFF, h & 0x3FFF
    return None


_PROBES = {
    "JPEG": (b"\xff\xd8", _jpeg_size),
    "PNG": (b"\x89PNG", _png_size),
    "BMP": (b"BM", _bmp_size),
    "TIFF": ((b"II*\x00", b"MM\x00*"), _tiff_size),
    "WebP": (b"RIFF", _webp_size),
}


def image_format(data: bytes) -> str | None:
    """The accepted format the bytes start like (JPEG, PNG, BMP, TIFF, WebP), else None."""
    for name, (magic, _) in _PROBES.items():
        if data.startswith(magic):
            return name
    return None


def probe_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from the header of an accepted format without decoding, else None."""
    fmt = image_format(data)
    return None if fmt is None else _PROBES[fmt][1](data)


def _check_complete(data: bytes, path: str) -> None:
    if data[:2] == b"\xff\xd8":
        # The last scan must be followed by an end-of-image marker.
        if data.rfind(b"\xff\xd9") < data.rfind(b"\xff\xda"):
            raise ImageFileError(f"{path}: truncated JPEG (no end-of-image marker after the last scan)")
    elif data[:8] == b"\x89PNG\r\n\x1a\n" and b"IEND" not in data[-64:]:
        raise ImageFileError(f"{path}: truncated PNG (no IEND chunk)")


def to_bgr8(image: np.ndarray) -> np.ndarray:
    """Any decoded image (H, W[, C]) of uint8/uint16/float -> (H, W, 3) uint8 BGR."""
    img = image
    if img.dtype == np.uint16:
        img = (img.astype(np.float32) / 257.0).round().astype(np.uint8)
    elif img.dtype.kind == "f":
        img = (np.clip(np.nan_to_num(img), 0.0, 1.0) * 255.0).round().astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ValueError(f"unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.shape[2] == 1:
        img = cv2.cvtColor(img[:, :, 0], cv2.COLOR_GRAY2BGR)
    return np.ascontiguousarray(img)


def decode_image(data: bytes, *, name: str = "<bytes>", max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Decode image bytes to (H, W, 3) uint8 BGR with EXIF orientation applied."""
    if not data:
        raise ImageFileError(f"{name}: empty file")
    fmt = image_format(data)
    if fmt is None:
        raise ImageFileError(f"{name}: not a readable image (not a JPEG, PNG, BMP, TIFF or WebP file)")
    size = probe_size(data)
    if size is None:
        raise ImageFileError(f"{name}: a {fmt} file whose header gives no image size")
    if size[0] * size[1] > max_pixels:
        raise ImageFileError(
            f"{name}: {size[0]}x{size[1]} is {size[0] * size[1] / 1e6:.0f} MP, over the "
            f"{max_pixels / 1e6:.0f} MP limit"
        )
    _check_complete(data, name)
    buf = np.frombuffer(data, np.uint8)
    # IMREAD_COLOR | IMREAD_ANYDEPTH keeps 16 bits and applies EXIF orientation.
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise ImageFileError(f"{name}: not a readable image (OpenCV could not decode {len(data)} bytes)")
    if img.shape[0] * img.shape[1] > max_pixels:
        raise ImageFileError(
            f"{name}: {img.shape[1]}x{img.shape[0]} is over the {max_pixels / 1e6:.0f} MP limit"
        )
    return to_bgr8(img)


def load_image(path: str | os.PathLike, *, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 BGR (see the module docstring)."""
    p = Path(path)
    try:
        if not p.exists():
            raise ImageFileError(f"failed to read {str(p)!r}: no such file")
        if not p.is_file():
            raise ImageFileError(f"{str(p)!r}: not a regular file (a device, pipe or folder)")
        if p.stat().st_size > MAX_FILE_BYTES:
            raise ImageFileError(f"{str(p)!r}: {p.stat().st_size / 1e9:.1f} GB, over the 1 GB limit")
        data = p.read_bytes()
    except OSError as e:
        raise ImageFileError(f"failed to read {str(p)!r}: {e}") from e
    return decode_image(data, name=str(p), max_pixels=max_pixels)


def exif_capture_time(data: bytes) -> str | None:
    """The EXIF capture time of JPEG bytes as ``YYYY-MM-DDTHH:MM:SS`` (camera local
    time): DateTimeOriginal, else DateTime; None when absent or malformed."""
    import struct

    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data) and data[i] == 0xFF:
        marker, seg_len = data[i + 1], struct.unpack(">H", data[i + 2 : i + 4])[0]
        if marker == 0xE1 and data[i + 4 : i + 10] == b"Exif\x00\x00":
            return _exif_time(data[i + 10 : i + 2 + seg_len])
        if marker in (0xDA, 0xD9):  # start of scan / end: no EXIF before the pixels
            return None
        i += 2 + seg_len
    return None


def _exif_time(tiff: bytes) -> str | None:
    import struct

    if tiff[:2] not in (b"II", b"MM"):
        return None
    end = "<" if tiff[:2] == b"II" else ">"
    try:

        def ifd(offset: int) -> dict[int, tuple[int, int, int]]:
            (n,) = struct.unpack(end + "H", tiff[offset : offset + 2])
            out = {}
            for k in range(min(n, 512)):
                e = offset + 2 + 12 * k
                tag, typ, count = struct.unpack(end + "HHI", tiff[e : e + 8])
                out[tag] = (typ, count, e + 8)
            return out

        def text(entry: tuple[int, int, int]) -> str | None:
            typ, count, at = entry
            if typ != 2 or count < 19:
                return None
            (off,) = struct.unpack(end + "I", tiff[at : at + 4])
            raw = tiff[off : off + 19].decode("ascii")
            d, t = raw.split(" ")
            y, mo, da = (int(v) for v in d.split(":"))
            hh, mi, ss = (int(v) for v in t.split(":"))
            if not (1900 < y < 2200 and 1 <= mo <= 12 and 1 <= da <= 31 and hh < 24 and mi < 60 and ss < 61):
                return None
            return f"{y:04d}-{mo:02d}-{da:02d}T{hh:02d}:{mi:02d}:{ss:02d}"

        (first,) = struct.unpack(end + "I", tiff[4:8])
        ifd0 = ifd(first)
        if 0x8769 in ifd0:
            (exif_off,) = struct.unpack(end + "I", tiff[ifd0[0x8769][2] : ifd0[0x8769][2] + 4])
            exif = ifd(exif_off)
            if 0x9003 in exif and (t := text(exif[0x9003])):
                return t
        if 0x0132 in ifd0:
            return text(ifd0[0x0132])
    except (struct.error, ValueError, UnicodeDecodeError, IndexError):
        return None
    return None


def iter_image_paths(paths: list[str | os.PathLike]) -> list[Path]:
    """Expand files and folders (recursively, sorted) into image paths.  A named
    file is kept whatever its suffix, so that a bad one is reported, not skipped."""
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            out.extend(sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES))
        else:
            out.append(p)
    return out
