"""Scale proposals from a dial's numerals (pipeline/numerals.py): parsing the tokens,
the robust fit of value against angle, and rapidocr's bundled models on a real dial
with the network cut."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest

from pipeline.geometry import dial_point
from pipeline.numerals import Token, fit_scale, parse_number, parse_unit, propose_scale

C = np.array([200.0, 210.0])


@pytest.mark.parametrize(
    "text, value",
    [
        ("0", 0.0),
        ("250", 250.0),
        ("-1", -1.0),
        ("−0.5", -0.5),
        ("2,5", 2.5),
        ("1,000", 1000.0),
        ("·200", 200.0),
        (".5", 0.5),
        ("psi", None),
        ("2014a", None),
        ("1-2", None),
        ("", None),
        ("MADE IN CHINA", None),
    ],
)
def test_numbers_are_parsed_and_words_are_not(text, value):
    assert parse_number(text) == value


def test_unit_words_are_recognised():
    assert parse_unit("psi") == "psi" and parse_unit("kPa") == "kPa" and parse_unit("(bar)") == "bar"
    assert parse_unit("kg/cm2") == "kg/cm²" and parse_unit("WIKA") is None and parse_unit("10") is None


def _tokens(values, angles, radius=100.0, extra=()):
    pts = dial_point(np.asarray(angles, float), radius, C)
    toks = [Token(f"{v:g}", p, 0.99) for v, p in zip(values, pts, strict=True)]
    return toks + [Token(t, np.asarray(xy, float), 0.9) for t, xy in extra]


def test_a_clean_scale_gives_its_range_layout_and_direction():
    values = [0, 50, 100, 150, 200, 250, 300]
    angles = np.linspace(-135, 135, 7)
    p = propose_scale(_tokens(values, angles, extra=[("psi", C + (0, 40)), ("HYPRO", C - (0, 40))]), C)
    assert p.ok and (p.min_value, p.max_value, p.unit) == (0, 300, "psi")
    assert p.direction.value == "clockwise" and all(n.used for n in p.numerals)
    assert p.layout.start_deg == pytest.approx(-135, abs=0.05) and p.layout.end_deg == pytest.approx(
        135, abs=0.05
    )


def test_numbers_off_the_scale_are_left_out_and_a_counter_clockwise_scale_is_found():
    values = [0, 10, 20, 30, 40, 50, 60]
    angles = np.linspace(100, -100, 7)  # rising counter-clockwise
    extra = [("2014", C + (5, 45)), ("12345", C + (-30, -20)), ("7", dial_point(40.0, 100.0, C)[0])]
    p = propose_scale(_tokens(values, angles, extra=extra), C)
    assert p.ok and (p.min_value, p.max_value) == (0, 60) and p.direction.value == "counter-clockwise"
    assert {n.text for n in p.numerals if not n.used} == {"2014", "12345", "7"}


def test_the_centre_settles_where_the_numerals_are_evenly_spread():
    values = [0, 1, 2, 3, 4, 5]
    angles = np.linspace(-120, 120, 6)
    off_centre = C + (9.0, -7.0)  # a crop model's centre a few % of the radius off
    p = propose_scale(_tokens(values, angles), off_centre)
    assert (
        p.ok
        and p.layout.start_deg == pytest.approx(-120, abs=0.5)
        and p.layout.end_deg == pytest.approx(120, abs=0.5)
    )


def test_too_few_numerals_scattered_ones_or_a_missed_end_give_no_proposal():
    assert propose_scale([], C).reason == "no numerals read on the dial"
    two = propose_scale(_tokens([0, 100], [-120, 120]), C)
    assert not two.ok and "do not fit one scale" in two.reason
    rng = np.random.default_rng(0)
    scattered = propose_scale(_tokens(rng.integers(0, 999, 6), rng.uniform(0, 360, 6)), C)
    assert not scattered.ok
    # Two numerals missed at the start: the lowest read is two steps short of the start mark.
    values, angles = [100, 150, 200, 250, 300], np.linspace(-45, 135, 5)
    start, end = dial_point([-135.0, 135.0], 100.0, C)
    short = propose_scale(_tokens(values, angles), C, start_xy=start, end_xy=end)
    assert not short.ok and "stop short of the scale's start" in short.reason
    # A start mark between two steps of the scale: no value to carry the scale to.
    between = dial_point([-112.0], 100.0, C)[0]
    short = propose_scale(_tokens(values[1:], angles[1:]), C, start_xy=between, end_xy=end)
    assert not short.ok and "stop short of the scale's start" in short.reason


def test_a_scale_one_numeral_short_of_its_mark_is_carried_on_to_it():
    """The "0" under the needle at rest was not read: the lowest numeral is one step
    short of the start mark, and the fitted line puts a step there: min 0, said."""
    values, angles = [50, 100, 150, 200, 250, 300], np.linspace(-90, 135, 6)
    start, end = dial_point([-135.0, 135.0], 100.0, C)
    p = propose_scale(_tokens(values, angles), C, start_xy=start, end_xy=end)
    assert p.ok and (p.min_value, p.max_value) == (0, 300) and p.extended == ("start",)
    assert p.layout.start_deg == pytest.approx(-135, abs=0.5) and p.to_json()["extended"] == ["start"]
    plain = propose_scale(_tokens(values, angles), C)  # without the marks: the numerals' own range
    assert plain.ok and plain.min_value == 50 and plain.extended == ()
    full = propose_scale(_tokens([0, *values], [-135.0, *angles]), C, start_xy=start, end_xy=end)
    assert full.confidence > p.confidence  # a carried end costs confidence


def test_fit_scale_needs_a_span():
    assert fit_scale(np.array([0.0, 1.0, 2.0]), np.array([0.0, 20.0, 40.0]), np.full(3, 100.0)) is None
    fit = fit_scale(np.array([0.0, 1.0, 2.0, 3.0]), np.array([300.0, 340.0, 20.0, 60.0]), np.full(4, 100.0))
    assert (
        fit is not None
        and fit.slope == pytest.approx(1 / 40)
        and abs((fit.angle_of(1.5) + 180) % 360 - 180) < 1e-9
    )


def test_rapidocr_reads_a_real_dial_with_the_network_cut(monkeypatch):
    import cv2

    from pipeline.numerals import DialOcr

    def no_network(*_a, **_k):
        raise OSError("network cut by the test")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    img = cv2.imread("static/samples/real-1.jpg")  # a 0-300 psi dial, hub near (205, 182)
    ocr = DialOcr()
    tokens = ocr.read_dial(img, np.array([64.0, 41.0, 358.0, 328.0]), np.array([205.0, 182.0]), None)
    assert {"0", "100", "200", "300", "psi"} <= {t.text for t in tokens}
    p = propose_scale(tokens, np.array([205.0, 182.0]))
    assert p.ok and (p.min_value, p.max_value, p.unit) == (0, 300, "psi")
    # About a centre up to 16 px (a fifth of the numerals' radius) off: right or none, never wrong.
    outcomes = set()
    for dx in range(-16, 17, 8):
        for dy in range(-16, 17, 8):
            q = propose_scale(tokens, np.array([205.0 + dx, 182.0 + dy]))
            outcomes.add(
                "none" if not q.ok else "right" if (q.min_value, q.max_value) == (0, 300) else "wrong"
            )
    assert "wrong" not in outcomes and "right" in outcomes


def test_gauge_scale_prints_one_record_per_gauge_and_survives_a_bad_file(tmp_path):
    import json

    from conftest import gauge_main

    bad = tmp_path / "truncated.jpg"
    bad.write_bytes(Path("static/samples/real-1.jpg").read_bytes()[:500])
    rc, out, _ = gauge_main("scale", "static/samples/real-1.jpg", str(bad), "--json")
    recs = [json.loads(line) for line in out.splitlines()]
    assert rc == 1  # one input could not be read
    ok_file = [r for r in recs if r["image"].endswith("real-1.jpg")]
    assert ok_file and {
        "image",
        "gauge_index",
        "box_xyxy",
        "status",
        "reason",
        "min",
        "max",
        "unit",
        "direction",
        "layout",
        "ticks",
        "numerals",
        "confidence",
        "second_scale",
        "time_ms",
    } <= set(ok_file[0])
    assert ok_file[0]["status"] in ("ok", "unavailable") and ok_file[0]["numerals"]
    (broken,) = [r for r in recs if r["image"] == str(bad)]
    assert broken["status"] == "unavailable" and broken["reason"]


def test_a_tie_between_unit_words_goes_to_the_first_read():
    values, angles = [0, 100, 200, 300], np.linspace(-135, 135, 4)
    for first, second in (("psi", "kPa"), ("kPa", "psi")):
        extra = [(first, C + (0, 40)), (second, C - (0, 40))]
        assert propose_scale(_tokens(values, angles, extra=extra), C).unit == first


def test_gauge_read_scale_auto_reads_with_the_numerals_scale_and_says_so(tmp_path):
    """A legible held-out synthetic dial (0-40, needle at 18.58; the benchmark's style) is
    read on the scale its numerals propose; a real sample whose numerals give no
    proposal stays a no-scale reading; a bad file does not stop the batch."""
    import json

    import cv2
    from conftest import gauge_main

    from benchmarks.scale import legible_scene

    scene = legible_scene(30022)
    g = scene.gauges[0]
    assert (g.spec.min_value, g.spec.max_value) == (0.0, 40.0)
    dial = tmp_path / "dial.png"
    cv2.imwrite(str(dial), scene.image)
    bad = tmp_path / "truncated.jpg"
    bad.write_bytes(Path("static/samples/real-1.jpg").read_bytes()[:500])
    rc, out, _ = gauge_main("read", str(dial), str(bad), "--scale", "auto", "--json")
    recs = {Path(r["image"]).name: r for r in map(json.loads, out.splitlines())}
    assert rc == 1 and recs["truncated.jpg"]["reason"] == "bad_image"
    r = recs["dial.png"]
    assert r["scale_proposal"]["status"] == "ok" and (
        r["scale_proposal"]["min"],
        r["scale_proposal"]["max"],
    ) == (
        0.0,
        40.0,
    )
    assert "auto_scale" in r["flags"] and "no_scale" not in r["flags"]
    assert r["status"] == "ok" and abs(r["value"] - g.value) <= 0.02 * 40  # within 2 % of the scale
    rc, out, _ = gauge_main("read", "static/samples/real-1.jpg", "--scale", "auto", "--json")
    for rec in map(json.loads, out.splitlines()):
        if rec["scale_proposal"]["status"] != "ok":
            assert "no_scale" in rec["flags"] and "auto_scale" not in rec["flags"]
    rc, _, err = gauge_main("read", str(tmp_path), "--store", "--scale", "auto")
    assert rc == 2 and "--scale auto" in err


def test_what_is_read_on_the_ring_is_placed_back_where_it_is_on_the_dial():
    """read_ring's geometry, with the OCR engine replaced by one that finds the one dark
    dot in the image it is given: the token comes back where the dot is in the photo, on
    a dial small enough to be read as it is and on one large enough to be shrunk first."""
    from types import SimpleNamespace

    import cv2

    from pipeline.numerals import DialOcr

    def engine(img):  # the centroid of the dark pixels about the darkest one
        dark = img.sum(axis=2) < 300
        y0, x0 = np.unravel_index(np.argmin(img.sum(axis=2)), img.shape[:2])
        ys, xs = np.nonzero(dark[max(y0 - 30, 0) : y0 + 30, max(x0 - 30, 0) : x0 + 30])
        y, x = ys.mean() + max(y0 - 30, 0), xs.mean() + max(x0 - 30, 0)
        box = [[x - 4, y - 4], [x + 4, y - 4], [x + 4, y + 4], [x - 4, y + 4]]
        return SimpleNamespace(boxes=[box], txts=["40"], scores=[0.9])

    ocr = DialOcr.__new__(DialOcr)  # no rapidocr session: the engine above stands in
    ocr.engine = engine
    for radius, size in ((100.0, (480, 640)), (900.0, (3000, 4000))):
        centre = np.array([size[1] / 2 + 3.3, size[0] / 2 - 7.6])
        for angle in (40.0, 200.0, 301.0):
            img = np.full((*size, 3), 230, np.uint8)
            dot = dial_point(angle, 0.9 * radius, centre)[0]
            cv2.circle(
                img,
                tuple(int(v) for v in (dot * 16).round()),
                int(radius * 0.05 * 16),
                (0, 0, 0),
                -1,
                cv2.LINE_AA,
                4,
            )
            (tok,) = ocr.read_ring(img, centre, radius, 190.0)
            assert np.linalg.norm(tok.xy - dot) < 0.0015 * radius + 0.3, (radius, angle, tok.xy, dot)
    assert ocr.read_ring(np.zeros((50, 50, 3), np.uint8), centre, 3.0, 190.0) == []


def test_a_dial_whose_numerals_are_printed_round_it_reads_them_on_the_ring():
    """A legible synthetic dial of the scale benchmark (numerals upright on its face, the
    face turned in the view, so they stand up to some 40° askew on the ring) read round
    the ring by rapidocr itself: the numerals come back at their own dial angles."""
    from benchmarks.scale import legible_scene
    from pipeline.geometry import dial_angle_deg
    from pipeline.numerals import DialOcr

    scene = legible_scene(30002)  # a 0-60 scale, numerals every 10
    g = scene.gauges[0]
    kp = g.keypoints
    radius = float(np.mean(np.linalg.norm(kp[:3] - kp[3], axis=1)))
    gap = float(dial_angle_deg(kp[1][None], kp[3])[0]) + 180.0
    tokens = [
        t for t in DialOcr().read_ring(scene.image, kp[3], radius, gap) if parse_number(t.text) is not None
    ]
    values = {parse_number(t.text) for t in tokens}
    assert len(values & {10, 20, 30, 40, 50}) >= 3, values
    # each numeral at the dial angle its value has on the scale (the marks' angles, linear)
    a0, a1 = dial_angle_deg(kp[[0, 2]], kp[3])
    sweep = (a1 - a0) % 360 if g.spec.direction.value == "clockwise" else -((a0 - a1) % 360)
    for t in tokens:
        v = parse_number(t.text)
        if v in (10, 20, 30, 40, 50):
            want = (a0 + sweep * (v - g.spec.min_value) / (g.spec.max_value - g.spec.min_value)) % 360
            got = dial_angle_deg(t.xy[None], kp[3])[0]
            assert abs((got - want + 180) % 360 - 180) < 8, (t.text, got, want)
