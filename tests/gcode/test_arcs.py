"""G2/G3 geometry: centres, sweeps, chord counts and tolerance, exact lengths."""

from __future__ import annotations

import math
import random

import pytest

from gcode_fbs.gcode.arcs import arc_chords, arc_length_mm, center_from_radius, chord_count, sweep_rad


def _dist(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1])


def test_quarter_circle_sweep_and_length():
    # (10, 0) -> (0, 10) about the origin, CCW: +pi/2; CW: -3pi/2.
    assert sweep_rad((10, 0), (0, 10), (0, 0), clockwise=False) == pytest.approx(math.pi / 2, abs=1e-15)
    assert sweep_rad((10, 0), (0, 10), (0, 0), clockwise=True) == pytest.approx(-1.5 * math.pi, abs=1e-15)
    assert arc_length_mm((10, 0), (0, 10), (0, 0), False) == pytest.approx(5 * math.pi, rel=1e-15)


@pytest.mark.parametrize("clockwise", [False, True])
def test_full_circle_when_end_points_coincide(clockwise):
    s = sweep_rad((3, 4), (3, 4), (0, 0), clockwise)
    assert s == pytest.approx(-2 * math.pi if clockwise else 2 * math.pi, abs=1e-15)
    assert sweep_rad((3, 4), (3, 4), (0, 0), clockwise, turns=3) == pytest.approx(3 * s, abs=1e-12)


@pytest.mark.parametrize("clockwise", [False, True])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_r_form_centre_is_equidistant_and_on_the_right_side(clockwise, sign):
    rng = random.Random(7)
    for _ in range(200):
        p0 = (rng.uniform(-50, 50), rng.uniform(-50, 50))
        p1 = (rng.uniform(-50, 50), rng.uniform(-50, 50))
        d = _dist(p0, p1)
        if d < 1e-3:
            continue
        r = sign * rng.uniform(0.5 * d * 1.0001, 3 * d)
        c, clamped = center_from_radius(p0, p1, r, clockwise)
        assert not clamped
        assert _dist(c, p0) == pytest.approx(abs(r), rel=1e-9)
        assert _dist(c, p1) == pytest.approx(abs(r), rel=1e-9)
        swept = abs(sweep_rad(p0, p1, c, clockwise))
        # R > 0: at most 180 degrees; R < 0: more than 180 degrees.
        if sign > 0:
            assert swept <= math.pi + 1e-9
        else:
            assert swept >= math.pi - 1e-9


def test_r_form_known_centre_and_errors():
    # CCW from (0,0) to (10,0) with R 5: a semicircle centred at (5, 0).
    c, clamped = center_from_radius((0, 0), (10, 0), 5.0, False)
    assert c == pytest.approx((5.0, 0.0), abs=1e-12) and not clamped
    # CCW short arc from (0,0) to (10,0), R = 5 sqrt 2: centre left of travel, i.e. (5, 5).
    c, _ = center_from_radius((0, 0), (10, 0), 5 * math.sqrt(2), False)
    assert c == pytest.approx((5.0, 5.0), abs=1e-12)
    c, _ = center_from_radius((0, 0), (10, 0), 5 * math.sqrt(2), True)
    assert c == pytest.approx((5.0, -5.0), abs=1e-12)
    c, _ = center_from_radius((0, 0), (10, 0), -5 * math.sqrt(2), False)
    assert c == pytest.approx((5.0, -5.0), abs=1e-12)
    _, clamped = center_from_radius((0, 0), (10, 0), 4.0, False)
    assert clamped
    with pytest.raises(ValueError):
        center_from_radius((1, 1), (1, 1), 5.0, False)
    with pytest.raises(ValueError):
        center_from_radius((0, 0), (1, 1), 0.0, False)


@pytest.mark.parametrize("tol", [1e-4, 1e-3, 0.01, 0.1])
def test_chords_stay_within_tolerance_and_are_minimal(tol):
    rng = random.Random(11)
    for _ in range(100):
        r = rng.uniform(0.2, 80)
        a0 = rng.uniform(-math.pi, math.pi)
        a1 = rng.uniform(-math.pi, math.pi)
        c = (rng.uniform(-10, 10), rng.uniform(-10, 10))
        p0 = (c[0] + r * math.cos(a0), c[1] + r * math.sin(a0))
        p1 = (c[0] + r * math.cos(a1), c[1] + r * math.sin(a1))
        cw = rng.random() < 0.5
        pts, fr, lengths = arc_chords(p0, p1, c, cw, tol)
        assert pts[-1] == (p1[0], p1[1]) and fr[-1] == 1.0
        prev = p0
        for p in pts:
            assert _dist(p, c) == pytest.approx(r, rel=1e-9)
            # Sagitta of the chord: r - distance of the chord midpoint from the centre.
            mid = ((prev[0] + p[0]) / 2, (prev[1] + p[1]) / 2)
            assert r - _dist(mid, c) <= tol * (1 + 1e-9)
            prev = p
        n = len(pts)
        sweep = abs(sweep_rad(p0, p1, c, cw))
        # One chord fewer would exceed the tolerance.
        if n > 1:
            step = sweep / (n - 1)
            assert step > math.pi or r * (1 - math.cos(step / 2)) > tol
        assert sum(lengths) == pytest.approx(r * sweep, rel=1e-12)


def test_chord_count_edge_cases():
    assert chord_count(0.0, math.pi, 0.01) == 1
    # Tolerance larger than the radius: half circles are enough.
    assert chord_count(1.0, 2 * math.pi, 5.0) == 2
    with pytest.raises(ValueError):
        chord_count(1.0, 1.0, 0.0)


def test_spiral_when_radii_differ_ends_exactly_at_the_end_point():
    pts, fr, lengths = arc_chords((10, 0), (0, 10.5), (0, 0), False, 0.01)
    assert pts[-1] == (0.0, 10.5)
    radii = [math.hypot(*p) for p in pts]
    assert all(b >= a for a, b in zip(radii, radii[1:]))
    # Length between the circles of radius 10 and 10.5 over a quarter turn.
    assert 5 * math.pi < sum(lengths) < 5.25 * math.pi + 0.5
