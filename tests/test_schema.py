import math

import numpy as np
import pytest
from pydantic import ValidationError

from pipeline.schema import (
    KEYPOINT_NAMES,
    DialLayout,
    Direction,
    GaugeSpec,
    Keypoint,
    Skeleton,
    Tick,
    Visibility,
)


def test_skeleton_roundtrip_array_and_dict():
    xy = np.arange(10, dtype=float).reshape(5, 2)
    sk = Skeleton.from_xy(xy, confidence=[0.9] * 5)
    assert np.array_equal(sk.xy(), xy)
    assert list(sk.as_dict()) == list(KEYPOINT_NAMES)
    assert Skeleton.from_dict(sk.as_dict()).xy().tolist() == xy.tolist()


def test_skeleton_from_dict_missing_point_is_not_labelled():
    sk = Skeleton.from_dict({"start": [1, 2], "end": [3, 4], "center": [5, 6], "tip": [7, 8, 1]})
    assert sk.mid.visibility == Visibility.NOT_LABELLED and math.isnan(sk.mid.x)
    assert sk.tip.visibility == Visibility.OCCLUDED


def test_skeleton_from_dict_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown keypoint names"):
        Skeleton.from_dict({"pointer": [1, 2]})


def test_models_are_frozen_and_forbid_extra():
    kp = Keypoint(x=1, y=2)
    with pytest.raises(ValidationError):
        kp.x = 3  # type: ignore[misc]
    with pytest.raises(ValidationError, match="extra"):
        Keypoint(x=1, y=2, z=3)


def test_layout_symmetric_and_direction():
    cw = DialLayout.symmetric(270)
    assert (cw.start_deg, cw.mid_deg, cw.end_deg) == (-135, 0, 135)
    assert cw.direction == Direction.CLOCKWISE and cw.sweep_deg == pytest.approx(270)
    ccw = DialLayout.symmetric(90, "counter-clockwise")
    assert ccw.direction == Direction.COUNTER_CLOCKWISE and ccw.sweep_deg == pytest.approx(90)
    # A 300° sweep crossing twelve o'clock from the other side.
    wrap = DialLayout(start_deg=120, mid_deg=270, end_deg=60)
    assert wrap.direction == Direction.CLOCKWISE and wrap.sweep_deg == pytest.approx(300)


def test_layout_validation_names_fields():
    with pytest.raises(ValidationError, match="start_deg and mid_deg"):
        DialLayout(start_deg=10, mid_deg=10.5, end_deg=100)
    with pytest.raises(ValidationError, match="end_deg"):
        DialLayout(start_deg=0, mid_deg=10, end_deg=400)


def test_spec_min_less_than_max():
    with pytest.raises(ValidationError, match="min_value must be < max_value"):
        GaugeSpec(min_value=5, max_value=5)
    with pytest.raises(ValidationError, match="max_value"):
        GaugeSpec(min_value=0, max_value=float("inf"))


def test_spec_direction_must_match_layout():
    with pytest.raises(ValidationError, match="direction"):
        GaugeSpec(direction="counter-clockwise", layout=DialLayout.symmetric(270))


def test_spec_ticks_monotonic_and_table():
    spec = GaugeSpec(min_value=0, max_value=10, ticks=[Tick(position=0.5, value=2)])
    assert spec.tick_table().tolist() == [[0, 0], [0.5, 2], [1, 10]]
    with pytest.raises(ValidationError, match="ticks: values must increase"):
        GaugeSpec(min_value=0, max_value=10, ticks=[Tick(position=0.2, value=5), Tick(position=0.4, value=3)])
    with pytest.raises(ValidationError, match="ticks: positions must be strictly increasing"):
        GaugeSpec(min_value=0, max_value=10, ticks=[Tick(position=0.4, value=3), Tick(position=0.4, value=5)])
    with pytest.raises(ValidationError, match="position"):
        Tick(position=1.5, value=0)
