"""The board the arm writes on and the camera that sees it (the *capture* of W(.), DESIGN
decision 2).

* ``R_WORLD_BOARD``: the board frame (``sim.trajectory.BoardMapping``) in the world.
* ``Board``: where the board lies in the arm's workspace (board frame <-> world).
* ``BoardCamera``: a pinhole camera looking at the board; for the planar board, board raster to
  image is a homography (the identity for the default camera straight above the numeral,
  validated against pybullet's own renderer in ``tests/test_arm.py``).
* ``Imager``: the board's ink raster -> the camera's capture through that homography.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as pb

from sim.brush import BrushModel
from sim.trajectory import BoardMapping

# The board frame (sim.trajectory.BoardMapping) in the world: the board lies flat in front of
# the robot (which faces +x); the numeral's x runs to the robot's right (-y), its y (downwards
# on the page) towards the robot (-x), and the board z axis points into the board (-z).
R_WORLD_BOARD = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: board axes
_GAMMA_0 = BoardMapping().gamma  # the default numeral size the board is laid out for


@dataclass(frozen=True)
class Board:
    """Where the board lies: ``origin`` is the world position (m) of the board frame's origin,
    on the board surface.  ``from_centre`` lays it out so that the default numeral's centre,
    paper point (14, 14), lies at a given point of the arm's workspace."""

    origin: tuple[float, float, float]

    @classmethod
    def from_centre(cls, centre) -> "Board":
        c = np.asarray(centre, dtype=np.float64)
        return cls(tuple(c - R_WORLD_BOARD @ np.array([14 * _GAMMA_0, 14 * _GAMMA_0, 0.0])))

    def to_world(self, q_board) -> np.ndarray:
        return np.asarray(self.origin) + np.asarray(q_board, dtype=np.float64) @ R_WORLD_BOARD.T

    def to_board(self, x_world) -> np.ndarray:
        return (np.asarray(x_world, dtype=np.float64) - np.asarray(self.origin)) @ R_WORLD_BOARD


@dataclass(frozen=True)
class BoardCamera:
    """A pinhole camera looking at the board (the capture of W(.)).

    ``eye``, ``target`` and ``up`` (world, m) and the vertical field of view ``fov`` (degrees)
    are those of ``pybullet.computeViewMatrix`` / ``computeProjectionMatrixFOV``; the image is
    ``resolution`` pixels square.  Pixel ``(u, v)``: ``u`` to the right, ``v`` downwards, pixel
    ``i`` covering ``[i, i + 1)`` (centres at half-integers), the brush raster's convention.
    (pybullet's tiny renderer samples its pixel ``(i, j)`` at ``(i, j + 1)`` of this model, a
    half-pixel convention of its rasteriser; ``tests/test_arm.py`` measures it.)  For a planar
    board, board raster to image is a homography.
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov: float
    resolution: int

    def __post_init__(self):
        if not 0 < self.fov < 180:
            raise ValueError(f"BoardCamera.fov must lie in (0, 180) degrees; got {self.fov}")
        if self.resolution < 8:
            raise ValueError(f"BoardCamera.resolution must be >= 8 pixels; got {self.resolution}")

    @classmethod
    def above(cls, board: Board, brush: BrushModel, mapping: BoardMapping, height: float = 0.35,
              resolution: int | None = None) -> "BoardCamera":
        """Straight above the numeral's centre, image axes along the numeral's, the field of view
        spanning the brush's board raster: the homography is then a pure scaling (the identity
        at the default ``resolution = brush.board_px``)."""
        centre_paper = np.array([14.0, 14.0, 0.0])
        q = mapping.to_board(centre_paper)
        q[2] = 0.0  # on the board surface
        c = board.to_world(q)
        eye = c + np.array([0.0, 0.0, height])
        up = -R_WORLD_BOARD[:, 1]  # image up = the numeral's -y
        half = 0.5 * brush.board_px / brush.px_per_unit * mapping.gamma  # half the raster, m
        fov = float(np.degrees(2 * np.arctan(half / height)))
        return cls(tuple(eye), tuple(c), tuple(up), fov, int(resolution or brush.board_px))

    # -- pinhole model ------------------------------------------------------------------------
    def _basis(self):
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        f = target - eye
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(self.up, float))
        if np.linalg.norm(r) < 1e-9:
            raise ValueError("BoardCamera.up must not be parallel to the viewing direction")
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        return np.stack([r, u, f]), eye  # rows: camera right, up, forward

    @property
    def K(self) -> np.ndarray:
        n = self.resolution
        fpx = 0.5 * n / np.tan(np.radians(self.fov) / 2)
        return np.array([[fpx, 0.0, n / 2], [0.0, -fpx, n / 2], [0.0, 0.0, 1.0]])

    def project(self, x_world) -> np.ndarray:
        """World points ``[..., 3]`` -> pixel coordinates ``[..., 2]`` (u, v)."""
        rot, eye = self._basis()
        c = (np.asarray(x_world, float) - eye) @ rot.T
        h = c @ self.K.T
        return h[..., :2] / h[..., 2:3]

    def homography(self, board: Board, brush: BrushModel, mapping: BoardMapping) -> np.ndarray:
        """3x3 map from board-raster pixel coordinates (those of ``brush.render``) to image
        pixel coordinates, both in the half-integer-centre convention."""
        s, m, g = brush.px_per_unit, brush.margin, mapping.gamma
        # raster (u_r, v_r) -> paper (u_r / s - m, v_r / s - m) -> board -> world (affine)
        x0 = board.to_world(np.array([mapping.x_S - g * m, mapping.y_S - g * m, 0.0]))
        ex = R_WORLD_BOARD[:, 0] * g / s
        ey = R_WORLD_BOARD[:, 1] * g / s
        rot, eye = self._basis()
        return self.K @ np.stack([rot @ ex, rot @ ey, rot @ (x0 - eye)], axis=1)

    def view_matrix(self):
        return pb.computeViewMatrix(self.eye, self.target, self.up)

    def projection_matrix(self, near: float = 0.01, far: float = 3.0):
        return pb.computeProjectionMatrixFOV(self.fov, 1.0, near, far)


class Imager:
    """Board ink raster -> camera capture through a fixed homography (1 = white board)."""

    def __init__(self, H: np.ndarray, resolution: int, raster_px: int):
        H = H / H[2, 2]
        self.identity = resolution == raster_px and np.allclose(H, np.eye(3), atol=1e-9)
        # OpenCV puts pixel centres at integers: shift both sides by half a pixel
        t_in = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
        t_out = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])
        self.M = t_out @ H @ t_in
        self.size = (int(resolution), int(resolution))

    def __call__(self, ink: np.ndarray) -> np.ndarray:
        if self.identity:
            return 1.0 - ink
        out = np.empty((ink.shape[0], self.size[1], self.size[0]), dtype=np.float32)
        for b in range(ink.shape[0]):
            out[b] = cv2.warpPerspective(ink[b], self.M, self.size, flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return 1.0 - out
