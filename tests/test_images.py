import struct

import cv2
import numpy as np
import pytest

from pipeline.errors import ImageFileError
from pipeline.images import decode_image, iter_image_paths, load_image, probe_size


def _jpeg(img, quality=90):
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()


def with_exif_orientation(jpg: bytes, orientation: int) -> bytes:
    """Insert an APP1 Exif segment holding only the orientation tag."""
    ifd = struct.pack("<H", 1) + struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack("<I", 0)
    app1 = b"Exif\x00\x00" + b"II*\x00" + struct.pack("<I", 8) + ifd
    return jpg[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + jpg[2:]


HALF = np.zeros((40, 80, 3), np.uint8)
HALF[:, :40] = 255  # left half white


@pytest.mark.parametrize(
    "orientation, shape, top_left_white",
    [(1, (40, 80, 3), True), (6, (80, 40, 3), True), (3, (40, 80, 3), False), (8, (80, 40, 3), False)],
)
def test_exif_orientation_applied(orientation, shape, top_left_white):
    img = decode_image(with_exif_orientation(_jpeg(HALF), orientation))
    assert img.shape == shape
    assert (img[2, 2].mean() > 128) == top_left_white


def test_sixteen_bit_and_grayscale_and_alpha(tmp_path):
    g16 = np.full((10, 12), 40000, np.uint16)
    p = tmp_path / "g16.png"
    cv2.imwrite(str(p), g16)
    img = load_image(p)
    assert img.dtype == np.uint8 and img.shape == (10, 12, 3) and img[0, 0, 0] == round(40000 / 257)
    rgba = np.zeros((5, 5, 4), np.uint8)
    rgba[..., 1] = 200
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    assert load_image(tmp_path / "a.png").shape == (5, 5, 3)


def test_truncated_files_are_refused(tmp_path):
    noise = np.random.default_rng(0).integers(0, 255, (200, 200, 3), np.uint8)
    jpg = _jpeg(noise)
    with pytest.raises(ImageFileError, match="truncated JPEG"):
        decode_image(jpg[: int(len(jpg) * 0.9)], name="cut.jpg")
    png = cv2.imencode(".png", noise)[1].tobytes()
    with pytest.raises(ImageFileError, match="truncated PNG"):
        decode_image(png[:-30])


def test_not_an_image_missing_and_empty(tmp_path):
    (tmp_path / "notes.jpg").write_text("hello")
    with pytest.raises(ImageFileError, match="not a readable image"):
        load_image(tmp_path / "notes.jpg")
    with pytest.raises(ImageFileError, match="failed to read"):
        load_image(tmp_path / "nope.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ImageFileError, match="empty file"):
        load_image(tmp_path / "empty.png")


def test_huge_image_refused_before_decoding():
    # A PNG header claiming 40000 x 40000 pixels: refused from the header alone.
    header = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 40000, 40000)
    assert probe_size(header + b"\x08\x02\x00\x00\x00") == (40000, 40000)
    with pytest.raises(ImageFileError, match="MP limit"):
        decode_image(header + b"\x08\x02\x00\x00\x00" + b"\x00" * 64)
    assert probe_size(_jpeg(HALF)) == (80, 40)


def test_iter_image_paths(tmp_path):
    (tmp_path / "sub").mkdir()
    for n in ("b.png", "a.jpg", "sub/c.JPG", "readme.txt"):
        (tmp_path / n).write_bytes(b"x")
    found = iter_image_paths([tmp_path])
    assert [p.name for p in found] == ["a.jpg", "b.png", "c.JPG"]
    assert iter_image_paths([tmp_path / "readme.txt"]) == [tmp_path / "readme.txt"]


def _jpeg_with_exif(tags_ifd0: dict, tags_exif: dict, *, big_endian: bool = False) -> bytes:
    """A small real JPEG with an EXIF block holding ASCII tags (built by hand)."""
    end = ">" if big_endian else "<"
    jpg = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))[1].tobytes()

    def ifd_bytes(tags: dict, base: int, extra: list) -> bytes:
        n = len(tags)
        data_at = base + 2 + 12 * n + 4
        out = struct.pack(end + "H", n)
        blobs = b""
        for tag, value in sorted(tags.items()):
            if isinstance(value, int):  # a pointer (LONG)
                out += struct.pack(end + "HHII", tag, 4, 1, value)
            else:
                raw = value.encode() + b"\x00"
                out += struct.pack(end + "HHII", tag, 2, len(raw), data_at + len(blobs))
                blobs += raw
        return out + struct.pack(end + "I", 0) + blobs

    header = (b"MM" if big_endian else b"II") + struct.pack(end + "HI", 42, 8)
    ifd0_tags = dict(tags_ifd0)
    if tags_exif:
        ifd0_tags[0x8769] = 0  # patched below
        size0 = len(ifd_bytes(ifd0_tags, 8, []))
        ifd0_tags[0x8769] = 8 + size0
    ifd0 = ifd_bytes(ifd0_tags, 8, [])
    exif = ifd_bytes(tags_exif, 8 + len(ifd0), []) if tags_exif else b""
    tiff = header + ifd0 + exif
    app1 = b"\xff\xe1" + struct.pack(">H", len(tiff) + 8) + b"Exif\x00\x00" + tiff
    return jpg[:2] + app1 + jpg[2:]


