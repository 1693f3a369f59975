"""Labeling state of one image: pure functions on frozen values (no UI, no database).

The app's callbacks read the current :class:`ImageState`, call one function here,
store the result, save it and redraw.  Every edit pushes the previous gauges on
the undo stack; undo and redo move snapshots between the stacks (with their
authors and sources, so an undo restores a record as it was).

Clicks fill empty slots only: a placed point moves by a drag, or by selecting it
first (its hotkey, the dropdown or a click on it: ``ImageState.armed``) and then
clicking; a click on a gauge whose five points are placed, with nothing
selected, changes nothing.  A model's proposal keeps its unconfirmed keypoints in
``GaugeDraft.unverified`` until a person confirms them (placing or moving a point
confirms that point; :func:`confirm` all of them).

Keypoint order and meaning follow ``datasets/README.md``: start, mid, end,
center, tip; each row is (x, y, visibility) with visibility 2 visible,
1 occluded, 0 not labelled.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.schema import KEYPOINT_NAMES

N_KPT = len(KEYPOINT_NAMES)
UNDO_LIMIT = 200


def empty_keypoints() -> np.ndarray:
    return np.zeros((N_KPT, 3))


@dataclass(frozen=True)
class GaugeDraft:
    keypoints: np.ndarray = field(default_factory=empty_keypoints)
    """(5, 3): x, y, visibility."""
    instance_id: int | None = None
    gauge_type_id: int | None = None
    source: str = "human"
    """``human``, ``model`` (a pre-label), ``review``, ``import``: as stored."""
    author: str = ""
    """Who made the last change (stamped by the app; not part of equality)."""
    unverified: frozenset[int] = frozenset()
    """Keypoint indices of a model proposal that nobody has confirmed."""
    box: tuple[float, float, float, float] | None = None
    """A box drawn by hand (x0, y0, x1, y1); None: derived from the keypoints."""

    def labelled(self) -> np.ndarray:
        return self.keypoints[:, 2] > 0

    @property
    def complete(self) -> bool:
        return bool(self.labelled().all())

    def with_point(self, k: int, x: float, y: float, v: int) -> GaugeDraft:
        """Point ``k`` set by a person: it counts as confirmed."""
        kp = self.keypoints.copy()
        kp[k] = (x, y, v)
        return replace(self, keypoints=kp, unverified=self.unverified - {k})

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GaugeDraft):
            return NotImplemented
        return (
            np.array_equal(self.keypoints, other.keypoints)
            and self.instance_id == other.instance_id
            and self.gauge_type_id == other.gauge_type_id
            and self.source == other.source
            and self.unverified == other.unverified
            and self.box == other.box
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class ImageState:
    image_id: int
    gauges: tuple[GaugeDraft, ...] = ()
    active: int = -1
    """Index of the gauge being edited (-1: none)."""
    cursor: int = 0
    """Keypoint the next click places (if it is empty, or ``armed``)."""
    armed: bool = False
    """The cursor's point was selected explicitly: the next click moves it even though
    it is placed.  Only a selection arms; an edit disarms."""
    undo_stack: tuple[tuple[tuple[GaugeDraft, ...], int, int], ...] = ()
    redo_stack: tuple[tuple[tuple[GaugeDraft, ...], int, int], ...] = ()

    @property
    def active_gauge(self) -> GaugeDraft | None:
        return self.gauges[self.active] if 0 <= self.active < len(self.gauges) else None


def edit(state: ImageState, gauges: tuple[GaugeDraft, ...], *, active: int, cursor: int) -> ImageState:
    """Replace the gauges (one undoable edit); unchanged input returns ``state`` itself."""
    if gauges == state.gauges and active == state.active and cursor == state.cursor:
        return state
    undo = (*state.undo_stack, (state.gauges, state.active, state.cursor))[-UNDO_LIMIT:]
    return replace(
        state, gauges=gauges, active=active, cursor=cursor, armed=False, undo_stack=undo, redo_stack=()
    )


def next_cursor(gauge: GaugeDraft, after: int) -> int:
    """The next keypoint slot after ``after`` that is not labelled, wrapping; if all are
    labelled, simply the next slot."""
    for step in range(1, N_KPT + 1):
        k = (after + step) % N_KPT
        if not gauge.labelled()[k]:
            return k
    return (after + 1) % N_KPT


def new_gauge(state: ImageState, *, gauge_type_id: int | None = None) -> ImageState:
    gauges = (*state.gauges, GaugeDraft(gauge_type_id=gauge_type_id))
    return edit(state, gauges, active=len(gauges) - 1, cursor=0)


def place(state: ImageState, x: float, y: float, *, gauge_type_id: int | None = None) -> ImageState:
    """A click at (x, y): put the cursor's keypoint there, visible, and move the cursor
    to the next empty slot.  With no active gauge a new one (of ``gauge_type_id``) is
    started with the cursor's keypoint.  A placed point is moved only when it was
    selected (``armed``); otherwise the click fills the next empty slot, and on a
    gauge with all five points placed it changes nothing (``state`` is returned)."""
    g = state.active_gauge
    if g is None:
        g2 = GaugeDraft(gauge_type_id=gauge_type_id).with_point(state.cursor, x, y, 2)
        return edit(
            state, (*state.gauges, g2), active=len(state.gauges), cursor=next_cursor(g2, state.cursor)
        )
    k = state.cursor
    if g.labelled()[k] and not state.armed:
        empty = [j for j in range(N_KPT) if not g.labelled()[j]]
        if not empty:
            return state
        k = next_cursor(g, k)
    v = int(g.keypoints[k, 2]) if g.labelled()[k] else 2
    g2 = g.with_point(k, x, y, v)
    gauges = tuple(g2 if i == state.active else gg for i, gg in enumerate(state.gauges))
    return edit(state, gauges, active=state.active, cursor=next_cursor(g2, k))


def move(state: ImageState, gauge: int, k: int, x: float, y: float) -> ImageState:
    """Drag keypoint ``k`` of gauge ``gauge`` to (x, y), keeping its visibility (a point
    not labelled becomes visible)."""
    g = state.gauges[gauge]
    v = int(g.keypoints[k, 2]) or 2
    gauges = tuple(g.with_point(k, x, y, v) if i == gauge else gg for i, gg in enumerate(state.gauges))
    return edit(state, gauges, active=gauge, cursor=state.cursor)


def set_visibility(state: ImageState, k: int, v: int) -> ImageState:
    """Set keypoint ``k`` of the active gauge to visible (2), occluded (1) or not labelled (0)."""
    if v not in (0, 1, 2):
        raise ValueError(f"visibility must be 0, 1 or 2, got {v}")
    g = state.active_gauge
    if g is None:
        return state
    x, y = g.keypoints[k, :2] if v else (0.0, 0.0)
    gauges = tuple(g.with_point(k, x, y, v) if i == state.active else gg for i, gg in enumerate(state.gauges))
    return edit(state, gauges, active=state.active, cursor=k if v == 0 else state.cursor)


def delete_point(state: ImageState, k: int) -> ImageState:
    return set_visibility(state, k, 0)


def delete_gauge(state: ImageState, gauge: int) -> ImageState:
    gauges = tuple(g for i, g in enumerate(state.gauges) if i != gauge)
    active = min(state.active, len(gauges) - 1) if gauges else -1
    return edit(state, gauges, active=active, cursor=0)


def select(state: ImageState, gauge: int, k: int | None = None) -> ImageState:
    """Make ``gauge`` active and put the cursor on ``k`` (or its first missing point);
    a placed ``k`` is armed: the next click moves it.  Not an edit, so not on the
    undo stack."""
    g = state.gauges[gauge]
    cursor = k if k is not None else next_cursor(g, N_KPT - 1)
    armed = k is not None and bool(g.labelled()[k])
    return replace(state, active=gauge, cursor=cursor, armed=armed)


def set_cursor(state: ImageState, k: int) -> ImageState:
    """Choose the keypoint the next click places; choosing a placed one arms it (the
    next click moves it)."""
    if not 0 <= k < N_KPT:
        raise ValueError(f"keypoint index must be 0..{N_KPT - 1}, got {k}")
    g = state.active_gauge
    return replace(state, cursor=k, armed=g is not None and bool(g.labelled()[k]))


def confirm(state: ImageState) -> ImageState:
    """A person confirms every keypoint of the active gauge (a model proposal becomes a
    verified label; one undoable edit).  No unconfirmed points: ``state`` itself."""
    g = state.active_gauge
    if g is None or not g.unverified:
        return state
    gauges = tuple(
        replace(g, unverified=frozenset()) if i == state.active else gg for i, gg in enumerate(state.gauges)
    )
    return edit(state, gauges, active=state.active, cursor=state.cursor)


def copy_previous(state: ImageState, previous: tuple[GaugeDraft, ...]) -> ImageState:
    """Replace this image's gauges by copies of another image's (new instances)."""
    gauges = tuple(
        GaugeDraft(keypoints=g.keypoints.copy(), gauge_type_id=g.gauge_type_id, unverified=g.unverified)
        for g in previous
    )
    return edit(state, gauges, active=0 if gauges else -1, cursor=N_KPT - 1)


def _step(state: ImageState, *, back: bool) -> ImageState:
    """Move one snapshot from the undo stack to the redo stack (``back``) or the reverse."""
    src, dst = ("undo_stack", "redo_stack") if back else ("redo_stack", "undo_stack")
    stack = getattr(state, src)
    if not stack:
        return state
    gauges, active, cursor = stack[-1]
    current = (state.gauges, state.active, state.cursor)
    return replace(
        state,
        gauges=gauges,
        active=active,
        cursor=cursor,
        armed=False,
        **{src: stack[:-1], dst: (*getattr(state, dst), current)},
    )


def undo(state: ImageState) -> ImageState:
    return _step(state, back=True)


def redo(state: ImageState) -> ImageState:
    return _step(state, back=False)


def nearest_point(state: ImageState, x: float, y: float, *, radius: float) -> tuple[int, int] | None:
    """(gauge, keypoint) of the labelled point nearest (x, y) within ``radius`` pixels."""
    best, best_d = None, radius
    for i, g in enumerate(state.gauges):
        for k in range(N_KPT):
            if g.keypoints[k, 2] > 0:
                d = float(np.hypot(g.keypoints[k, 0] - x, g.keypoints[k, 1] - y))
                if d <= best_d:
                    best, best_d = (i, k), d
    return best


def with_instance_ids(state: ImageState, ids: list[int | None]) -> ImageState:
    """Record the database ids the gauges were saved under (not an edit)."""
    gauges = tuple(replace(g, instance_id=i) for g, i in zip(state.gauges, ids, strict=True))
    return replace(state, gauges=gauges)


def stamp_author(state: ImageState, before: ImageState, author: str) -> ImageState:
    """``state`` with ``author`` on every gauge that differs from its copy in
    ``before`` (or is new): who made an edit (not an edit itself)."""
    old = {g.instance_id: g for g in before.gauges if g.instance_id is not None}
    gauges = tuple(
        g if (g.instance_id in old and old[g.instance_id] == g) else replace(g, author=author)
        for g in state.gauges
    )
    return replace(state, gauges=gauges)


def renumber_instance(state: ImageState, old_id: int, new_id: int) -> ImageState:
    """Replace instance id ``old_id`` by ``new_id`` in the gauges and both stacks (a
    gauge restored by undo after its row was deleted is stored under a new id)."""

    def fix(gauges: tuple[GaugeDraft, ...]) -> tuple[GaugeDraft, ...]:
        return tuple(replace(g, instance_id=new_id) if g.instance_id == old_id else g for g in gauges)

    def fix_stack(stack):
        return tuple((fix(g), a, c) for g, a, c in stack)

    return replace(
        state,
        gauges=fix(state.gauges),
        undo_stack=fix_stack(state.undo_stack),
        redo_stack=fix_stack(state.redo_stack),
    )


def set_box(state: ImageState, box: tuple[float, float, float, float] | None) -> ImageState:
    """The active gauge's box drawn by hand (x0, y0, x1, y1, pixels, any corner order), or
    None to derive it from the keypoints again; one undoable edit.  No active gauge:
    unchanged."""
    g = state.active_gauge
    if g is None:
        return state
    if box is not None:
        x0, y0, x1, y1 = (float(v) for v in box)
        box = (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))
    gauges = tuple(replace(gg, box=box) if i == state.active else gg for i, gg in enumerate(state.gauges))
    return edit(state, gauges, active=state.active, cursor=state.cursor)
