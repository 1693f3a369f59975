"""One-photo onboarding: turn a labelled photo of a new gauge type into a clean dial
face and render it again with the needle anywhere on the scale ("clones").

1. :func:`extract_face` rectifies the dial with the engine (the registered layout,
   else virtual points, else an ArUco marker in the photo), masks everything
   outside the housing, removes the needle (inpainting along the needle, its
   counterweight and the hub, from the labelled centre and tip) and keeps the
   needle's own pixels as a sprite (alpha from how much each pixel differs from
   the inpainted face; a drawn needle of the measured colour when the needle
   cannot be separated from the face).
2. :func:`clone_face` rotates the sprite about the centre to a new position on
   the scale and returns a :class:`~datasets.synthetic.Face` whose five keypoints
   come from the geometry: start, mid and end where the labelled marks sit on
   the rectified face, centre at the frame centre, tip on the rotated needle.
3. :func:`clone_source` plugs clones into the scene renderer (cameras, glare,
   markers, backgrounds, photo effects) so clone scenes are written like any
   synthetic set (:func:`datasets.training.write_synthetic`).

The face frame is the engine's rectified frame (tick-arc radius 200 px) with a
wider margin: 640 px, centre (320, 320), so housings up to 1.6 tick radii fit.
With virtual points the frame is only nearly frontal; the clone's
needle then turns in that frame, which is exact for the labels (they come from
the same map) and close for the look.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.aruco import read_with_marker
from pipeline.errors import GaugeError
from pipeline.geometry import dial_angle_deg, dial_point, warp_points
from pipeline.reader import read_skeleton
from pipeline.rectify import FRAME_CENTER_PX as ENGINE_CENTER_PX
from pipeline.rectify import FRAME_RADIUS_PX
from pipeline.refine import dial_view
from pipeline.schema import DialLayout, GaugeSpec, Reading, Skeleton

from .synthetic import Face

FRAME_SIZE_PX = 640
FRAME_CENTER_PX = (320.0, 320.0)
TO_FACE = np.array(
    [
        [1.0, 0.0, FRAME_CENTER_PX[0] - ENGINE_CENTER_PX[0]],
        [0.0, 1.0, FRAME_CENTER_PX[1] - ENGINE_CENTER_PX[1]],
        [0, 0, 1.0],
    ]
)
"""Engine frame -> face frame (a shift: same scale, wider margin)."""
FACE_RADIUS_RANGE = (1.04, 1.55)
"""Where the housing's outer edge is searched, in tick-arc radii (the frame holds 1.6)."""


class FaceError(GaugeError):
    """A photo that cannot give a clean face (its skeleton does not read, degenerate geometry)."""


@dataclass(frozen=True)
class ClonedFace:
    """A clean dial face in the rectified frame and its needle sprite."""

    clean: np.ndarray
    """(S, S, 3) BGR face with the needle removed."""
    alpha: np.ndarray
    """(S, S) float32 0–1: the dial and its housing, 0 outside."""
    sprite: np.ndarray
    """(S, S, 3) BGR needle pixels (valid where ``sprite_alpha`` > 0)."""
    sprite_alpha: np.ndarray
    needle_deg: float
    """Dial angle of the needle in the sprite."""
    tip_radius_px: float
    marks: np.ndarray
    """(3, 2) start, mid, end in frame pixels."""
    layout: DialLayout
    """Dial angles of the marks in this frame."""
    spec: GaugeSpec
    face_radius_px: float
    method: str
    """Rectification used: layout, virtual points or aruco."""
    needle_source: str
    """``sprite`` (the photo's own needle) or ``drawn`` (fallback)."""
    original: np.ndarray
    """(S, S, 3) the rectified photo before the needle was removed (for previews)."""


def _rectify(image: np.ndarray, keypoints: np.ndarray, spec: GaugeSpec) -> tuple[Reading, str]:
    h, w = image.shape[:2]
    sk = Skeleton.from_xy(np.asarray(keypoints, np.float64)[:, :2])
    r = read_skeleton(sk, spec, image=image, find_view=dial_view, image_wh=(w, h))
    if r.ok and r.homography is not None:
        return r, r.method.value
    ar = read_with_marker(image, sk, spec, keypoint_reading=r)
    if ar.marker is not None and ar.reading.ok and ar.reading.homography is not None:
        return ar.reading, "aruco"
    why = r.reason.value if r.reason is not None else "unknown"
    raise FaceError(f"this photo's skeleton does not read ({why}: {r.message}); fix its keypoints first")


