"""Images in, readings out: the detector, the validity checks and (optionally) the
ArUco reference together.  Used by ``gauge read``, batch reading and the app, each
with a :class:`ReadConfig` (the one source of the reading's defaults)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .aruco import ArucoResult, Marker, detect_markers, nearest_marker, read_with_marker
from .config import ARUCO_DICTIONARY, DETECTION_CONF, MARKER_SIDE_MM
from .detector import CropKeypointModel, Detection, PoseModel
from .reader import DEFAULT_PARAMS, ValidityParams, read_skeleton
from .refine import RefineParams, dial_view, refine_skeleton
from .schema import GaugeSpec, Method, Reading, Reason, Skeleton, Status, unavailable
from .trust import features, load_trust


@dataclass(frozen=True)
class ReadConfig:
    """How :func:`read_image` reads: every default of a reading in one place (the
    command line's options start from these; batch reading changes ``aruco``)."""

    method: Method = Method.AUTO
    params: ValidityParams = DEFAULT_PARAMS
    conf: float = DETECTION_CONF
    """Detections below this score are dropped."""
    two_pass: bool = False
    """Detect again in a crop about each first-pass detection."""
    aruco: bool = False
    """Also read each gauge through the ArUco marker nearest it."""
    aruco_dict: str = ARUCO_DICTIONARY
    marker_mm: float = MARKER_SIDE_MM
    refine: bool = True
    """Read a gauge whose type has a registered layout from the dial refinement's skeleton."""
    refine_params: RefineParams = field(default_factory=RefineParams)
    refine_seed: str = "detector"
    """Seed the dial refinement with the detector's centre, or ``"crop"``: the crop model's."""
    refine_fallback: bool = True
    """Where the dial refinement finds no dial, read the crop model's keypoints instead
    (virtual points at the registered sweep, behind the self-consistency gate)."""


DEFAULT_READ = ReadConfig()


@dataclass(frozen=True)
class GaugeResult:
    detection: Detection
    spec: GaugeSpec
    reading: Reading
    aruco: ArucoResult | None
    time_ms: float


def pick_spec(specs: list[GaugeSpec], class_name: str | None, marker_id: int | None = None) -> GaugeSpec:
    """The spec a marker id names, else the one named like the detection's class, else the first."""
    if marker_id is not None:
        for s in specs:
            if s.marker_id == marker_id:
                return s
    if class_name is not None and len(specs) > 1:
        for s in specs:
            if class_name in (s.name, s.id):
                return s
    return specs[0]


def read_image(
    image: np.ndarray,
    model: PoseModel,
    specs: list[GaugeSpec],
    config: ReadConfig = DEFAULT_READ,
    *,
    crop_model: CropKeypointModel | None = None,
    spec_for: Callable[[np.ndarray, Detection], GaugeSpec | None] | None = None,
) -> list[GaugeResult]:
    """Every gauge the model finds in ``image`` (BGR), read and validated.

    Each detection is read with the spec its marker or class picks from ``specs``,
    or with the one ``spec_for(image, detection)`` gives where it gives one (``gauge
    read --scale auto``: the scale the dial's numerals propose).

    With ``config.refine`` (the default), a gauge whose type has a registered layout is
    read from the skeleton :func:`pipeline.refine.refine_skeleton` finds on the
    dial, seeded by the model's box and centre; when the dial is not found the
    reading is unavailable (``dial_not_found``) rather than the model's own
    skeleton's, which measured far less trustworthy (static/models/MODEL_CARD.md).  Without a
    layout, or with ``refine=False``, the model's skeleton is read.

    With ``crop_model`` the five keypoints of each detection come from the
    second-stage crop keypoint model (:class:`~pipeline.detector.CropKeypointModel`);
    the dial refinement is seeded by the detector's own centre (the seed it was
    measured with), or with ``refine_seed="crop"`` by the crop model's."""
    c = config
    t0 = time.perf_counter()
    detect = model.predict_two_pass if c.two_pass else model.predict
    detections = detect(image, conf=c.conf)
    if crop_model is not None:
        detections = crop_model.refine_detections(image, detections)
    markers: list[Marker] = (
        detect_markers(image, dictionary=c.aruco_dict) if (c.aruco or _any_marker(specs)) else []
    )
    results = []
    for det in detections:
        box_center = (det.box_xyxy[:2] + det.box_xyxy[2:]) / 2
        near = nearest_marker(markers, box_center)
        spec = pick_spec(specs, det.class_name, None if near is None else near.id)
        if spec_for is not None:
            spec = spec_for(image, det) or spec
        reading = read_detection(
            image,
            det,
            spec,
            c.method,
            c.params,
            c.refine,
            c.refine_params,
            refine_seed=c.refine_seed,
            fallback=c.refine_fallback,
        )
        if model.status == "preview" or (crop_model is not None and crop_model.status == "preview"):
            reading = reading.model_copy(update={"flags": (*reading.flags, "preview_model")})
        ref = None
        if c.aruco:
            # The skeleton the keypoint reading was read from (the dial
            # refinement's when it ran), so both readings share their points.
            ref = read_with_marker(
                image,
                reading.skeleton if reading.skeleton is not None else det.skeleton(),
                spec,
                markers=markers,
                keypoint_reading=reading,
                gauge_center=box_center,
                side_mm=c.marker_mm,
                params=c.params,
            )
        results.append(GaugeResult(det, spec, reading, ref, (time.perf_counter() - t0) * 1000.0))
    return results


def read_detection(
    image: np.ndarray,
    det: Detection,
    spec: GaugeSpec,
    method: Method | str,
    params: ValidityParams,
    refine: bool,
    refine_params: RefineParams | None,
    *,
    refine_seed: str = "detector",
    fallback: bool = True,
) -> Reading:
    """One detection read with ``spec``: from the dial refinement's skeleton when
    ``refine`` and the spec has a layout (see :func:`read_image`), else the model's.
    With ``fallback`` and method ``auto``, a detection whose dial the refinement does
    not find is read from the crop model's keypoints where it has them (method
    ``virtual_points_sweep``, flag ``crop_keypoints``), and is ``dial_not_found``
    only when that refuses too (the message says why both)."""
    h, w = image.shape[:2]
    skeleton, flags = det.skeleton(), ()
    if refine and spec.layout is not None and Method(method) in (Method.AUTO, Method.LAYOUT):
        if refine_seed not in ("detector", "crop"):
            raise ValueError(f"refine_seed must be 'detector' or 'crop', got {refine_seed!r}")
        seed = det.stage1_keypoints_xy[3] if refine_seed == "detector" else det.keypoints_xy[3]
        ref = refine_skeleton(image, det.box_xyxy, seed, spec, refine_params)
        if ref.skeleton_xy is None:
            why = f"dial refinement: {ref.status.replace('_', ' ')} ({ref.detail})"
            if fallback and Method(method) == Method.AUTO and det.keypoints_perturbed_xy is not None:
                # The crop model's median keypoints, virtual points at the registered
                # sweep's start and end (the mid mark, the model's least certain point,
                # unused; against the layout's homography:
                # docs/experiments/2026-12-18-refine-fallback.md), gated as below.
                crop_reading = read_detection(
                    image, det, spec, Method.VIRTUAL_POINTS_SWEEP, params, False, None
                )
                if crop_reading.ok:
                    flags = (f"refine_{ref.status}", "crop_keypoints", *crop_reading.flags)
                    return crop_reading.model_copy(update={"flags": flags})
                why += f"; the crop model's keypoints: {crop_reading.reason.value} ({crop_reading.message})"
            return unavailable(
                Reason.DIAL_NOT_FOUND,
                why,
                requested_method=Method(method),
                unit=spec.unit,
                spec_id=spec.id,
                skeleton=skeleton,
                confidence=det.score,
                flags=(f"refine_{ref.status}",),
            )
        # The model's keypoint confidences belong to its own points, not these.
        skeleton, flags = Skeleton.from_xy(ref.skeleton_xy), ("dial_refined",)
        view = ref.view
    else:
        view = None
    reading = read_skeleton(
        skeleton,
        spec,
        image_wh=(w, h),
        method=method,
        params=params,
        detection_confidence=det.score,
        image=image,
        reference_homography=view,
        find_view=dial_view,
    )
    if flags:
        reading = reading.model_copy(update={"flags": (*flags, *reading.flags)})
    if "dial_refined" not in flags and det.keypoints_perturbed_xy is not None and reading.ok:
        reading = consistency_gate(reading, det, spec, image_wh=(w, h), params=params)
    return reading


def consistency_gate(
    reading: Reading, det: Detection, spec: GaugeSpec, *, image_wh: tuple[int, int], params: ValidityParams
) -> Reading:
    """``reading`` (ok, read from the crop model's keypoints) with ``spread_fs``, the
    largest deviation of its perturbed crops' readings from their median in % of
    the sweep; unavailable (``inconsistent``) when that exceeds
    ``params.max_spread_fs`` or when most perturbed crops give no reading at all;
    then, with the bundled reliability gate (:mod:`pipeline.trust`), with ``risk``,
    unavailable (``low_trust``) above ``params.max_risk`` (the gate of the
    reading's method, :meth:`pipeline.trust.TrustGates.for_method`).
    Each perturbed skeleton is read with the method ``reading`` used, from its own
    needle keypoint (no image): the gate measures the model, not the needle search.
    Not applied to readings from the dial refinement's skeleton."""
    positions = []
    for kp in det.keypoints_perturbed_xy:
        r = read_skeleton(
            Skeleton.from_xy(kp, confidence=det.keypoints_conf.tolist()),
            spec,
            image_wh=image_wh,
            method=reading.method or Method.AUTO,
            params=params,
        )
        if r.ok and r.position is not None:
            positions.append(r.position)
    n = len(det.keypoints_perturbed_xy)
    if len(positions) * 2 <= n:
        return _refused(reading, f"only {len(positions)} of {n} perturbed crops give a reading", None)
    p = np.array(positions)
    spread = float(np.abs(p - np.median(p)).max() * 100)
    if params.max_spread_fs is not None and spread > params.max_spread_fs:
        msg = f"the perturbed crops' readings spread {spread:.1f} % of the sweep > {params.max_spread_fs}"
        return _refused(reading, msg, spread)
    gates = load_trust() if params.trust_gate else None
    scored = gates is not None and det.strip_placed and det.keypoints_spread_px is not None
    gate = gates.for_reading(reading.requested_method, reading.method) if scored else None
    if gate is None:
        limit = params.max_spread_ungated_fs
        if limit is not None and spread > limit:
            msg = f"the perturbed crops' readings spread {spread:.1f} % of the sweep > {limit} (ungated)"
            return _refused(reading, msg, spread)
        flags = (*reading.flags, "no_reliability_gate") if params.trust_gate else reading.flags
        return reading.model_copy(update={"spread_fs": spread, "flags": flags})
    risk = gate.risk(features(det, spec, spread))
    limit = gate.threshold(params.max_risk)
    if not np.isfinite(risk):
        msg = "the reliability gate cannot score this reading (its features are not finite)"
        return _refused(reading, msg, spread, reason=Reason.LOW_TRUST)
    if limit is not None and risk > limit:
        msg = (
            f"the reliability gate puts the chance of this reading being more than {gate.wrong_fs:g} % "
            f"of the sweep off at {risk:.2f} > {limit:g} (spread {spread:.1f} %)"
        )
        return _refused(reading, msg, spread, risk=risk, reason=Reason.LOW_TRUST)
    return reading.model_copy(update={"spread_fs": spread, "risk": risk})


def _refused(
    reading: Reading,
    message: str,
    spread_fs: float | None,
    *,
    risk: float | None = None,
    reason: Reason = Reason.INCONSISTENT,
) -> Reading:
    """``reading`` made unavailable (``inconsistent`` or ``low_trust``): its geometry
    kept, its value gone."""
    return reading.model_copy(
        update={
            "status": Status.UNAVAILABLE,
            "reason": reason,
            "message": message,
            "value": None,
            "normalized": None,
            "position": None,
            "spread_fs": spread_fs,
            "risk": risk,
        }
    )


def _any_marker(specs: list[GaugeSpec]) -> bool:
    return any(s.marker_id is not None for s in specs)
