"""The writing world's core: trajectories, brush, W(.), fast writer, datasets."""
import gzip
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.brush import BrushModel
from sim.camera import Camera
from sim.datasets import DatasetError, load_digits, load_idx, stratified_split
from sim.fast_writer import FastWriter, TrackingModel
from sim.trajectory import BoardMapping, TrajectoryError, as_batch, clip_to_bounds
from sim.writers import make_writer


def test_eq8_board_mapping_is_exact():
    m = BoardMapping(x_S=0.4, y_S=-0.1, z_S=0.02, gamma=0.003)
    q = m.to_board([[10.0, 20.0, 2.5]])
    np.testing.assert_allclose(q, [[0.4 + 0.03, -0.1 + 0.06, 0.02 + 0.0075]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m.to_paper(q), [[10.0, 20.0, 2.5]], atol=1e-12)
    with pytest.raises(ValueError, match="gamma"):
        BoardMapping(gamma=0.0)


@pytest.mark.parametrize("bad, match", [
    (np.full((2, 6, 3), np.nan, np.float32), "non-finite"),
    (np.zeros((2, 6, 2)), "shape"),
    (np.zeros((2, 3, 6, 3)), "shape"),
    ([["a", "b", "c"]], "not numeric"),
])
def test_bad_trajectories_raise_clear_errors(bad, match):
    with pytest.raises(TrajectoryError, match=match):
        FastWriter().write(bad)


def test_wrong_point_count_and_infinity_are_named():
    xi = np.full((1, 6, 3), 5.0, np.float32)
    xi[0, 2, 1] = np.inf
    with pytest.raises(TrajectoryError, match="point 2, coordinate y"):
        as_batch(xi)
    with pytest.raises(TrajectoryError, match="expects 6"):
        FastWriter().write(np.ones((1, 5, 3)))


def test_clip_to_paper_bounds():
    xi = clip_to_bounds(np.array([[[-3, 40, 9], [5, 5, -1]]], np.float32))
    np.testing.assert_array_equal(xi, [[[0, 28, 5], [5, 5, 0]]])


def test_pen_up_segments_leave_no_ink():
    brush = BrushModel()
    # pressed from (4,4) to (8,4); lifted at (20,20), (22,22), (24,24): the pen rises along
    # (8,4)->(20,20), leaving the board part-way (e: 3 -> -lift), and stays up after (20,20)
    w = FastWriter()
    xi = np.array([[[4, 4, 3], [8, 4, 3], [20, 20, 0], [22, 22, 0], [24, 24, 0], [24, 24, 0]]], np.float32)
    paths, _ = w.trace(xi)
    ink = brush.render(paths)[0]
    s, m = brush.px_per_unit, brush.margin
    for x, y in [(18.8, 18.4), (20, 20), (21, 21), (22, 22), (23, 23), (24, 24)]:
        r = int((y + m) * s)
        c = int((x + m) * s)
        assert ink[r - 2:r + 3, c - 2:c + 3].max() == 0.0, (x, y)
    assert ink[int((4 + m) * s), int((6 + m) * s)] == 1.0  # the pressed part is inked
    assert ink[int((8 + m) * s), int((11 + m) * s)] > 0.5  # the brush still touches early on
    # all pen-up: nothing on the board, an empty image
    res = w.write(np.zeros((1, 6, 3), np.float32) + [10, 10, 0])
    assert res.empty[0] and res.images.max() == 0.0


def test_pressure_increases_stroke_width_monotonically():
    brush = BrushModel()
    areas = []
    for p in [0.25, 0.5, 1, 2, 3, 4, 5]:
        path = np.array([[[6, 14, p], [22, 14, p]]], np.float32)
        areas.append(brush.render(path).sum())
    assert all(b > a for a, b in zip(areas, areas[1:])), areas
    # width measured across the stroke grows too
    widths = [(brush.render(np.array([[[6, 14, p], [22, 14, p]]], np.float32))[0][:, 30] > 0.5).sum()
              for p in [0.5, 2.5, 5]]
    assert widths[0] < widths[1] < widths[2], widths


def _mnist_props(images):
    ys, xs = np.mgrid[0:28, 0:28]
    for img in images[:, 0]:
        assert img.shape == (28, 28)
        assert img.min() >= 0.0 and img.max() <= 1.0
        m = img.sum()
        cy, cx = (img * ys).sum() / m, (img * xs).sum() / m
        assert abs(cy - 14.0) < 1.0 and abs(cx - 14.0) < 1.0, (cy, cx)
        rows, cols = np.flatnonzero((img > 0).any(1)), np.flatnonzero((img > 0).any(0))
        assert rows[-1] - rows[0] + 1 <= 21 and cols[-1] - cols[0] + 1 <= 21  # 20x20 box (+1 AA)
        assert max(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1) >= 19  # and fitted to it


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_w_output_has_mnist_properties(seed):
    rng = np.random.default_rng(seed)
    xi = np.concatenate([rng.uniform(0, 28, (16, 6, 2)), rng.uniform(0.1, 5, (16, 6, 1))], -1)
    res = FastWriter().write(xi)
    assert res.images.shape == (16, 1, 28, 28) and res.images.dtype == np.float32
    _mnist_props(res.images[~res.empty])


def test_fused_fast_path_equals_capture_then_w(rng):
    xi = np.concatenate([rng.uniform(0, 28, (64, 6, 2)), rng.uniform(0, 5, (64, 6, 1))], -1)
    a = FastWriter().write(xi)
    b = FastWriter(keep_captures=True).write(xi)
    np.testing.assert_allclose(a.images, b.images, atol=1e-5)
    np.testing.assert_array_equal(a.empty, b.empty)
    assert b.captures.shape[1] > 28  # the board is finer than the 28x28 image


def test_camera_is_translation_invariant_and_inverts(rng):
    brush, cam = BrushModel(), Camera()
    path = np.array([[[8, 8, 2], [18, 10, 3], [12, 22, 2]]], np.float32)
    a, _ = cam(1 - brush.render(path))
    # a shift by whole board pixels changes nothing; any other shift only the pixel phase
    b, _ = cam(1 - brush.render(path + np.array([4, -2, 0], np.float32)))  # 1.5 px per unit
    np.testing.assert_allclose(a, b, atol=1e-5)
    c, _ = cam(1 - brush.render(path + np.array([3.3, -2.7, 0], np.float32)))
    iou = ((a > 0.5) & (c > 0.5)).sum() / ((a > 0.5) | (c > 0.5)).sum()
    assert iou > 0.8 and np.abs(a - c).mean() < 0.05
    blank, empty = cam(np.ones((1, 40, 40), np.float32))
    assert empty[0] and blank.max() == 0


def test_tracking_model_rounds_corners_but_keeps_endpoints():
    tm = TrackingModel(substeps=8, lag=0.5)
    wp = np.array([[[0, 0, 1], [10, 0, 1], [10, 10, 1]]], np.float32)
    path = tm.follow(wp)
    assert path.shape == (1, 17, 3)
    np.testing.assert_allclose(path[0, 0], wp[0, 0])
    corner = np.linalg.norm(path[0, :, :2] - [10, 0], axis=1).min()
    assert corner > 0.5  # the corner is cut
    assert TrackingModel().follow(wp) is wp  # lag 0 traces the polyline exactly
    with pytest.raises(ValueError, match="lag"):
        TrackingModel(lag=1.0)


def test_make_writer_rejects_unknown_names():
    with pytest.raises(ValueError, match="fast, arm"):
        make_writer("pen")


def test_mnist_has_500_per_numeral_and_known_statistics(mnist):
    assert len(mnist) == 5000
    assert np.bincount(mnist.labels).tolist() == [500] * 10
    assert 0.125 < mnist.images.mean() < 0.137  # MNIST mean intensity ~0.131
    assert mnist.images.max() == 1.0 and mnist.images.min() == 0.0
    ys = np.arange(28)
    m = mnist.images[:, 0].sum((1, 2))
    cy = (mnist.images[:, 0].sum(2) * ys).sum(1) / m
    assert abs(cy.mean() - 14.0) < 0.1  # the convention W(.) reproduces


def test_split_is_reproducible_and_stratified(mnist):
    tr, te = stratified_split(mnist, 0.2, seed=3)
    tr2, te2 = stratified_split(mnist, 0.2, seed=3)
    np.testing.assert_array_equal(te.labels, te2.labels)
    assert np.bincount(te.labels).tolist() == [100] * 10 and len(tr) == 4000
    assert not np.array_equal(stratified_split(mnist, 0.2, seed=4)[1].images, te.images)


def _write_idx(path, arr, gz=False):
    head = struct.pack(">BBBB", 0, 0, 8, arr.ndim) + struct.pack(">" + "I" * arr.ndim, *arr.shape)
    data = head + arr.astype(np.uint8).tobytes()
    (gzip.open if gz else open)(path, "wb").write(data)


def test_idx_loading_and_clear_errors(tmp_path, mnist):
    imgs = (mnist.images[:20, 0] * 255).round().astype(np.uint8)
    _write_idx(tmp_path / "img.gz", imgs, gz=True)
    _write_idx(tmp_path / "lab", mnist.labels[:20])
    d = load_digits(tmp_path / "img.gz", tmp_path / "lab")
    np.testing.assert_allclose(d.images, mnist.images[:20], atol=1 / 255)
    with pytest.raises(DatasetError, match="not found"):
        load_idx(tmp_path / "missing", tmp_path / "lab")
    (tmp_path / "junk").write_bytes(b"hello world")
    with pytest.raises(DatasetError, match="bad magic"):
        load_idx(tmp_path / "junk", tmp_path / "lab")
    with pytest.raises(DatasetError, match="20 images"):
        _write_idx(tmp_path / "lab2", mnist.labels[:7])
        load_idx(tmp_path / "img.gz", tmp_path / "lab2")
    with pytest.raises(DatasetError, match="both"):
        load_digits(tmp_path / "img.gz")


def test_preview_writes_a_png(tmp_path):
    from sim.preview import preview

    out = preview(tmp_path / "p.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
