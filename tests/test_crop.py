"""Crop geometry of the second stage: exact crop ↔ image maps, pixels where the map
says, and bad boxes (at the edge, tiny, larger than the image, not finite)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from pipeline.crop import CROP_FILL, crop_affine, crop_pixels, crop_to_image_xy, image_to_crop_xy
from pipeline.errors import GeometryError

finite = hs.floats(-2000, 2000, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    x0=finite,
    y0=finite,
    w=hs.floats(4.0, 3000.0),
    h=hs.floats(4.0, 3000.0),
    rot=hs.floats(-180, 180),
    scale=hs.floats(0.5, 2.0),
    sx=hs.floats(-0.3, 0.3),
    sy=hs.floats(-0.3, 0.3),
    size=hs.sampled_from([64, 192, 256]),
)
def test_crop_and_image_coordinates_invert_exactly(x0, y0, w, h, rot, scale, sx, sy, size):
    box = np.array([x0, y0, x0 + w, y0 + h])
    A = crop_affine(box, size_px=size, margin=0.25, rotation_deg=rot, scale=scale, shift_xy=(sx, sy))
    pts = np.random.default_rng(0).uniform([x0, y0], [x0 + w, y0 + h], (7, 2))
    back = crop_to_image_xy(A, image_to_crop_xy(A, pts))
    assert np.abs(back - pts).max() < 1e-6


def test_the_box_fills_the_crop_edge_to_edge_with_no_margin():
    """Pixel centres at integers: the box's edges are the crop's outer pixel edges."""
    box = np.array([100.0, 50.0, 300.0, 250.0])
    A = crop_affine(box, size_px=192, margin=0.0)
    corners = image_to_crop_xy(A, np.array([[100.0, 50.0], [300.0, 250.0], [200.0, 150.0]]))
    np.testing.assert_allclose(corners, [[-0.5, -0.5], [191.5, 191.5], [95.5, 95.5]], atol=1e-9)
    # A margin of 0.25 keeps a quarter of the box's side on each side.
    A = crop_affine(box, size_px=192, margin=0.25)
    np.testing.assert_allclose(image_to_crop_xy(A, np.array([[100.0, 50.0]])), [[31.5, 31.5]], atol=1e-9)


@pytest.mark.parametrize("side", [40, 400, 3000])  # upsampled, about 1:2, shrunk 15 ×
def test_pixels_land_where_the_map_puts_them(side):
    img = np.zeros((max(600, side + 200), max(800, side + 200), 3), np.uint8)
    u, v = 100 + 0.37 * side, 100 + 0.61 * side
    r = max(1, side // 60)
    yy, xx = np.mgrid[: img.shape[0], : img.shape[1]]
    dot = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
    img[dot] = 255
    u, v = xx[dot].mean(), yy[dot].mean()  # the rasterised dot's own centre
    box = np.array([100.0, 100.0, 100.0 + side, 100.0 + side])
    A = crop_affine(box, size_px=192, margin=0.25, rotation_deg=20.0)
    crop = np.clip(crop_pixels(img, A, 192).astype(float)[..., 0] - CROP_FILL[0], 0, None)  # the dot only
    ys, xs = np.mgrid[:192, :192]
    found = np.array([(crop * xs).sum(), (crop * ys).sum()]) / crop.sum()
    expected = image_to_crop_xy(A, np.array([[u, v]]))[0]
    assert np.abs(found - expected).max() < 0.6, (found, expected)


def test_a_box_at_the_image_edge_or_larger_than_the_image_is_cropped_with_fill():
    img = np.full((100, 120, 3), 200, np.uint8)
    for box in ([-30.0, -20.0, 40.0, 50.0], [-50.0, -50.0, 500.0, 400.0]):
        A = crop_affine(np.array(box), size_px=64, margin=0.25)
        crop = crop_pixels(img, A, 64)
        assert crop.shape == (64, 64, 3)
        assert tuple(crop[0, 0]) == CROP_FILL and (crop == 200).all(axis=2).any()


def test_a_shrunk_crop_reads_only_the_part_under_it_and_matches_the_whole_image():
    # The area filter runs on the crop's footprint only; away from its edges the
    # crop is the one the whole image shrunk would give (a smooth image: equal to
    # within the resampling phase), and a crop wholly outside the image is all fill.
    yy, xx = np.mgrid[:960, :1280]
    img = np.dstack([(127 + 100 * np.sin(xx / 40.0) * np.cos(yy / 55.0)).astype(np.uint8)] * 3)
    A = crop_affine(np.array([300.0, 200.0, 1100.0, 1000.0]), size_px=192, margin=0.25, rotation_deg=10)
    k = np.sqrt(abs(np.linalg.det(A[:, :2])))
    small = cv2.resize(img, (round(1280 * 2 * k), round(960 * 2 * k)), interpolation=cv2.INTER_AREA)
    fx, fy = small.shape[1] / 1280, small.shape[0] / 960
    to_image = np.array([[1 / fx, 0, 0.5 / fx - 0.5], [0, 1 / fy, 0.5 / fy - 0.5], [0, 0, 1.0]])
    whole = cv2.warpAffine(small, A @ to_image, (192, 192), flags=cv2.INTER_LINEAR, borderValue=CROP_FILL)
    diff = np.abs(crop_pixels(img, A, 192).astype(int) - whole.astype(int))
    assert diff.mean() < 1.0 and diff.max() <= 4
    away = crop_affine(np.array([5000.0, 5000.0, 6000.0, 6000.0]), size_px=192, margin=0.25)
    assert (crop_pixels(img, away, 192) == CROP_FILL).all()


@pytest.mark.parametrize(
    "box",
    [[10, 10, 12, 12], [10, 10, 10, 50], [50, 50, 40, 60], [0, 0, np.nan, 10], [0, 0, np.inf, 10]],
)
def test_degenerate_boxes_are_refused(box):
    with pytest.raises(GeometryError, match="box"):
        crop_affine(np.array(box, float), size_px=192, margin=0.25)


def test_a_detector_file_is_not_taken_for_a_crop_model(tmp_path):
    from pipeline.config import DEFAULT_MODEL
    from pipeline.detector import CropKeypointModel
    from pipeline.errors import ModelFileError

    with pytest.raises(ModelFileError, match="not a crop keypoint model"):
        CropKeypointModel(DEFAULT_MODEL)
    with pytest.raises(ModelFileError, match="not found"):
        CropKeypointModel(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(ModelFileError, match="not a loadable"):
        CropKeypointModel(tmp_path / "junk.onnx")
