import cv2
import numpy as np

from datasets.augment import RECIPE_STEPS, augment, build_recipe, copy_paste, occlude
from datasets.yolo_pose import PoseLabel

KP = np.array([[120.0, 260.0], [200.0, 110.0], [290.0, 250.0], [205.0, 200.0], [250.0, 150.0]])


def _dots(kp: np.ndarray, wh=(400, 320)) -> np.ndarray:
    img = np.zeros((wh[1], wh[0], 3), np.uint8)
    for x, y in kp:
        cv2.circle(img, (int(round(x * 16)), int(round(y * 16))), 3 * 16, (255, 255, 255), -1, cv2.LINE_AA, 4)
    return img


def _label(kp=KP):
    return PoseLabel(0, np.array([90.0, 80, 320, 290]), kp.copy(), np.array([2, 2, 2, 2, 2]))


def _centroid(img: np.ndarray, xy: np.ndarray, r: int = 6) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)
    x0, y0 = int(xy[0]) - r, int(xy[1]) - r
    win = g[max(y0, 0) : y0 + 2 * r + 1, max(x0, 0) : x0 + 2 * r + 1]
    win = np.clip(win - np.median(g), 0, None)
    ys, xs = np.mgrid[0 : win.shape[0], 0 : win.shape[1]]
    return np.array([(win * xs).sum() / win.sum() + max(x0, 0), (win * ys).sum() / win.sum() + max(y0, 0)])


def test_every_recipe_step_is_present():
    names = [type(t).__name__ for t in build_recipe(seed=0).transforms]
    for step, cls in RECIPE_STEPS.items():
        assert cls in names or (step == "occlusion" and callable(occlude)), step


def test_keypoints_move_with_the_image():
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(40):
        img, labels = augment(_dots(KP), [_label()], rng, occlusion_p=0.0)
        for (x, y), v in zip(labels[0].keypoints, labels[0].visibility, strict=True):
            if v == 2 and 8 < x < img.shape[1] - 8 and 8 < y < img.shape[0] - 8:
                errs.append(np.linalg.norm(_centroid(img, np.array([x, y])) - [x, y]))
    assert len(errs) > 100
    assert np.median(errs) < 0.6 and np.percentile(errs, 95) < 1.5


def test_points_leaving_the_frame_are_marked_not_labelled():
    rng = np.random.default_rng(1)
    near_edge = KP.copy()
    near_edge[0] = [2.0, 2.0]
    seen_out = False
    for _ in range(60):
        img, labels = augment(_dots(near_edge), [_label(near_edge)], rng, strength=2.0, occlusion_p=0.0)
        for lb in labels:
            out = (lb.keypoints[:, 0] < 0) | (lb.keypoints[:, 0] >= img.shape[1])
            out |= (lb.keypoints[:, 1] < 0) | (lb.keypoints[:, 1] >= img.shape[0])
            assert np.all(lb.visibility[out] == 0)
            seen_out |= bool(out.any())
            assert len(lb.visibility) == 5  # never dropped
    assert seen_out


def test_occlusion_marks_covered_points_occluded():
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(200):
        img, labels = occlude(_dots(KP), [_label()], rng, area_frac=0.05)
        vis = labels[0].visibility
        assert set(vis.tolist()) <= {1, 2}
        for (x, y), v in zip(KP, vis, strict=True):
            covered = img[int(y), int(x)].max() < 250
            if v == 1:
                hits += 1
                assert covered
    assert hits > 0


def test_copy_paste_moves_labels_with_the_patch():
    rng = np.random.default_rng(3)
    src = _dots(KP)
    dst = np.full((480, 640, 3), 0, np.uint8)
    wide = PoseLabel(0, np.array([60.0, 50, 350, 310]), KP.copy(), np.array([2, 2, 2, 2, 2]))
    out, labels = copy_paste(src, wide, dst, [], rng, scale_range=(0.8, 1.2))
    assert len(labels) == 1
    for x, y in labels[0].keypoints:
        assert np.linalg.norm(_centroid(out, np.array([x, y])) - [x, y]) < 1.0
