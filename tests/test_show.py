"""``python -m sim.show``: the arm writing, filmed by pybullet's TinyRenderer, as a GIF and a strip."""
import numpy as np
import pytest
from PIL import Image

from sim.show import NUMERALS, STROKES, film, main, numeral_trajectory, stroke_trajectory


def _dark(frame):
    return int((frame.max(axis=-1) < 60).sum())  # ink (and nothing else on the scene is this dark)


def test_the_film_shows_ink_appearing_where_the_brush_writes():
    frames, trace, image = film("writer4", numeral_trajectory(7), size=64, every=30)
    assert len(frames) == 1 + (trace.ticks[0] - 1) // 30 + 1  # every 30th tick, and the end
    assert all(f.shape == (64, 64, 3) and f.dtype == np.uint8 for f in frames)
    dark = [_dark(f) for f in frames]
    assert dark[0] < dark[-1] and dark[-1] > 10  # the ink grows as the numeral is written
    assert image.sum() > 0  # and the writer's own image of it is not empty


def test_the_command_writes_a_gif_and_a_strip(tmp_path, capsys):
    out = tmp_path / "stroke.gif"
    main(["--arm", "three_dof", "--stroke", "horizontal", "--out", str(out), "--size", "48", "--every", "25",
          "--strip", "3"])
    gif = Image.open(out)
    assert gif.n_frames >= 3 and gif.size == (48, 48)
    strip = Image.open(out.with_suffix(".png"))
    assert strip.size == (3 * 48, 48)
    assert "control ticks" in capsys.readouterr().out


@pytest.mark.parametrize("argv, what", [(["--arm", "scara"], "--arm"), (["--numeral", "12"], "--numeral"),
                                        (["--stroke", "hoop"], "stroke type"), (["--out", "x.png"], ".gif"),
                                        (["--size", "4"], "--size")])
def test_bad_options_end_in_one_line(argv, what, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(argv if "--out" in argv else argv + ["--out", str(tmp_path / "a.gif")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0]


def test_every_hand_made_numeral_and_stroke_is_a_valid_trajectory():
    for n in NUMERALS:
        xi = numeral_trajectory(n)
        assert xi.shape == (1, 6, 3) and (xi[..., :2] >= 0).all() and (xi[..., :2] <= 28).all()
    for name in STROKES:
        xi = stroke_trajectory(name)
        assert xi.shape == (1, 5, 3) and (xi[..., 2] > 0).all() and (xi[..., 2] <= 5).all()
