import numpy as np
import pytest

from pipeline.schema import Direction, GaugeSpec, Tick
from pipeline.value import position_to_value, scale_position, value_to_position


def test_linear_clockwise_270():
    sp = scale_position(225, 0, 135, 0)
    assert sp.direction == Direction.CLOCKWISE and sp.sweep_deg == pytest.approx(270)
    assert sp.position == pytest.approx(0.5)
    assert scale_position(225, 0, 135, 225).position == pytest.approx(0.0)
    assert scale_position(225, 0, 135, 135).position == pytest.approx(1.0)


def test_counter_clockwise():
    sp = scale_position(135, 0, 225, 90)
    assert sp.direction == Direction.COUNTER_CLOCKWISE
    assert sp.position == pytest.approx(45 / 270)


def test_wrap_around_sweep_crossing_twelve():
    # 300° sweep from 4 o'clock clockwise round to 2 o'clock, mid at 9 o'clock.
    assert scale_position(120, 270, 60, 0).position == pytest.approx(240 / 300)
    assert scale_position(120, 270, 60, 119).position < 0


def test_narrow_sweep_mid_decides_arc():
    # 90° panel-meter: start -45, end 45; mid at 0 picks the short arc.
    assert scale_position(-45, 0, 45, 0).position == pytest.approx(0.5)
    assert scale_position(-45, 0, 45, 0).sweep_deg == pytest.approx(90)
    # Same marks, mid at 180: the long arc is the scale.
    sp = scale_position(-45, 180, 45, 180)
    assert sp.sweep_deg == pytest.approx(270) and sp.direction == Direction.COUNTER_CLOCKWISE


def test_off_arc_positions_are_signed():
    assert scale_position(225, 0, 135, 140).position == pytest.approx(1 + 5 / 270)
    assert scale_position(225, 0, 135, 220).position == pytest.approx(-5 / 270)


def test_linear_and_tick_interpolation():
    lin = GaugeSpec(min_value=-1, max_value=9)
    assert position_to_value(0.3, lin) == pytest.approx(2.0)
    ticks = GaugeSpec(
        min_value=0,
        max_value=100,
        ticks=[Tick(position=0.25, value=5), Tick(position=0.5, value=20), Tick(position=0.75, value=50)],
    )
    assert position_to_value(0.125, ticks) == pytest.approx(2.5)
    assert position_to_value(0.625, ticks) == pytest.approx(35)
    assert position_to_value(1.0, ticks) == pytest.approx(100)
    p = np.linspace(0, 1, 11)
    assert np.allclose(value_to_position(position_to_value(p, ticks), ticks), p)
    assert position_to_value(1.1, lin) == pytest.approx(10.0)