def _face_radius(frame: np.ndarray, valid: np.ndarray) -> float:
    """Radius of the housing's outer edge: the outermost strong radial step in
    :data:`FACE_RADIUS_RANGE`, median over directions with photo pixels there."""
    gray = cv2.GaussianBlur(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float32), (0, 0), 1.5)
    radii = np.arange(FACE_RADIUS_RANGE[0] * FRAME_RADIUS_PX, FACE_RADIUS_RANGE[1] * FRAME_RADIUS_PX, 1.0)
    best = []
    for a in np.arange(0.0, 360.0, 5.0):
        pts = dial_point(np.full(len(radii), a), radii, FRAME_CENTER_PX)
        xi = np.clip(np.round(pts[:, 0]).astype(int), 0, frame.shape[1] - 1)
        yi = np.clip(np.round(pts[:, 1]).astype(int), 0, frame.shape[0] - 1)
        if not valid[yi, xi].all():
            continue
        prof = gray[yi, xi]
        step = np.abs(prof[3:] - prof[:-3])
        if step.max() > 12:
            # Bezels have inner edges too: take the outermost step nearly as strong as the best.
            strong = np.flatnonzero(step > 0.6 * step.max())
            best.append(radii[int(strong[-1]) + 1])
    if len(best) < 12:
        return FACE_RADIUS_RANGE[1] * FRAME_RADIUS_PX * 0.95
    return float(np.median(best))


def needle_mask(
    tip: np.ndarray, *, width_px: float, tail_frac: float = 0.35, hub_frac: float = 0.12
) -> np.ndarray:
    """(S, S) uint8 mask over the needle from its tail past the centre to beyond the tip,
    and the hub."""
    c = np.asarray(FRAME_CENTER_PX, np.float64)
    t = np.asarray(tip, np.float64)
    u = (t - c) / max(np.linalg.norm(t - c), 1e-9)
    tail = c - u * tail_frac * FRAME_RADIUS_PX
    end = t + u * 4.0
    mask = np.zeros((FRAME_SIZE_PX, FRAME_SIZE_PX), np.uint8)
    cv2.line(
        mask, tuple(np.round(tail).astype(int)), tuple(np.round(end).astype(int)), 255, int(round(width_px))
    )
    cv2.circle(mask, tuple(np.round(c).astype(int)), int(round(hub_frac * FRAME_RADIUS_PX)), 255, -1)
    return mask


def extract_face(
    image: np.ndarray, keypoints: np.ndarray, spec: GaugeSpec, *, needle_width_frac: float = 0.07
) -> ClonedFace:
    """The clean face of the gauge whose five ``keypoints`` (5, 2) are labelled on ``image``.

    Raises :class:`FaceError` when the skeleton does not read (the same checks as a
    reading: a photo the engine cannot rectify gives no face)."""
    kp = np.asarray(keypoints, np.float64)
    if kp.shape[0] != 5 or not np.all(np.isfinite(kp[:, :2])):
        raise FaceError("a face needs all five keypoints, finite")
    reading, method = _rectify(image, kp, spec)
    H = TO_FACE @ np.asarray(reading.homography, np.float64)
    size = (FRAME_SIZE_PX, FRAME_SIZE_PX)
    frame = cv2.warpPerspective(image, H, size, flags=cv2.INTER_LINEAR)
    valid = cv2.warpPerspective(np.full(image.shape[:2], 255, np.uint8), H, size, flags=cv2.INTER_NEAREST) > 0
    pts = warp_points(H, kp[:, :2])
    c = np.asarray(FRAME_CENTER_PX, np.float64)
    tip = pts[4]
    tip_r = float(np.linalg.norm(tip - c))
    if tip_r < 0.1 * FRAME_RADIUS_PX:
        raise FaceError("the tip is on the centre in the rectified face")
    r_face = _face_radius(frame, valid)
    alpha = np.zeros((FRAME_SIZE_PX, FRAME_SIZE_PX), np.float32)
    cv2.circle(alpha, tuple(np.round(c).astype(int)), int(round(r_face)), 1.0, -1, cv2.LINE_AA)
    alpha = cv2.GaussianBlur(alpha, (0, 0), 1.0) * valid
    width = max(6.0, needle_width_frac * FRAME_RADIUS_PX)
    mask = needle_mask(tip, width_px=width)
    mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
    clean = cv2.inpaint(frame, mask, 5, cv2.INPAINT_TELEA)
    # The needle's own pixels: those that differ clearly from the inpainted face.
    diff = np.abs(frame.astype(np.float32) - clean.astype(np.float32)).max(axis=2)
    s_alpha = np.clip((diff - 10.0) / 30.0, 0.0, 1.0) * (mask > 0)
    s_alpha = cv2.GaussianBlur(s_alpha.astype(np.float32), (0, 0), 0.7)
    sprite = frame.copy()
    along = (
        dial_point(np.full(20, float(dial_angle_deg(tip[None], c)[0])), np.linspace(0.3, 0.9, 20) * tip_r, c)
        .round()
        .astype(int)
    )
    source = "sprite"
    if float(s_alpha[along[:, 1], along[:, 0]].mean()) < 0.3:
        # The needle does not stand out from the face: draw one of its measured colour.
        colour = np.median(frame[along[:, 1], along[:, 0]], axis=0)
        sprite = np.zeros_like(frame)
        s_alpha = np.zeros((FRAME_SIZE_PX, FRAME_SIZE_PX), np.float32)
        cv2.line(
            sprite,
            tuple(c.round().astype(int)),
            tuple(tip.round().astype(int)),
            colour.tolist(),
            int(width / 2),
        )
        cv2.line(s_alpha, tuple(c.round().astype(int)), tuple(tip.round().astype(int)), 1.0, int(width / 2))
        source = "drawn"
    angles = dial_angle_deg(pts[:3], c)
    try:
        layout = DialLayout(start_deg=float(angles[0]), mid_deg=float(angles[1]), end_deg=float(angles[2]))
    except ValueError as e:
        raise FaceError(f"the rectified marks are degenerate: {e}") from e
    if layout.direction != spec.direction:
        raise FaceError("the rectified marks run the other way than the gauge type")
    return ClonedFace(
        clean=clean,
        alpha=alpha.astype(np.float32),
        sprite=sprite,
        sprite_alpha=s_alpha.astype(np.float32),
        needle_deg=float(dial_angle_deg(tip[None], c)[0]),
        tip_radius_px=tip_r,
        marks=pts[:3],
        layout=layout,
        spec=spec,
        face_radius_px=r_face,
        method=method,
        needle_source=source,
        original=frame,
    )


