"""From a five-keypoint skeleton to a validated, rectified reading.

:func:`read_skeleton` never raises for bad geometry: every failed check gives a
reading with ``status == "unavailable"`` and a :class:`~pipeline.schema.Reason`.
The checks, in order (seed paper §3.3.1 and §3.3.3, plus our own):

1. ``invalid_coordinates``: a NaN or inf coordinate.
2. ``incomplete_skeleton``: a point not labelled (topological completeness).
3. ``low_confidence``: detection or keypoint confidence under its threshold.
4. ``point_outside_image``: a keypoint outside the image (when its size is known).
5. ``zero_radius`` / ``tip_on_center``: a mark or the tip within
   ``min_radius_px`` of the centre.
6. ``layout_unknown``: method ``layout`` asked for without a registered layout.
7. ``degenerate_layout`` / ``degenerate_geometry``: the homography cannot be
   built (collinear points).  A layout within 17° of a 180° sweep puts start,
   centre and end (nearly) on a line, which leaves the perspective across it
   open: read only with a view of the dial plane, from the caller (the dial
   refinement's, ``reference_homography``) or found in ``image`` about the
   keypoints (:func:`pipeline.refine.dial_view`), and the keypoints lying as the
   layout has them to ``max_collinear_residual`` (flag ``collinear_layout_view``).
8. ``virtual_point_outside``: with virtual points, S' or E' closer than
   ``boundary_margin_px`` to the image border (paper's boundary constraint).
   Aspect ratio over ``max_aspect_ratio``: the virtual points are not used;
   ``auto`` keeps the raw geometry (flag ``aspect_ratio_fallback``).
9. ``direction_mismatch``: the homography mirrors the image, or the mid mark
   says the scale runs the other way than the spec's direction (start and end
   swapped by the model, or a wrong spec: either way the number would be wrong).
10. ``radius_ratio``: min / max of the start, mid and end radii below
    ``min_radius_ratio``.  Measured in the rectified frame by default (for a
    true dial the radii are equal there, so oblique views are not punished);
    ``radius_ratio_frame="image"`` measures in the image as the paper does,
    which rejects about 9 % of good 60° views.
11. ``tip_radius``: tip radius over mark radius outside ``tip_radius_range``
    in the rectified frame.
12. ``tip_on_tail`` / ``needle_not_confirmed`` (with an image): the tip keypoint
    is on the counterweight, or no needle is found along its direction
    (``require_needle_confirmation``; see :mod:`pipeline.needle`).
13. ``out_of_scale``: the needle is off the scale arc by more than
    ``end_stop_tolerance`` of the sweep.

**Past the end stops.**  A needle up to ``end_stop_tolerance`` (default 3 %) of
the sweep below the start mark or past the end mark is read as the scale's
minimum or maximum, with flag ``below_start`` or ``beyond_end`` and the unclamped
position in ``position``.  Further off the arc the reading is unavailable
(``out_of_scale``): the needle is either pinned outside the printed scale or the
skeleton is wrong, and neither gives a number worth trusting.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .config import DETECTION_CONF
from .errors import GeometryError
from .geometry import circular_distance_deg, dial_angle_deg, jacobian_det, warp_points
from .needle import NeedleParams, refine_needle_sampled, source_sampler
from .rectify import (
    Rectification,
    homography_layout,
    homography_layout_collinear,
    homography_raw,
    homography_virtual_points,
    layout_near_collinear,
    paper_vp_angles,
    scale_spans_less_than_half,
    virtual_points,
    vp_stretch,
)
from .schema import (
    KEYPOINT_NAMES,
    DialLayout,
    GaugeSpec,
    Method,
    Reading,
    Reason,
    Skeleton,
    Status,
    unavailable,
)
from .value import normalize_value, position_to_value, scale_position

ViewFinder = Callable[[np.ndarray, np.ndarray, np.ndarray], "np.ndarray | None"]
"""Finds the view of a dial in an image: (image, box xyxy, centre) to a homography
from image pixels to a frontal view, or None (:func:`pipeline.refine.dial_view`)."""


class ValidityParams(BaseModel):
    """Thresholds of the validity checks (see the module docstring for each)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    min_detection_confidence: float = Field(DETECTION_CONF, ge=0, le=1)
    min_keypoint_confidence: float = Field(0.5, ge=0, le=1)
    min_radius_ratio: float = Field(0.4, ge=0, le=1)
    """Paper §3.3.3: min(|S−C|, |M−C|, |E−C|) / max(…) ≥ 0.4."""
    radius_ratio_frame: Literal["rectified", "image"] = "rectified"
    boundary_margin_px: float = Field(10.0, ge=0)
    """Paper §3.3.1: virtual points at least this far inside the image."""
    max_aspect_ratio: float = Field(1.5, ge=1)
    """Paper §3.3.1: rectify with virtual points only when the quad's AR ≤ 1.5."""
    min_radius_px: float = Field(2.0, ge=0)
    tip_radius_range: tuple[float, float] = (0.2, 1.6)
    end_stop_tolerance: float = Field(0.03, ge=0)
    max_collinear_residual: float = Field(0.02, ge=0)
    """A layout with three of its points on a line (180° sweep): the keypoints must
    lie that way too, to within this fraction of the radius."""
    refine_needle: bool = True
    max_refine_shift_deg: float = Field(4.0, ge=0)
    """A refined needle angle further than this from the keypoint is not trusted."""
    require_needle_confirmation: bool = True
    """With an image: no number unless the needle is found in the image along the
    tip keypoint's direction (refinement succeeded and agrees).  Geometry cannot
    catch a skeleton that is consistent but misplaced; the image can."""
    max_spread_fs: float | None = Field(5.0, ge=0)
    """Self-consistency cap of the crop model (reason ``inconsistent``): the
    readings of its perturbed crops may deviate from their median by at most this
    (% of the sweep); None measures the spread without refusing.  A loose cap: below
    it the reliability gate (``max_risk``), which weighs the spread with the model's
    other signs, decides (measured against a threshold on the spread alone:
    ``docs/experiments/2026-12-22-reliability-gate.md``)."""
    max_spread_ungated_fs: float | None = Field(1.5, ge=0)
    """The spread threshold instead, where no reliability gate scores the reading
    (no gate file, a method without a gate, a crop read without the needle strip or
    its heatmap spreads; flag ``no_reliability_gate``): the one calibrated before the
    gate (``gauge bench crop --seed 20000``, seeds 40000-40059: at most 1 % of
    gauges confidently wrong in both styles)."""
    trust_gate: bool = True
    """False: no reliability gate at all, the spread thresholds alone
    (``gauge fit-trust`` reads so, to fit one)."""
    max_risk: Annotated[float, Field(ge=0, le=1)] | Literal["fitted"] | None = "fitted"
    """The learned reliability gate (:mod:`pipeline.trust`, reason ``low_trust``):
    refuse a reading from the crop model's keypoints whose estimated chance of being
    off (``Reading.risk``) is above this; ``"fitted"``: the threshold each reading
    method's gate was fitted with (``static/models/gauge-trust.json``); None
    measures without refusing."""