@pytest.mark.parametrize("big_endian", [False, True])
def test_exif_capture_time(big_endian):
    from pipeline.images import decode_image, exif_capture_time

    both = _jpeg_with_exif(
        {0x0132: "2026:01:02 03:04:05"}, {0x9003: "2025:12:24 18:30:00"}, big_endian=big_endian
    )
    assert exif_capture_time(both) == "2025-12-24T18:30:00"  # DateTimeOriginal wins
    assert decode_image(both).shape == (8, 8, 3)  # still a readable image
    only0 = _jpeg_with_exif({0x0132: "2026:01:02 03:04:05"}, {}, big_endian=big_endian)
    assert exif_capture_time(only0) == "2026-01-02T03:04:05"
    bad = _jpeg_with_exif({0x0132: "2026:13:40 99:04:05"}, {}, big_endian=big_endian)
    assert exif_capture_time(bad) is None
    assert exif_capture_time(both[:40]) is None  # truncated: no time, no exception
    assert exif_capture_time(b"\x89PNG\r\n") is None


def test_import_keeps_the_capture_time_and_history_uses_it(tmp_path):
    from datasets.history import history
    from datasets.patrol import store_reading
    from datasets.store import Workspace
    from pipeline.schema import Reason, unavailable

    (tmp_path / "a.jpg").write_bytes(_jpeg_with_exif({}, {0x9003: "2025:12:24 18:30:00"}))
    cv2.imwrite(str(tmp_path / "b.jpg"), np.full((8, 8, 3), 60, np.uint8))
    with Workspace(tmp_path / "ws") as ws:
        ws.import_images([tmp_path / "a.jpg", tmp_path / "b.jpg"])
        for im in ws.images():
            store_reading(ws, im.id, unavailable(Reason.NO_GAUGE, "none"), source="test")
        rows = {r["time_source"]: r for r in history(ws)}
        assert set(rows) == {"exif", "import"}
        assert rows["exif"]["time"] == "2025-12-24T18:30:00"


def _tiff_header(w: int, h: int) -> bytes:
    """A little-endian TIFF whose first IFD says w x h (and nothing else)."""
    entries = [(256, 4, 1, w), (257, 4, 1, h)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + b"\0" * 4
    return b"II*\x00" + struct.pack("<I", 8) + ifd


def _webp_vp8x_header(w: int, h: int) -> bytes:
    body = b"WEBP" + b"VP8X" + struct.pack("<I", 10) + b"\0" * 4 + (w - 1).to_bytes(3, "little")
    body += (h - 1).to_bytes(3, "little")
    return b"RIFF" + struct.pack("<I", len(body)) + body


@pytest.mark.parametrize("header", [_tiff_header(30000, 30000), _webp_vp8x_header(30000, 30000)])
def test_tiff_and_webp_bombs_are_refused_from_the_header(header):
    """Issue 21.10: a 3.5 MB TIFF of 30000 x 30000 took 5.4 GB and 17 s before being refused."""
    assert probe_size(header) == (30000, 30000)
    with pytest.raises(ImageFileError, match="MP limit"):
        decode_image(header + b"\0" * 4096)


@pytest.mark.parametrize("ext", [".tif", ".webp", ".bmp"])
def test_every_accepted_format_reads_its_size_from_the_header(ext):
    ok, buf = cv2.imencode(ext, np.zeros((77, 123, 3), np.uint8))
    assert ok and probe_size(buf.tobytes()) == (123, 77)
    assert decode_image(buf.tobytes()).shape == (77, 123, 3)


def test_devices_and_unknown_formats_are_refused(tmp_path):
    with pytest.raises(ImageFileError, match="not a regular file"):
        load_image("/dev/zero")
    with pytest.raises(ImageFileError, match="not a regular file"):
        load_image(tmp_path)
    _, buf = cv2.imencode(".ppm", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ImageFileError, match="not a readable image"):
        decode_image(buf.tobytes())
