"""Style measurements (oracles.style) move the right way on controlled images."""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oracles import hershey, style
from sim.camera import Camera
from sim.fast_writer import FastWriter


def w_of(ink: np.ndarray) -> np.ndarray:
    """W(.) of an ink image (white ink on black, any size) -> [1, 28, 28]."""
    images, empty = Camera()(1.0 - np.clip(ink, 0, 1)[None].astype(np.float32))
    assert not empty[0]
    return images[0]


def write(points, pressure=2.5) -> np.ndarray:
    """A polyline through ``points`` (x, y) written by the fast writer: [1, 28, 28]."""
    pts = np.asarray(points, np.float32)
    p = np.broadcast_to(np.asarray(pressure, np.float32), (len(pts),))[:, None]
    xi = np.concatenate([pts, p], 1)[None]
    return FastWriter(n_points=len(pts)).write(xi).images[0]


def catmull_rom(points, per_segment=12) -> np.ndarray:
    """A smooth curve through the same points (centripetal-free uniform Catmull-Rom)."""
    p = np.asarray(points, float)
    q = np.concatenate([p[:1], p, p[-1:]])
    out = []
    for i in range(1, len(q) - 2):
        p0, p1, p2, p3 = q[i - 1], q[i], q[i + 1], q[i + 2]
        for t in np.linspace(0, 1, per_segment, endpoint=False):
            out.append(0.5 * (2 * p1 + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t * t
                              + (-p0 + 3 * p1 - 3 * p2 + p3) * t ** 3))
    out.append(p[-1])
    return np.array(out)


def test_measure_returns_every_measurement_in_its_documented_range(mnist):
    rng = np.random.default_rng(0)
    xi = np.concatenate([rng.uniform(3, 25, (300, 6, 2)), rng.uniform(0.3, 5, (300, 6, 1))], -1)
    images = np.concatenate([mnist.images[::25], FastWriter().write(xi.astype(np.float32)).images])
    nums = np.concatenate([mnist.labels[::25], rng.integers(0, 10, 300)])
    m = style.measure(images, nums)
    assert set(m) == set(style.NAMES)
    for name, spec in style.MEASUREMENTS.items():
        v = m[name]
        assert v.shape == (len(images),) and v.dtype == np.float64
        assert np.isfinite(v).all(), name
        assert (v >= spec.low).all() and (v <= spec.high).all(), (name, v.min(), v.max())


def test_empty_image_measures_nan_and_bad_input_is_named():
    m = style.measure(np.zeros((2, 1, 28, 28), np.float32), 3)
    assert all(np.isnan(v).all() for v in m.values())
    with pytest.raises(ValueError, match="images must be"):
        style.measure(np.zeros((2, 27, 28)))
    with pytest.raises(ValueError, match="numerals must lie in 0..9"):
        style.measure(np.zeros((1, 28, 28)), 10)
    with pytest.raises(ValueError, match="one numeral per image"):
        style.measure(np.zeros((3, 28, 28)), [1, 2])
    with pytest.raises(ValueError, match="NaN"):
        style.measure(np.full((1, 28, 28), np.nan))


def test_shear_raises_slant_monotonically(mnist):
    """x' = x + s (y_c - y) adds s to tan(slant) = -mu_xy / mu_yy (up to resampling)."""
    rng = np.random.default_rng(1)
    shears = np.round(np.arange(-0.5, 0.51, 0.1), 2)
    for i in rng.choice(len(mnist), 20, replace=False):
        big = cv2.resize(mnist.images[i, 0], (112, 112), interpolation=cv2.INTER_LINEAR)
        sheared = []
        for s in shears:
            m = np.array([[1.0, -s, s * 56.0], [0.0, 1.0, 0.0]], np.float32)  # top moves right
            sheared.append(w_of(cv2.warpAffine(big, m, (112, 112), flags=cv2.INTER_LINEAR))[0])
        slant = style.slant(np.stack(sheared))
        assert np.all(np.diff(slant) > 0), (i, slant)
        gain = np.tan(np.radians(slant)) - shears
        assert np.ptp(gain) < 0.08, (i, gain)  # the shear adds to tan(slant) one for one


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 4999))
def test_mirroring_negates_slant_and_keeps_aspect(mnist, i):
    img = mnist.images[i]
    mirrored = img[..., ::-1]
    assert style.slant(mirrored)[0] == pytest.approx(-style.slant(img)[0], abs=1e-9)
    assert style.aspect(mirrored)[0] == pytest.approx(style.aspect(img)[0], rel=1e-9)


# corners that turn by up to about 120 degrees; see the note in test_sharpness_limits
CORNERED = {
    "triangle": [(14, 3), (24, 22), (4, 22), (14, 3)],
    "square": [(5, 5), (23, 5), (23, 23), (5, 23), (5, 5)],
    "pentagon": [(14, 3), (22, 10), (20, 22), (10, 23), (6, 10), (14, 3)],
    "V": [(5, 4), (14, 24), (23, 4)],
    "N": [(6, 24), (6, 4), (22, 24), (22, 4)],
    "Z": [(5, 5), (23, 5), (5, 23), (23, 23)],
    "seven": [(6, 4), (22, 4), (12, 25)],
    "four": [(18, 25), (18, 4), (5, 18), (24, 18)],
    "L": [(8, 3), (8, 24), (22, 24)],
}