DEFAULT_PARAMS = ValidityParams()


def _skeleton_from(xy: np.ndarray, like: Skeleton) -> Skeleton:
    return Skeleton.from_xy(
        xy,
        visibility=[p.visibility for p in like.points()],
        confidence=None
        if any(p.confidence is None for p in like.points())
        else [p.confidence for p in like.points()],
    )


def _combined_confidence(skeleton: Skeleton, detection_confidence: float | None) -> float | None:
    values = [p.confidence for p in skeleton.points() if p.confidence is not None]
    if detection_confidence is not None:
        values.append(detection_confidence)
    return min(values) if values else None


def _view_quality(H: np.ndarray, center: np.ndarray) -> float:
    """σmin / σmax of the local affine part of H⁻¹ at the centre: ≈ cos(tilt)."""
    Hinv = np.linalg.inv(H)
    c = warp_points(H, center[None, :])[0]
    x, y = c
    w = Hinv[2, 0] * x + Hinv[2, 1] * y + Hinv[2, 2]
    u = (Hinv[0, 0] * x + Hinv[0, 1] * y + Hinv[0, 2]) / w
    v = (Hinv[1, 0] * x + Hinv[1, 1] * y + Hinv[1, 2]) / w
    J = np.array(
        [
            [(Hinv[0, 0] - u * Hinv[2, 0]) / w, (Hinv[0, 1] - u * Hinv[2, 1]) / w],
            [(Hinv[1, 0] - v * Hinv[2, 0]) / w, (Hinv[1, 1] - v * Hinv[2, 1]) / w],
        ]
    )
    s = np.linalg.svd(J, compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def _radius_ratio(xy: np.ndarray) -> float:
    r = np.linalg.norm(xy[:3] - xy[3], axis=1)
    return float(r.min() / r.max()) if r.max() > 0 else 0.0


def read_skeleton(
    skeleton: Skeleton,
    spec: GaugeSpec,
    *,
    image_wh: tuple[int, int] | None = None,
    method: Method | str = Method.AUTO,
    params: ValidityParams = DEFAULT_PARAMS,
    detection_confidence: float | None = None,
    image: np.ndarray | None = None,
    needle_params: NeedleParams | None = None,
    reference_homography: np.ndarray | None = None,
    find_view: ViewFinder | None = None,
) -> Reading:
    """Validate ``skeleton`` (source pixels), rectify it and read ``spec``'s value.

    ``image_wh`` enables the in-image and boundary checks; ``image`` (BGR, the
    source) enables needle refinement in the rectified frame.  Method ``aruco``
    takes ``reference_homography`` (3, 3), source pixels to a frontal view of the
    dial plane (from a marker on that plane, see :mod:`pipeline.aruco`); a layout
    with three of its points on a line (180° sweep) uses it, where given (e.g. the
    dial refinement's view), for the perspective the points leave open, or else
    the view ``find_view`` finds in ``image`` about the keypoints.  Never raises
    for bad geometry: see the module docstring for the reasons.
    """
    method = Method(method)
    base = {"requested_method": method, "unit": spec.unit, "spec_id": spec.id, "skeleton": skeleton}
    base["confidence"] = _combined_confidence(skeleton, detection_confidence)
    xy = skeleton.xy()
    refused = _check_points(skeleton, xy, params, image_wh, detection_confidence)
    if refused is not None:
        return unavailable(*refused, **base)

    # The view: a homography to the frontal dial, and the skeleton in that frame.
    flags: list[str] = []
    rect, used, failure = _rectify(
        xy,
        spec,
        method=method,
        image_wh=image_wh,
        params=params,
        flags=flags,
        reference_homography=reference_homography,
        image=image,
        find_view=find_view,
    )
    if failure is not None:
        return failure.model_copy(update=base)
    assert rect is not None and used is not None
    H = rect.H
    base |= {"method": used, "homography": tuple(tuple(float(v) for v in row) for row in H)}
    frame_xy = warp_points(H, xy)
    if not np.all(np.isfinite(frame_xy)) or np.abs(frame_xy).max() > 1e6:
        return unavailable(
            Reason.DEGENERATE_GEOMETRY, "a keypoint maps to infinity: the points fit no plane view", **base
        )
    base["rectified_skeleton"] = _skeleton_from(frame_xy, skeleton)
    ratio, refused = _check_frame(rect, used, xy, frame_xy, params)
    if refused is not None:
        return unavailable(*refused, flags=tuple(flags), **base)

    # The needle's dial angle, refined in the image where there is one.
    angles = dial_angle_deg(frame_xy, frame_xy[3])
    needle_deg, needle_source, refused = _needle_angle(
        image, H, frame_xy, float(angles[4]), params, needle_params, flags
    )
    if refused is not None:
        return unavailable(*refused, flags=tuple(flags), **base)

    # The value on the registered scale.
    base |= {"needle_angle_deg": needle_deg, "needle_source": needle_source}
    position, refused = _scale_position(angles, needle_deg, spec, params, flags)
    if refused is not None:
        return unavailable(*refused, position=position, flags=tuple(flags), **base)
    quality = min(ratio, _view_quality(H, xy[3]) if used != Method.RAW else 1.0)
    return _reading_at(position, spec, quality, flags, base)


def _reading_at(position: float, spec: GaugeSpec, quality: float, flags: list[str], base: dict) -> Reading:
    """The reading at scale ``position`` (0-1 over the sweep; clipped for the value)."""
    value = float(position_to_value(min(max(position, 0.0), 1.0), spec))
    return Reading(
        status=Status.OK,
        value=value,
        normalized=normalize_value(value, spec),
        position=position,
        quality=quality,
        flags=tuple(flags),
        **base,
    )


def _scale_position(
    angles: np.ndarray, needle_deg: float, spec: GaugeSpec, params: ValidityParams, flags: list[str]
) -> tuple[float | None, tuple[Reason, str] | None]:
    """The needle's position along the scale (0 start, 1 end) from the frontal dial
    angles of start, mid and end (``angles[:3]``); past an end stop by up to
    ``end_stop_tolerance`` it appends ``below_start`` / ``beyond_end`` to ``flags``.
    (position or None, (reason, message) where the scale's direction or the needle's
    place refuses the reading, else None)."""
    sp = scale_position(float(angles[0]), float(angles[1]), float(angles[2]), needle_deg)
    if sp.direction != spec.direction:
        return None, (
            Reason.DIRECTION_MISMATCH,
            f"the mid mark says the scale runs {sp.direction.value}, the spec says {spec.direction.value}",
        )
    position = sp.position
    tol = params.end_stop_tolerance
    if not -tol <= position <= 1.0 + tol:
        return position, (
            Reason.OUT_OF_SCALE,
            f"needle is off the scale arc (position {position:.3f} of the sweep)",
        )
    if position < 0.0:
        flags.append("below_start")
    elif position > 1.0:
        flags.append("beyond_end")
    return position, None


def _check_points(
    skeleton: Skeleton,
    xy: np.ndarray,
    params: ValidityParams,
    image_wh: tuple[int, int] | None,
    detection_confidence: float | None,
) -> tuple[Reason, str] | None:
    """The checks on the keypoints as given: (reason, message) of the first that
    fails, or None.  Completeness, confidence, inside the image, and the radii."""
    if not np.all(np.isfinite(xy)):
        bad = [n for n, row in zip(KEYPOINT_NAMES, xy, strict=True) if not np.all(np.isfinite(row))]
        labelled = {n for n, p in zip(KEYPOINT_NAMES, skeleton.points(), strict=True) if p.labelled}
        if set(bad) <= set(KEYPOINT_NAMES) - labelled:
            missing = sorted(set(KEYPOINT_NAMES) - labelled, key=KEYPOINT_NAMES.index)
            return Reason.INCOMPLETE_SKELETON, f"not labelled: {', '.join(missing)}"
        return Reason.INVALID_COORDINATES, f"non-finite coordinates for {', '.join(bad)}"
    missing = [n for n, p in zip(KEYPOINT_NAMES, skeleton.points(), strict=True) if not p.labelled]
    if missing:
        return Reason.INCOMPLETE_SKELETON, f"not labelled: {', '.join(missing)}"
    if detection_confidence is not None and detection_confidence < params.min_detection_confidence:
        return (
            Reason.LOW_CONFIDENCE,
            f"detection confidence {detection_confidence:.2f} < {params.min_detection_confidence}",
        )
    low = [
        f"{n} {p.confidence:.2f}"
        for n, p in zip(KEYPOINT_NAMES, skeleton.points(), strict=True)
        if p.confidence is not None and p.confidence < params.min_keypoint_confidence
    ]
    if low:
        return (
            Reason.LOW_CONFIDENCE,
            f"keypoint confidence < {params.min_keypoint_confidence}: {', '.join(low)}",
        )
    if image_wh is not None:
        w, h = image_wh
        outside = [
            n for n, (x, y) in zip(KEYPOINT_NAMES, xy, strict=True) if not (0 <= x <= w and 0 <= y <= h)
        ]
        if outside:
            return Reason.POINT_OUTSIDE_IMAGE, f"outside the {w}x{h} image: {', '.join(outside)}"
    radii = np.linalg.norm(xy - xy[3], axis=1)
    short = [KEYPOINT_NAMES[i] for i in (0, 1, 2) if radii[i] < params.min_radius_px]
    if short:
        return Reason.ZERO_RADIUS, f"{', '.join(short)} within {params.min_radius_px} px of the center"
    if radii[4] < params.min_radius_px:
        return Reason.TIP_ON_CENTER, f"tip within {params.min_radius_px} px of the center"
    return None


def _check_frame(
    rect: Rectification, used: Method, xy: np.ndarray, frame_xy: np.ndarray, params: ValidityParams
) -> tuple[float, tuple[Reason, str] | None]:
    """The checks in the frontal frame: orientation, radius ratio, tip radius.
    (radius ratio, (reason, message) of the first that fails or None)."""
    if not rect.orientation_preserved:
        return 0.0, (
            Reason.DIRECTION_MISMATCH,
            f"the skeleton is mirrored against the {used.value} geometry (start and end swapped?)",
        )
    ratio = _radius_ratio(xy if params.radius_ratio_frame == "image" else frame_xy)
    if ratio < params.min_radius_ratio:
        return ratio, (
            Reason.RADIUS_RATIO,
            f"radius ratio {ratio:.2f} < {params.min_radius_ratio} ({params.radius_ratio_frame} frame)",
        )
    frame_r = np.linalg.norm(frame_xy - frame_xy[3], axis=1)
    tip_ratio = float(frame_r[4] / frame_r[:3].mean())
    lo, hi = params.tip_radius_range
    if not lo <= tip_ratio <= hi:
        return ratio, (
            Reason.TIP_RADIUS,
            f"tip radius is {tip_ratio:.2f} x the scale radius, outside [{lo}, {hi}]",
        )
    return ratio, None


def _needle_angle(
    image: np.ndarray | None,
    H: np.ndarray,
    frame_xy: np.ndarray,
    keypoint_deg: float,
    params: ValidityParams,
    needle_params: NeedleParams | None,
    flags: list[str],
) -> tuple[float, Literal["keypoint", "refined"], tuple[Reason, str] | None]:
    """The needle's dial angle: the tip keypoint's, or the needle found in the image
    along it (rectified) where it agrees within ``max_refine_shift_deg``; appends
    what the search saw to ``flags``.  (angle, source, failure or None)."""
    if image is None or not params.refine_needle:
        return keypoint_deg, "keypoint", None
    ref = refine_needle_sampled(
        source_sampler(image, H), center_px=frame_xy[3], tip_px=frame_xy[4], params=needle_params
    )
    if ref.status == "tip_on_tail":
        return (
            keypoint_deg,
            "keypoint",
            (
                Reason.TIP_ON_TAIL,
                "the needle reaches further on the other side of the center: the tip keypoint is on the tail",
            ),
        )
    if ref.status == "refined" and ref.angle_deg is not None:
        if float(circular_distance_deg(ref.angle_deg, keypoint_deg)) <= params.max_refine_shift_deg:
            return ref.angle_deg, "refined", None
        flags.append("refinement_disagrees")
    else:
        flags.append(f"refinement_{ref.status}")
    if params.require_needle_confirmation:
        return (
            keypoint_deg,
            "keypoint",
            (
                Reason.NEEDLE_NOT_CONFIRMED,
                f"no needle found in the image along the tip keypoint ({flags[-1].replace('_', ' ')})",
            ),
        )
    return keypoint_deg, "keypoint", None


Rectified = tuple[Rectification | None, Method | None, Reading | None]
"""(the view, the method that made it, or the refusal): what each way of rectifying gives."""


def _rectify(
    xy: np.ndarray,
    spec: GaugeSpec,
    *,
    method: Method,
    image_wh: tuple[int, int] | None,
    params: ValidityParams,
    flags: list[str],
    reference_homography: np.ndarray | None = None,
    image: np.ndarray | None = None,
    find_view: ViewFinder | None = None,
) -> Rectified:
    """Pick and build the homography; returns (rectification, method used, failure)."""
    if method == Method.ARUCO:
        return _rectify_aruco(xy, reference_homography)
    if method == Method.LAYOUT or (method == Method.AUTO and spec.layout is not None):
        if spec.layout is None:
            return _failed(Reason.LAYOUT_UNKNOWN, "method 'layout' needs a registered dial layout")
        lay = spec.layout
        if not layout_near_collinear(lay):
            try:
                return homography_layout(xy, lay), Method.LAYOUT, None
            except GeometryError as e:
                return _failed(Reason.DEGENERATE_GEOMETRY, f"keypoints: {e}")
        view = None if find_view is None or image is None else (lambda box: find_view(image, box, xy[3]))
        return _rectify_collinear(xy, lay, params, flags, reference_homography, view)
    if method in (Method.AUTO, Method.VIRTUAL_POINTS, Method.VIRTUAL_POINTS_SWEEP):
        return _rectify_virtual_points(xy, spec, method, params, flags, image_wh)
    return homography_raw(xy), Method.RAW, None


def _failed(reason: Reason, message: str) -> tuple[None, None, Reading]:
    return None, None, unavailable(reason, message)


def _rectify_aruco(xy: np.ndarray, reference_homography: np.ndarray | None) -> Rectified:
    """Method ``aruco``: the marker's view of the dial plane, then the keypoints' own
    raw frame within it."""
    if reference_homography is None:
        return _failed(Reason.NO_MARKER, "method 'aruco' needs a marker homography: see pipeline.aruco")
    H_ref = np.asarray(reference_homography, dtype=np.float64)
    plane_xy = warp_points(H_ref, xy)
    if not np.all(np.isfinite(plane_xy)):
        return _failed(Reason.DEGENERATE_GEOMETRY, "a keypoint maps to infinity")
    H = homography_raw(plane_xy).H @ H_ref
    return Rectification(H=H, orientation_preserved=jacobian_det(H, xy[3]) > 0), Method.ARUCO, None


def _rectify_virtual_points(
    xy: np.ndarray, spec: GaugeSpec, method: Method, params: ValidityParams, flags: list[str], image_wh
) -> Rectified:
    """Virtual points by point symmetry (the paper's, or at the registered sweep's
    angles): raw geometry past ``max_aspect_ratio``, refused when a virtual point
    leaves the ``image_wh`` image (where its size is known)."""
    if method == Method.VIRTUAL_POINTS_SWEEP:
        if spec.layout is None:
            return _failed(Reason.LAYOUT_UNKNOWN, "method 'virtual_points_sweep' needs a registered sweep")
        start_deg, end_deg = spec.layout.start_deg, spec.layout.end_deg
    else:
        start_deg, end_deg = paper_vp_angles(spec.direction, narrow=scale_spans_less_than_half(xy))
    s, e, c = xy[0], xy[2], xy[3]
    stretch = vp_stretch(s, e, c, start_deg=start_deg, end_deg=end_deg)
    if not np.isfinite(stretch):
        return _failed(
            Reason.DEGENERATE_GEOMETRY, "start, center and end are collinear: no virtual-point quad"
        )
    if stretch > params.max_aspect_ratio:
        # Paper §3.3.1: rectify only when AR <= 1.5, otherwise keep the raw geometry.
        flags.append("aspect_ratio_fallback")
        return homography_raw(xy), Method.RAW, None
    if image_wh is not None:
        w, h = image_wh
        m = params.boundary_margin_px
        vps = virtual_points(s, e, c)
        if not np.all((vps >= m) & (vps <= np.array([w, h], float) - m)):
            return _failed(
                Reason.VIRTUAL_POINT_OUTSIDE,
                f"a virtual point lies within {m} px of the image border or outside it",
            )
    try:
        used = Method.VIRTUAL_POINTS if method == Method.AUTO else method
        return homography_virtual_points(s, e, c, start_deg=start_deg, end_deg=end_deg), used, None
    except GeometryError as e:
        return _failed(Reason.DEGENERATE_GEOMETRY, f"virtual points: {e}")


def _rectify_collinear(
    xy: np.ndarray,
    lay: DialLayout,
    params: ValidityParams,
    flags: list[str],
    reference_homography: np.ndarray | None,
    view: Callable[[np.ndarray], np.ndarray | None] | None,
) -> tuple[Rectification | None, Method | None, Reading | None]:
    """A layout of about 180° (:func:`pipeline.rectify.layout_near_collinear`)."""
    # About 180°: start, centre and end (nearly) on a line leave the perspective
    # across that line open, or barely fixed (noise amplified many times): it
    # comes from the dial's own view (given, or found in the image about the
    # keypoints: ``view`` of a box), and without one there is no number.
    if reference_homography is None and view is not None:
        span = xy[:4].max(axis=0) - xy[:4].min(axis=0)
        half = 0.6 * float(max(span.max(), 1.0))
        box = np.array([xy[3, 0] - half, xy[3, 1] - half, xy[3, 0] + half, xy[3, 1] + half])
        reference_homography = view(box)

    def refused(why: str) -> tuple[None, None, Reading]:
        return (
            None,
            None,
            unavailable(
                Reason.DEGENERATE_LAYOUT,
                f"the registered layout puts start, center and end (nearly) on a line "
                f"(sweep {lay.sweep_deg:.0f}°){why}",
            ),
        )

    if reference_homography is None:
        return refused(
            ": the keypoints leave the perspective across it open, "
            "and no view of the dial was given or found in the image"
        )
    try:
        rect, residual = homography_layout_collinear(xy, lay, reference_homography)
    except GeometryError as e:
        return None, None, unavailable(Reason.DEGENERATE_GEOMETRY, f"keypoints: {e}")
    if residual > params.max_collinear_residual:
        return refused(
            f" and the keypoints are {residual:.1%} of the radius off where it has them: "
            "they fit no view of it"
        )
    flags.append("collinear_layout_view")
    return rect, Method.LAYOUT, None