def position_angle(cf: ClonedFace, position: float) -> float:
    """Dial angle in the frame of a needle at ``position`` (fraction of the sweep)."""
    lay = cf.layout
    sign = 1.0 if lay.direction.value == "clockwise" else -1.0
    return float(lay.start_deg + sign * lay.sweep_deg * position)


def clone_face(cf: ClonedFace, position: float) -> Face:
    """The face with its needle at ``position``; keypoints exact by construction."""
    c = tuple(float(v) for v in FRAME_CENTER_PX)
    a = position_angle(cf, position)
    # Dial angles run clockwise in the image; OpenCV's positive angle turns counter-clockwise.
    M = cv2.getRotationMatrix2D(c, -(a - cf.needle_deg), 1.0)
    size = (FRAME_SIZE_PX, FRAME_SIZE_PX)
    spr = cv2.warpAffine(cf.sprite, M, size, flags=cv2.INTER_LINEAR)
    s_a = cv2.warpAffine(cf.sprite_alpha, M, size, flags=cv2.INTER_LINEAR)[..., None]
    img = cf.clean.astype(np.float32) * (1 - s_a) + spr.astype(np.float32) * s_a
    tip = dial_point(a, cf.tip_radius_px, np.array(c))[0]
    kpts = np.vstack([cf.marks, np.array(c)[None], tip[None]])
    outline = dial_point(np.linspace(0, 360, 72, endpoint=False), cf.face_radius_px, np.array(c))
    return Face(
        image=np.clip(img, 0, 255).astype(np.uint8),
        alpha=cf.alpha,
        keypoints=kpts,
        radius_px=float(FRAME_RADIUS_PX),
        outline=outline,
    )


def clone_source(faces: list[ClonedFace], *, family: str = "clone"):
    """A face source for :func:`datasets.scene.render_scene` drawing random clones."""
    if not faces:
        raise FaceError("no faces to clone")

    def draw(rng: np.random.Generator):
        cf = faces[int(rng.integers(len(faces)))]
        position = float(rng.uniform(0.0, 1.0))
        table = cf.spec.tick_table()
        value = float(np.interp(position, table[:, 0], table[:, 1]))
        return clone_face(cf, position), cf.spec, value, position, family

    return draw


def preview_grid(cf: ClonedFace, positions: list[float], *, tile: int = 160) -> np.ndarray:
    """BGR strip: the rectified photo, the clean face, then clones at ``positions``."""
    tiles = [cf.original, cf.clean, *[clone_face(cf, p).image for p in positions]]
    return np.hstack([cv2.resize(t, (tile, tile), interpolation=cv2.INTER_AREA) for t in tiles])


@dataclass(frozen=True)
class CloneReport:
    faces: list[tuple[int, int, ClonedFace]]
    """(image id, instance id, face) of every labelled gauge that gave a face."""
    failed: list[tuple[int, int, str]]
    """(image id, instance id, why) of those that did not."""
    counts: dict[str, int]


