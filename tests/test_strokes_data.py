"""Real Chinese strokes from KanjiVG: path parsing, the seven types, samples, the loop camera."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.brush import BrushModel
from sim.strokes.dataset import load_strokes, normalise_centreline
from sim.strokes.kanjivg import available, iter_svg_strokes, kanjivg_dir
from sim.strokes.loop_camera import LoopCamera
from sim.strokes.svg import KanjiVGError, arc_length, parse_path, resample
from sim.strokes.types import (PAPER_001_TYPES, PAPER_002_TYPES, STROKE_NAMES, STROKE_TYPES, StrokeTypeError,
                               resolve_types, stroke_type)
from sim.fast_writer import FastWriter


@pytest.fixture(scope="module")
def strokes():
    return load_strokes(per_type=500, seed=0)


# ------------------------------------------------------------------ SVG path parsing


def test_cubic_bezier_hits_its_end_points_and_midpoint():
    poly = parse_path("M10,20C10,30,30,30,30,20", samples_per_curve=16)
    np.testing.assert_allclose(poly[0], [10, 20])
    np.testing.assert_allclose(poly[-1], [30, 20])
    # B(1/2) = (P0 + 3 P1 + 3 P2 + P3) / 8
    np.testing.assert_allclose(poly[8], [(10 + 30 + 90 + 30) / 8, (20 + 90 + 90 + 20) / 8])


def test_relative_commands_and_implicit_repeats_are_resolved():
    # "c" relative to the current point, repeated without a letter; "s" reflects the control
    a = parse_path("M1,1c1,0,2,0,3,0 1,0,2,0,3,0", 4)
    np.testing.assert_allclose(a[-1], [7, 1])
    np.testing.assert_allclose(a[4], [4, 1])
    b = parse_path("M0,0C0,1,1,1,1,0S2,-1,2,0", 8)
    # the smooth curve's first control point is (1,0) + ((1,0) - (1,1)) = (1,-1): B(1/2) y
    np.testing.assert_allclose(b[-1], [2, 0])
    np.testing.assert_allclose(b[12], [1.5, -0.75])  # (P0 + 3 P1 + 3 P2 + P3)/8 for (1,0),(1,-1),(2,-1),(2,0)
    c = parse_path("m5,5 3,0 h2 v-4 l-1,-1 L0,0 H4 V2 z", 4)
    np.testing.assert_allclose(c, [[5, 5], [8, 5], [10, 5], [10, 1], [9, 0], [0, 0], [4, 0], [4, 2], [5, 5]])


def test_quadratic_bezier_is_raised_exactly():
    q = parse_path("M0,0Q1,2,2,0", 2)
    np.testing.assert_allclose(q[1], [1, 1])  # B(1/2) = (P0 + 2 Q + P2) / 4


@pytest.mark.parametrize("d, match", [("L1,2", "move"), ("M1,2C3,4", "missing numbers"),
                                      ("M1,2A1,1,0,0,1,3,3", "arcs")])
def test_bad_paths_raise_clear_errors(d, match):
    with pytest.raises(KanjiVGError, match=match):
        parse_path(d)


@given(st.lists(st.tuples(st.floats(-50, 150), st.floats(-50, 150)), min_size=2, max_size=12),
       st.integers(2, 64))
@settings(max_examples=60, deadline=None)
def test_resample_keeps_ends_and_spaces_points_evenly(pts, n):
    poly = np.array(pts)
    if arc_length(poly) < 1e-3:
        return
    r = resample(poly, n)
    assert r.shape == (n, 2)
    np.testing.assert_allclose(r[0], poly[0], atol=1e-9)
    np.testing.assert_allclose(r[-1], poly[-1], atol=1e-6)
    assert arc_length(r) <= arc_length(poly) + 1e-6  # chords never outrun the polyline


def test_a_real_kanjivg_file_parses_in_stroke_order():
    strokes = list(iter_svg_strokes(kanjivg_dir() / "06c38.svg"))  # 永: five strokes
    assert [s.kvg_type for s in strokes] == ["㇔", "㇆/㇚", "㇇", "㇒", "㇏"]
    np.testing.assert_allclose(strokes[0].polyline[0], [45.5, 13.25])  # its "M45.5,13.25"


# ------------------------------------------------------------------ the seven types


def test_both_papers_types_have_enough_distinct_strokes_each():
    counts = {n: available(n) for n in STROKE_NAMES}
    assert set(counts) == {"horizontal", "short_left_falling", "horizontal_left_falling", "right_falling",
                           "long_left_falling", "vertical_turn_right_hook", "horizontal_hook"}
    assert min(counts.values()) >= 800, counts  # the studies' per_type
    assert set(PAPER_001_TYPES) | set(PAPER_002_TYPES) == set(STROKE_NAMES)
    assert "horizontal_hook" in PAPER_002_TYPES and "horizontal_hook" not in PAPER_001_TYPES


def test_type_mapping_names_kanjivg_types():
    assert STROKE_TYPES["horizontal"].kvg_types == ("㇐",)
    assert STROKE_TYPES["right_falling"].kvg_types == ("㇏",)
    assert STROKE_TYPES["horizontal_left_falling"].kvg_types == ("㇇",)
    assert STROKE_TYPES["vertical_turn_right_hook"].kvg_types == ("㇟",)
    assert STROKE_TYPES["horizontal_hook"].kvg_types == ("㇖", "㇖a", "㇖b")
    short, long_ = STROKE_TYPES["short_left_falling"], STROKE_TYPES["long_left_falling"]
    assert short.kvg_types == long_.kvg_types == ("㇒",)
    assert short.length[1] <= long_.length[0]  # disjoint lengths: no stroke is both


@pytest.mark.parametrize("bad", ["vertical", "vertical hook", "", "left_falling"])
def test_bad_stroke_type_names_list_the_valid_ones(bad):
    with pytest.raises(StrokeTypeError) as err:
        stroke_type(bad)
    for name in STROKE_NAMES:
        assert name in str(err.value)
    assert isinstance(err.value, ValueError)
    with pytest.raises(StrokeTypeError, match="valid stroke types"):
        load_strokes(["horizontal", bad], per_type=5)


def test_stroke_names_are_forgiving_about_spelling():
    assert stroke_type("Vertical, turn-right and hook").name == "vertical_turn_right_hook"
    assert stroke_type("horizontal and left-falling").name == "horizontal_left_falling"
    assert resolve_types("right-falling, horizontal,right_falling") == ("right_falling", "horizontal")
    assert stroke_type("Horizontal hook").name == "horizontal_hook"  # paper 002's type


def test_asking_for_more_strokes_than_exist_is_refused():
    with pytest.raises(ValueError, match="only .* distinct"):
        load_strokes(["vertical_turn_right_hook"], per_type=100000)


# ------------------------------------------------------------------ samples


def test_samples_are_images_of_the_brushed_centreline(strokes):
    assert strokes.images.shape == (7 * 500, 1, 28, 28)
    assert np.bincount(strokes.labels).tolist() == [500] * 7
    assert strokes.images.min() >= 0 and strokes.images.max() == pytest.approx(1.0)
    assert (strokes.images.reshape(len(strokes), -1).max(1) > 0.99).all()  # none empty
    # W(.): centre of mass at pixel (14, 14), as MNIST
    img = strokes.images[:, 0]
    ys, xs = np.mgrid[0:28, 0:28]
    m = img.sum((1, 2))
    np.testing.assert_allclose((img * ys).sum((1, 2)) / m, 14.0, atol=0.3)
    np.testing.assert_allclose((img * xs).sum((1, 2)) / m, 14.0, atol=0.3)
    # the image is exactly what the fast writer's brush and camera make of the centreline
    paths = np.concatenate([strokes.centrelines[:7], strokes.pressures[:7, :, None]], -1)
    np.testing.assert_array_equal(FastWriter().images(paths)[0], strokes.images[:7])


def test_centrelines_are_normalised_into_the_writing_frame(strokes):
    c = strokes.centrelines
    span = c.max(1) - c.min(1)
    np.testing.assert_allclose(span.max(1), 20.0, atol=1e-4)
    np.testing.assert_allclose((c.max(1) + c.min(1)) / 2, 14.0, atol=1e-4)
    assert (strokes.pressures > 0).all() and (strokes.pressures <= 5).all()
    # the character-frame centreline is the same curve, only scaled and moved
    np.testing.assert_allclose(normalise_centreline(strokes.char_centrelines), c, atol=1e-3)


def test_writing_directions_are_the_human_ones(strokes):
    """KanjiVG stores each stroke as written: a horizontal runs left to right, a right-falling
    stroke down to the right, a left-falling one down to the left, the hook starts at the top."""
    def frac(name, cond):
        s = strokes.of(name)
        return cond(s.starts, s.ends, s.start_directions).mean()

    assert frac("horizontal", lambda a, b, d: b[:, 0] > a[:, 0]) > 0.99
    assert frac("right_falling", lambda a, b, d: (b[:, 0] > a[:, 0]) & (b[:, 1] > a[:, 1])) > 0.95
    for lf in ("short_left_falling", "long_left_falling"):
        assert frac(lf, lambda a, b, d: (b[:, 0] < a[:, 0]) & (b[:, 1] > a[:, 1])) > 0.95
    assert frac("vertical_turn_right_hook", lambda a, b, d: d[:, 1] > 0.7) > 0.95  # starts downwards
    assert frac("horizontal_left_falling", lambda a, b, d: d[:, 0] > 0.7) > 0.95  # starts rightwards
    assert frac("horizontal_hook", lambda a, b, d: (d[:, 0] > 0.7) & (b[:, 1] > a[:, 1])) > 0.95  # right, then down
    np.testing.assert_allclose(np.linalg.norm(strokes.start_directions, axis=1), 1.0, atol=1e-5)


def test_short_and_long_left_falling_strokes_differ_in_length(strokes):
    short, long_ = strokes.of("short_left_falling"), strokes.of("long_left_falling")
    assert short.lengths.max() < STROKE_TYPES["short_left_falling"].length[1]
    assert long_.lengths.min() >= STROKE_TYPES["long_left_falling"].length[0]


def test_the_same_seed_gives_the_same_strokes():
    a = load_strokes(["right_falling"], per_type=50, seed=3)
    b = load_strokes(["right_falling"], per_type=50, seed=3)
    c = load_strokes(["right_falling"], per_type=50, seed=4)
    np.testing.assert_array_equal(a.images, b.images)
    assert list(a.sources) == list(b.sources)
    assert list(a.sources) != list(c.sources)


def test_a_types_strokes_do_not_depend_on_the_other_types_asked_for():
    alone = load_strokes(["right_falling"], per_type=30, seed=3)
    among = load_strokes(["horizontal", "right_falling"], per_type=30, seed=3).of("right_falling")
    assert list(alone.sources) == list(among.sources)
    np.testing.assert_array_equal(alone.images, among.images)


def test_split_is_stratified_and_disjoint(strokes):
    tr, te = strokes.split(0.25, seed=0)
    assert np.bincount(te.labels).tolist() == [125] * 7
    assert not set(tr.sources) & set(te.sources)


# ------------------------------------------------------------------ the loop camera


def test_loop_camera_sees_a_dot_where_it_was_written():
    cam = LoopCamera(threshold=None)
    for x, y in [(5.5, 20.5), (14.0, 14.0), (25.5, 3.5)]:
        img = cam(np.array([[[x, y, 3.0]]], np.float32))[0, 0]
        ys, xs = np.mgrid[0:28, 0:28] + 0.5
        cy, cx = (img * ys).sum() / img.sum(), (img * xs).sum() / img.sum()
        assert abs(cx - x) < 0.05 and abs(cy - y) < 0.05  # pixel (i, j) covers [j, j+1] x [i, i+1]


def test_loop_camera_preserves_ink_mass_and_binarises():
    brush = BrushModel()
    path = np.array([[[4, 4, 2.0], [20, 10, 3.0], [12, 24, 1.0]]], np.float32)
    ink = brush.render(path)[0]
    img = LoopCamera(threshold=None)(path)[0, 0]
    # area averaging: total ink in paper units^2 is kept (board pixel = 1/1.5^2 unit^2)
    assert img.sum() == pytest.approx(ink.sum() / brush.px_per_unit ** 2, rel=1e-4)
    binary = LoopCamera()(path)
    assert set(np.unique(binary)) <= {0.0, 1.0}
    trimmed = LoopCamera(view="trimmed", threshold=None)(path)
    np.testing.assert_allclose(trimmed, FastWriter(keep_captures=True).images(path)[0], atol=1e-6)  # W(.)
    with pytest.raises(ValueError, match="frame, trimmed"):
        LoopCamera(view="zoom")