@pytest.mark.parametrize("name", sorted(CORNERED))
def test_polyline_with_corners_is_sharper_than_smooth_curve_through_same_points(name):
    rng = np.random.default_rng(sorted(CORNERED).index(name))
    for j in range(4):
        pts = np.asarray(CORNERED[name], float) + (rng.normal(0, 1.0, (len(CORNERED[name]), 2)) if j else 0)
        pressure = 2.5 if j == 0 else rng.uniform(1.5, 3.5)
        poly = write(pts, pressure)
        smooth = write(catmull_rom(pts), pressure)
        s_poly, s_smooth = style.sharpness(np.stack([poly, smooth]))
        assert s_poly > s_smooth, (name, j, s_poly, s_smooth)


def test_sharpness_of_straight_stroke_is_zero_and_corner_raises_it():
    straight = write([(14, 3), (14, 25)])
    bent = write([(8, 3), (19, 14), (8, 25)])  # a right-angle corner
    blunt = write([(11, 3), (16, 14), (11, 25)])  # a corner of about 48 degrees
    s = style.sharpness(np.stack([straight, bent, blunt]))
    assert s[0] == 0.0
    assert s[1] > s[2] > 0.0


def test_hershey_digit_is_more_print_like_than_mnist_digits(mnist):
    """Printed glyphs in a font the templates do not use (PLAIN), and SIMPLEX at another size
    and weight than the templates', beat at least 98% of the real digits of each numeral."""
    for n in range(10):
        real = style.print_likeness(mnist.of(n), n)
        for font, thick, scale in (("PLAIN", 5, 3.0), ("SIMPLEX", 4, 2.5)):
            printed = style.print_likeness(hershey.hershey_glyph(n, font, thickness=thick, scale=scale), n)[0]
            assert (real < printed).mean() >= 0.98, (n, font, printed, np.quantile(real, 0.98))


def test_print_likeness_of_a_template_is_one_and_falls_with_shear():
    g = hershey.printed_glyphs()[7, 0]
    assert style.print_likeness(g, 7)[0] == pytest.approx(1.0)
    big = cv2.resize(g, (112, 112), interpolation=cv2.INTER_LINEAR)
    values = []
    for s in (0.0, 0.2, 0.4):
        m = np.array([[1.0, -s, s * 56.0], [0.0, 1.0, 0.0]], np.float32)
        values.append(style.print_likeness(w_of(cv2.warpAffine(big, m, (112, 112))), 7)[0])
    assert values[0] > values[1] > values[2]


def test_pressure_raises_thickness_monotonically():
    pts = [(10, 4), (18, 4), (14, 14), (18, 24)]
    imgs = np.stack([write(pts, p) for p in (0.5, 1.5, 2.5, 3.5, 4.5)])
    assert np.all(np.diff(style.thickness(imgs)) > 0)


def test_varying_pressure_raises_contrast():
    pts = [(6, 4), (12, 8), (16, 12), (18, 16), (20, 20), (22, 25)]
    even = write(pts, 2.5)
    varied = write(pts, [0.5, 4.5, 0.5, 4.5, 0.5, 4.5])
    c = style.contrast(np.stack([even, varied]))
    assert c[1] > c[0] + 0.1


def test_aspect_of_rectangles_is_width_over_height_also_when_sheared():
    for w_, h_ in ((40, 80), (80, 80), (80, 40)):
        ink = np.zeros((120, 120), np.float32)
        ink[60 - h_ // 2:60 + h_ // 2, 60 - w_ // 2:60 + w_ // 2] = 1
        assert style.aspect(w_of(ink))[0] == pytest.approx(w_ / h_, rel=0.05)
        m = np.array([[1.0, -0.3, 0.3 * 60], [0.0, 1.0, 0.0]], np.float32)
        sheared = cv2.warpAffine(ink, m, (120, 120))
        assert style.aspect(w_of(sheared))[0] == pytest.approx(w_ / h_, rel=0.05)


def test_roundness_orders_disc_square_and_line():
    disc = np.zeros((112, 112), np.float32)
    cv2.circle(disc, (56, 56), 40, 1.0, -1)
    square = np.zeros((112, 112), np.float32)
    square[16:96, 16:96] = 1
    line = np.zeros((112, 112), np.float32)
    line[10:100, 52:60] = 1
    r = style.roundness(np.stack([w_of(disc), w_of(square), w_of(line)]))
    assert r[0] > 0.95
    assert r[1] == pytest.approx(np.pi / 4, abs=0.04)
    assert r[2] < 0.4


def test_reference_stats_centre_mnist_in_z_units(mnist):
    ref = style.reference_stats()
    z = ref.standardise("thickness", style.thickness(mnist.of(4)), 4)
    assert abs(np.median(z)) < 0.25  # the training split's median is 0 by construction
    assert 0.7 < (np.quantile(z, 0.75) - np.quantile(z, 0.25)) / 1.349 < 1.3