def faces_from_workspace(ws, type_ids: list[int]) -> tuple[list, list]:
    """Clean faces of every fully labelled gauge of the given types."""
    specs = ws.gauge_types()
    ok, failed = [], []
    for inst in ws.instances():
        if inst.gauge_type_id not in type_ids:
            continue
        if not np.all(inst.keypoints[:, 2] > 0):
            failed.append((inst.image_id, inst.id, "not all five keypoints are labelled"))
            continue
        try:
            image = ws.load(inst.image_id)
            ok.append(
                (
                    inst.image_id,
                    inst.id,
                    extract_face(image, inst.keypoints[:, :2], specs[inst.gauge_type_id]),
                )
            )
        except (FaceError, GaugeError) as e:
            failed.append((inst.image_id, inst.id, str(e)))
    return ok, failed


def write_clone_set(
    out,
    faces: list[ClonedFace],
    *,
    n: int,
    photos: list[tuple[str, np.ndarray, list]] = (),
    seed: int = 0,
    val_frac: float = 0.1,
    synthetic: int = 0,
    image_wh: tuple[int, int] = (640, 480),
    max_gauges: int = 2,
    augment_prob: float = 0.5,
    progress=None,
) -> dict[str, int]:
    """A YOLO-pose training set (``out/images``, ``out/labels``, ``data.yaml``, one
    class ``gauge`` like the bundled model, ``preview.jpg``) of ``n`` clone scenes of
    ``faces`` (seeds ``seed`` and ``seed + 1`` for the validation share), plus
    ``synthetic`` generic synthetic scenes (seed ``seed + 2``) and ``photos`` —
    (name, image, pose labels) — in the training split.  ``augment_prob`` of the
    training clones also go through the shared augmentation recipe (occlusion included)."""
    from pathlib import Path

    from .scene import SceneParams
    from .training import _progress, data_yaml_text, write_synthetic
    from .yolo_pose import format_pose_line

    out = Path(out)
    if n < 1:
        raise FaceError("n: make at least one clone")
    src = clone_source(faces)
    params = SceneParams(image_wh=image_wh, max_gauges=max_gauges, max_tilt_deg=60.0, family="clone")
    prog = progress if progress is not None else _progress
    n_val = max(1, int(round(n * val_frac))) if n >= 2 and val_frac > 0 else 0
    counts = {"clone_train": n - n_val, "clone_val": n_val, "synthetic": synthetic, "photos": 0}
    write_synthetic(
        out,
        n=n - n_val,
        seed=seed,
        split="train",
        params=params,
        faces=src,
        prefix="clone",
        progress=prog,
        augment_prob=augment_prob,
    )
    if n_val:
        write_synthetic(
            out, n=n_val, seed=seed + 1, split="val", params=params, faces=src, prefix="clone", progress=prog
        )
    if synthetic:
        write_synthetic(
            out,
            n=synthetic,
            seed=seed + 2,
            split="train",
            params=SceneParams(image_wh=image_wh),
            progress=prog,
        )
    for name, img, labels in photos:
        cv2.imwrite(str(out / "images" / "train" / f"{name}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        h, w = img.shape[:2]
        (out / "labels" / "train" / f"{name}.txt").write_text(
            "".join(format_pose_line(lb, (w, h)) + "\n" for lb in labels)
        )
        counts["photos"] += 1
    splits = ("train", "val") if (out / "images" / "val").is_dir() else ("train",)
    (out / "data.yaml").write_text(data_yaml_text(out, {0: "gauge"}, splits=splits))
    cv2.imwrite(str(out / "preview.jpg"), np.vstack([preview_grid(f, [0.1, 0.5, 0.9]) for f in faces[:6]]))
    return counts


def make_clone_set(
    ws,
    out,
    *,
    type_ids: list[int],
    n: int,
    include_photos: bool = True,
    **options,
) -> CloneReport:
    """:func:`write_clone_set` of every fully labelled gauge of the given types in
    workspace ``ws``, with (``include_photos``) the labelled photos themselves."""
    from .yolo_pose import PoseLabel

    faces, failed = faces_from_workspace(ws, type_ids)
    if not faces:
        why = "; ".join(f"image {i} gauge {g}: {m}" for i, g, m in failed) or "no labelled gauge of that type"
        raise FaceError(f"no face to clone ({why})")
    photos = []
    for image_id in sorted({i for i, _, _ in faces}) if include_photos else ():
        labels = [
            PoseLabel(0, inst.box_xyxy, inst.keypoints[:, :2], inst.keypoints[:, 2].astype(int))
            for inst in ws.instances(image_id)
        ]
        photos.append((f"photo_{ws.image(image_id).sha256[:16]}", ws.load(image_id), labels))
    counts = write_clone_set(out, [f for *_, f in faces], n=n, photos=photos, **options)
    return CloneReport(faces=faces, failed=failed, counts=counts)
