"""``python -m sim.show``: watch the dynamic arm write, as an animated GIF and a PNG strip.

    python -m sim.show --arm writer4 --numeral 3 --out arm.gif
    python -m sim.show --arm three_dof --stroke horizontal --out stroke.gif

The arm (``sim.arm.ArmWriter``, dynamic: servos, writing speed, the compliant brush) writes a
hand-made trajectory (a numeral of six points, or one of paper 002's strokes of five points,
pressure from the stroke type's profile) while pybullet's TinyRenderer (``p.DIRECT``, no
display needed) films it from an oblique camera; the ink appears on the board where and while
the brush touches it (a dark disc of the brush's width at each contact point, visual only).
Writes the GIF (``--out``), a strip of ``--strip`` frames beside it (``.png``) and prints the
numeral's tracking error and contact.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb

from sim.errors import Parser, UserError, one_error_path
from sim.robots import ARMS

# hand-made six-point numerals (x, y, pressure) in the 28x28 frame: what a person would draw
NUMERALS = {
    0: [(14, 3, 2.5), (22, 10, 3), (20, 22, 3), (10, 23, 3), (6, 10, 3), (14, 3, 2.5)],
    1: [(11, 7, 1.5), (15, 3, 2.5), (15, 10, 3), (15, 17, 3), (15, 24, 3), (15, 25, 2)],
    2: [(7, 8, 2), (14, 3, 2.5), (21, 9, 3), (13, 17, 3), (6, 25, 3), (22, 25, 2.5)],
    3: [(7, 5, 2), (20, 5, 3), (12, 13, 3), (21, 18, 3), (14, 25, 3), (6, 22, 2)],
    4: [(17, 25, 3), (17, 3, 3), (5, 18, 3), (23, 18, 3), (23, 18, 0), (23, 18, 0)],
    5: [(21, 4, 2.5), (9, 4, 3), (8, 13, 3), (20, 15, 3), (17, 25, 3), (6, 23, 2)],
    6: [(19, 3, 2), (9, 12, 3), (8, 22, 3), (18, 24, 3), (19, 15, 3), (9, 16, 2)],
    7: [(6, 4, 2.5), (14, 4, 3), (22, 4, 3), (19, 11, 3), (16, 18, 3), (13, 25, 2.5)],
    8: [(14, 14, 3), (20, 7, 3), (8, 7, 3), (20, 21, 3), (8, 21, 3), (14, 14, 3)],
    9: [(20, 11, 2), (9, 10, 3), (13, 3, 3), (20, 8, 3), (18, 17, 3), (15, 25, 2.5)],
}

# hand-made five-point centrelines of paper 002's strokes (its 3-DOF arm writes one point per
# loop); the pressure follows the stroke type's profile (sim.strokes.types)
STROKES = {
    "horizontal": [(5, 14), (10, 13.5), (15, 13.2), (20, 13.0), (24, 13.5)],
    "short_left_falling": [(17, 8), (16, 12), (14, 15.5), (11, 18.5), (8, 20)],
    "horizontal_left_falling": [(6, 8), (14, 8), (21, 8), (16, 15), (8, 22)],
    "right_falling": [(8, 6), (11, 11), (15, 16), (19, 20), (24, 22)],
    "long_left_falling": [(19, 3), (18, 10), (15, 16), (10, 21), (4, 25)],
    "vertical_turn_right_hook": [(9, 4), (9, 16), (11, 23), (21, 23), (23, 18)],
}


def numeral_trajectory(numeral: int) -> np.ndarray:
    if numeral not in NUMERALS:
        raise UserError(f"--numeral must be one of 0-9; got {numeral}")
    return np.asarray([NUMERALS[numeral]], np.float32)


def stroke_trajectory(name: str) -> np.ndarray:
    from sim.strokes.types import StrokeTypeError, stroke_type

    try:
        kind = stroke_type(name)
    except StrokeTypeError as exc:
        raise UserError(str(exc)) from None
    xy = np.asarray(STROKES[kind.name], np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    knots = np.asarray(kind.pressure)
    p = np.interp(arc / arc[-1], knots[:, 0], knots[:, 1])
    return np.concatenate([xy, p[:, None]], axis=1)[None].astype(np.float32)


class Film:
    """An oblique TinyRenderer camera on the arm and its board; ink discs added as the brush
    touches; a frame every ``every`` control ticks."""

    def __init__(self, writer, size: int = 256, every: int = 6):
        self.w, self.size, self.every = writer, int(size), int(every)
        c = writer.centre_world  # the numeral's centre; the arm's base at the origin, behind it
        # high on the arm's right, image up along the numeral's up (+x): the numeral upright, the arm beside it
        self.view = pb.computeViewMatrix(list(c + [-0.10, -0.26, 0.36]), list(c + [-0.05, 0.0, 0.02]), [1, 0, 0])
        self.proj = pb.computeProjectionMatrixFOV(45.0, 1.0, 0.02, 3.0)
        self.frames: list[np.ndarray] = []
        self._inked = 0
        self._shapes: dict[int, int] = {}
        self._surface = float(writer.board.origin[2])

    def _disc(self, radius_m: float) -> int:
        key = int(round(radius_m * 1e4))  # 0.1 mm steps
        if key not in self._shapes:
            self._shapes[key] = pb.createVisualShape(pb.GEOM_CYLINDER, radius=max(key, 1) * 1e-4, length=0.0004,
                                                     rgbaColor=[0.05, 0.05, 0.08, 1.0],
                                                     physicsClientId=self.w.client)
        return self._shapes[key]

    def __call__(self, tick, ink, touch):
        w = self.w
        for i in range(self._inked, len(ink)):
            if touch[i]:
                depth = self._surface - ink[i][2]  # the bristles' deflection (m)
                radius = w.brush.radius(depth / w.mapping.gamma) * w.mapping.gamma
                at = [ink[i][0], ink[i][1], self._surface + 2e-4]
                pb.createMultiBody(0, -1, self._disc(radius), basePosition=at, physicsClientId=w.client)
        self._inked = len(ink)
        if tick % self.every == 0:
            self.frames.append(self.snapshot())

    def snapshot(self) -> np.ndarray:
        n = self.size
        rgb = pb.getCameraImage(n, n, self.view, self.proj, renderer=pb.ER_TINY_RENDERER,
                                physicsClientId=self.w.client)[2]
        return np.asarray(rgb, dtype=np.uint8).reshape(n, n, 4)[..., :3].copy()


def film(arm: str, xi: np.ndarray, size: int = 256, every: int = 6, speed: float = 100.0):
    """The dynamic arm writing ``xi`` ``[1, N, 3]``: (frames, trace, the W(.) image)."""
    from sim.arm import ArmWriter
    from sim.dynamics import ArmDynamics

    probe = ArmWriter(arm=arm, n_points=xi.shape[1])
    bandwidth = probe.dynamics.bandwidth
    probe.close()
    w = ArmWriter(arm=arm, n_points=xi.shape[1], dynamics=ArmDynamics(speed=speed, bandwidth=bandwidth))
    try:
        camera = Film(w, size, every)
        w.on_tick = camera
        res = w.write(xi)
        w.on_tick = None
        camera.frames.append(camera.snapshot())  # the arm back home, the ink on the board
        return camera.frames, w.last_trace, res.images[0, 0]
    finally:
        w.close()


def save(frames: list[np.ndarray], gif: Path, strip: Path, n_strip: int = 6, fps: float = 25.0) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    gif.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    pick = np.linspace(0, len(frames) - 1, min(n_strip, len(frames))).round().astype(int)
    Image.fromarray(np.concatenate([frames[i] for i in pick], axis=1)).save(strip)


def main(argv=None):
    ap = Parser(prog="python -m sim.show", description=__doc__.split("\n\n")[0])
    ap.add_argument("--arm", default="writer4", help=f"the arm: {', '.join(ARMS)} (default writer4)")
    what = ap.add_mutually_exclusive_group()
    what.add_argument("--numeral", type=int, default=None, help="a hand-made numeral 0-9 (default 3)")
    what.add_argument("--stroke", default=None, help="one of paper 002's strokes (e.g. horizontal)")
    ap.add_argument("--out", default="arm.gif", help="the animated GIF (the strip goes beside it, .png)")
    ap.add_argument("--size", type=int, default=256, help="frame size in pixels (default 256)")
    ap.add_argument("--every", type=int, default=6, help="control ticks between frames (default 6: 40 frames/s)")
    ap.add_argument("--speed", type=float, default=100.0, help="writing speed, mm/s (default 100)")
    ap.add_argument("--strip", type=int, default=6, help="frames in the PNG strip (default 6)")
    args = ap.parse_args(argv)
    with one_error_path(ap.prog, args.debug):
        if args.arm not in ARMS:
            raise UserError(f"--arm must be one of {', '.join(ARMS)}; got {args.arm!r}")
        if not 32 <= args.size <= 1024 or args.every < 1 or args.strip < 1 or not 1 <= args.speed <= 1000:
            raise UserError("--size must lie in [32, 1024], --every and --strip be >= 1, --speed in [1, 1000] mm/s")
        out = Path(args.out)
        if out.suffix.lower() != ".gif":
            raise UserError(f"--out must name a .gif file; got {out}")
        xi = stroke_trajectory(args.stroke) if args.stroke else numeral_trajectory(3 if args.numeral is None
                                                                                    else args.numeral)
        frames, trace, _ = film(args.arm, xi, args.size, args.every, args.speed)
        strip = out.with_suffix(".png")
        save(frames, out, strip, args.strip)
    xy = trace.tracking_error_mm("xy")
    print(f"{out}: {len(frames)} frames; {strip}: {min(args.strip, len(frames))} frames.  "
          f"{trace.ticks[0]} control ticks; tracking error on the board {np.sqrt((xy ** 2).mean()):.2f} mm RMS; "
          f"the brush touched {trace.contact[0, :trace.ticks[0]].mean():.0%} of the time, "
          f"up to {trace.force.max():.2f} N")


if __name__ == "__main__":
    main()
