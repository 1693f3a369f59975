"""Labeling state transitions, without a browser."""

import numpy as np
import pytest

from labeler.state import (
    GaugeDraft,
    ImageState,
    copy_previous,
    delete_gauge,
    delete_point,
    move,
    nearest_point,
    new_gauge,
    place,
    redo,
    select,
    set_cursor,
    set_visibility,
    undo,
)

CLICKS = [(10.0, 50.0), (30.0, 10.0), (50.0, 50.0), (30.0, 30.0), (40.0, 20.0)]


def five_clicks(state: ImageState) -> ImageState:
    for x, y in CLICKS:
        state = place(state, x, y)
    return state


def test_clicks_place_points_in_order_and_advance():
    s = five_clicks(ImageState(image_id=1))
    assert len(s.gauges) == 1 and s.active == 0
    assert s.gauges[0].keypoints.tolist() == [[x, y, 2] for x, y in CLICKS]
    assert len(s.undo_stack) == 5


def test_cursor_skips_labelled_points_and_wraps():
    s = place(ImageState(image_id=1), 1, 1)
    s = set_cursor(s, 3)
    s = place(s, 2, 2)  # center
    assert s.cursor == 4
    s = place(s, 3, 3)  # tip -> wraps to the first missing: mid
    assert s.cursor == 1


def test_move_keeps_visibility_and_undo_redo_round_trip():
    s = five_clicks(ImageState(image_id=1))
    s = set_visibility(s, 4, 1)
    s = move(s, 0, 4, 41.5, 21.25)
    assert s.gauges[0].keypoints[4].tolist() == [41.5, 21.25, 1]
    moved = s.gauges
    s = undo(s)
    assert s.gauges[0].keypoints[4].tolist() == [40.0, 20.0, 1]
    s = redo(s)
    assert s.gauges == moved
    assert redo(s) is s  # nothing to redo
    for _ in range(20):
        s = undo(s)
    assert s.gauges == () and undo(s) is s


def test_an_edit_after_undo_clears_redo():
    s = five_clicks(ImageState(image_id=1))
    s = undo(s)
    s = place(s, 1, 2)
    assert s.redo_stack == ()


def test_visibility_and_delete_point():
    s = five_clicks(ImageState(image_id=1))
    s = delete_point(s, 1)
    assert s.gauges[0].keypoints[1].tolist() == [0, 0, 0] and s.cursor == 1
    s = place(s, 31, 11)
    assert s.gauges[0].keypoints[1].tolist() == [31, 11, 2]
    with pytest.raises(ValueError, match="visibility"):
        set_visibility(s, 0, 3)


def test_several_gauges_select_and_delete():
    s = five_clicks(ImageState(image_id=1))
    s = new_gauge(s)
    s = five_clicks(s)
    assert len(s.gauges) == 2 and s.active == 1
    s = select(s, 0, 2)
    assert s.active == 0 and s.cursor == 2 and len(s.undo_stack) == 11  # select is not an edit
    s = delete_gauge(s, 0)
    assert len(s.gauges) == 1 and s.active == 0
    assert undo(s).gauges[0] == s.undo_stack[-1][0][0]


def test_copy_previous_makes_new_instances():
    prev = five_clicks(ImageState(image_id=1))
    prev_gauges = (GaugeDraft(keypoints=prev.gauges[0].keypoints, instance_id=7, gauge_type_id=3),)
    s = copy_previous(ImageState(image_id=2), prev_gauges)
    assert s.gauges[0].instance_id is None and s.gauges[0].gauge_type_id == 3
    assert np.array_equal(s.gauges[0].keypoints, prev.gauges[0].keypoints)
    assert s.gauges[0].keypoints is not prev.gauges[0].keypoints


def test_nearest_point_for_dragging():
    s = five_clicks(ImageState(image_id=1))
    assert nearest_point(s, 31, 29, radius=5) == (0, 3)
    assert nearest_point(s, 200, 200, radius=5) is None


def test_first_click_places_the_chosen_slot():
    """Pressing 4 (center) on an image with no gauge, then clicking, places center."""
    s = set_cursor(ImageState(image_id=1), 3)
    s = place(s, 7.0, 8.0, gauge_type_id=5)
    (g,) = s.gauges
    assert g.labelled().tolist() == [False, False, False, True, False]
    assert g.keypoints[3].tolist() == [7.0, 8.0, 2] and g.gauge_type_id == 5
    assert s.cursor == 4


def test_a_click_never_moves_a_placed_point_unless_it_was_selected():
    s = five_clicks(ImageState(image_id=1))
    assert place(s, 99.0, 99.0) is s  # all five placed, nothing selected: no change
    s2 = set_cursor(s, 0)  # explicit selection of a placed point arms it
    assert s2.armed
    s2 = place(s2, 11.0, 51.0)
    assert s2.gauges[0].keypoints[0].tolist() == [11.0, 51.0, 2] and not s2.armed
    assert place(s2, 99.0, 99.0) is s2  # the selection was for one click
    s3 = select(s, 0, 4)  # a click on the tip's marker selects it
    s3 = place(s3, 41.0, 21.0)
    assert s3.gauges[0].keypoints[4, :2].tolist() == [41.0, 21.0]
    assert np.array_equal(s3.gauges[0].keypoints[:4], s.gauges[0].keypoints[:4])


def test_a_click_on_a_placed_unselected_slot_fills_the_next_empty_one():
    g = GaugeDraft().with_point(0, 1, 1, 2).with_point(1, 2, 2, 2)
    s = ImageState(image_id=1, gauges=(g,), active=0, cursor=1)  # e.g. after an undo
    s = place(s, 3, 3)
    assert s.gauges[0].keypoints[:3].tolist() == [[1, 1, 2], [2, 2, 2], [3, 3, 2]]
    assert s.cursor == 3


def test_model_proposals_are_confirmed_point_by_point_or_at_once():
    from labeler.state import confirm

    prop = GaugeDraft(
        keypoints=np.column_stack([np.array(CLICKS), np.full(5, 2.0)]),
        source="model",
        unverified=frozenset(range(5)),
    )
    s = ImageState(image_id=1, gauges=(prop,), active=0)
    s = move(s, 0, 4, 41.0, 21.0)  # a moved point is confirmed
    assert s.gauges[0].unverified == frozenset({0, 1, 2, 3})
    s = confirm(s)
    assert s.gauges[0].unverified == frozenset() and s.gauges[0].source == "model"
    assert confirm(s) is s
    s = undo(s)
    assert s.gauges[0].unverified == frozenset({0, 1, 2, 3})
