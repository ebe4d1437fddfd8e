"""The pybullet writing arm: the ``arm`` writer (DESIGN decision 2) and its calibration.

``ArmWriter.write(xi)`` follows the foundation's template, ``W(capture(trace(clip(xi))))``:

* **trace** (pybullet, ``p.DIRECT``).  Each waypoint ``(x, y, p)`` becomes a pen-tip target on
  the board by eq. 8 (``BoardMapping``): ``z_S + gamma * e`` is the press depth below the board
  surface, ``e`` the brush's effective pressure (``p``, or ``-lift`` above the board for a
  lifted pen, pressure 0).  A writing controller moves the tip along the straight segments
  between waypoints (paper 002: "connecting the coordinate point M_{i-1} of the last loop to
  the coordinate point M_i"): ``substeps`` sub-targets per segment, IK with joint limits at the
  sub-targets (closed form, eqs. 5-7, for the project's arms; pybullet's numerical IK at a few
  knots per segment, joint-space interpolation between them, for the KUKA), position control
  towards each sub-target for ``physics_steps`` steps, then the pen tip is read back.  The
  traced path, tracking lag and all, is what the brush inks: the tip's press below the board
  surface maps back to effective pressure by the inverse of eq. 8 (``BoardMapping.to_paper``).
  The brush's bristles give way (no rigid contact between pen and board), so the press depth
  *is* the penetration depth of the tip below the board plane.
* **capture**: the shared ``BrushModel`` inks the board raster along the traced path (paper
  units); a pinhole camera (``BoardCamera``) images the board: a homography for the planar
  board, the identity for the default camera straight above the numeral, validated against
  pybullet's own renderer in ``tests/test_arm.py``.
* **W(.)**: the shared ``Camera``, exactly as for the fast writer.

A waypoint the arm cannot reach is clamped to the workspace and flagged in
``WriteResult.reached``; nothing raises for a target out of reach.  Every numeral starts from
the same state (the arm set to the first waypoint's pose, at rest), so a numeral's image does
not depend on what was written before it, nor on the batch it is written in.

Arms (``arm=``): ``"writer4"`` (paper 000's 4-axis arm, the default), ``"three_dof"`` (paper
002's 3-DOF arm, for the strokes studies), ``"kuka"`` (the KUKA iiwa of ``pybullet_data``
holding a brush pen).

``calibrate(writer)`` fits the fast writer's ``TrackingModel`` to the arm's traced paths.
"""
from __future__ import annotations

import abc
import math
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from sim.assets import asset
from sim.brush import BrushModel
from sim.camera import Camera
from sim.kinematics import ThreeDofArm
from sim.trajectory import N_P, BoardMapping, as_batch, clip_to_bounds
from sim.writers import FastWriter, TrackingModel, Writer

ARMS = ("writer4", "three_dof", "kuka")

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


# ----------------------------------------------------------------------------------- camera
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


class _Imager:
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


# ------------------------------------------------------------------------------------- arms
def kinematics_from_urdf(path) -> ThreeDofArm:
    """The closed-form model of one of the project's arm URDFs (``sim/assets``): link lengths
    and joint limits read from the file, so the URDF is the one source of truth."""
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}

    def xyz(name):
        return [float(v) for v in joints[name].find("origin").get("xyz").split()]

    def limits(name):
        lim = joints[name].find("limit")
        return float(lim.get("lower")), float(lim.get("upper"))

    pen = next(n for n in joints if n not in ("theta1", "theta2", "theta3", "pen_tip_joint"))
    tip = xyz("pen_tip_joint")
    lo, hi = zip(*(limits(n) for n in ("theta1", "theta2", "theta3")))
    return ThreeDofArm(l1=xyz("theta2")[2], l2=-xyz("theta3")[2], l3=xyz(pen)[2], l4=-tip[2],
                       l5=tip[0], lower=lo, upper=hi)


class _Robot(abc.ABC):
    """A loaded arm: its joints, pen tip, IK planner and servo interface."""

    tip_name = "pen_tip"

    def __init__(self, client: int, urdf: str | Path):
        self.client = client
        self.body = pb.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
        names = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=client)
            names[info[12].decode()] = j
            if info[2] == pb.JOINT_REVOLUTE:
                names.setdefault("_revolute", []).append(j)
        self.tip = names[self.tip_name]
        self.joints = names["_revolute"]
        info = [pb.getJointInfo(self.body, j, physicsClientId=client) for j in self.joints]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.max_force = [float(i[10]) for i in info]
        for j in range(-1, pb.getNumJoints(self.body, physicsClientId=client)):
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)

    def set_joints(self, q):
        """Put the arm at joint angles ``q``, at rest."""
        pb.resetJointStatesMultiDof(self.body, self.joints, [[float(v)] for v in q],
                                    targetVelocities=[[0.0]] * len(self.joints), physicsClientId=self.client)

    def tip_position(self) -> np.ndarray:
        return np.array(pb.getLinkState(self.body, self.tip, computeForwardKinematics=True,
                                        physicsClientId=self.client)[4])

    @abc.abstractmethod
    def plan(self, targets: np.ndarray, substeps: int) -> tuple[np.ndarray, np.ndarray]:
        """Tip waypoints ``[B, N, 3]`` (world) -> joint sub-targets ``[B, 1 + (N-1) substeps, J]``
        (row 0: the start pose) and ``reached [B, N]``."""


def _straight_lines(targets: np.ndarray, substeps: int) -> np.ndarray:
    """Sub-targets along the straight segments between waypoints: ``[B, 1 + (N-1) s, 3]``,
    the same samples as ``TrackingModel.follow``'s commanded path."""
    b, n, _ = targets.shape
    t = (np.arange(substeps) + 1.0) / substeps
    seg = targets[:, :-1, None] + t[None, None, :, None] * (targets[:, 1:] - targets[:, :-1])[:, :, None]
    return np.concatenate([targets[:, :1], seg.reshape(b, (n - 1) * substeps, 3)], axis=1)


class _ClosedFormRobot(_Robot):
    """The project's own arms: IK by eqs. 5-7 at every sub-target (vectorised), the pen joint
    (linkage or 4th axis) at ``theta_2 - theta_3``."""

    def __init__(self, client: int, urdf: str | Path):
        super().__init__(client, urdf)
        self.kinematics = kinematics_from_urdf(urdf)

    def solve(self, points):
        q, ok = self.kinematics.solve(points, tol=1e-7)
        return np.concatenate([q, self.kinematics.pen_pitch(q)[..., None]], axis=-1), ok

    def plan(self, targets, substeps):
        n = targets.shape[1]
        joints, ok = self.solve(_straight_lines(targets, substeps))
        return joints, ok[:, ::substeps][:, :n]


_KUKA_PEN = """
  <joint name="pen_mount" type="fixed">
    <parent link="lbr_iiwa_link_7"/><child link="pen_holder"/><origin xyz="0 0 0.045"/>
  </joint>
  <link name="pen_holder">
    <inertial><origin xyz="0 0 {half}"/><mass value="0.05"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-6"/></inertial>
    <visual><origin xyz="0 0 {half}"/><geometry><cylinder radius="0.008" length="{length}"/></geometry></visual>
  </link>
  <joint name="pen_tip_joint" type="fixed">
    <parent link="pen_holder"/><child link="pen_tip"/><origin xyz="0 0 {length}"/>
  </joint>
  <link name="pen_tip">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <collision><geometry><sphere radius="0.0005"/></geometry></collision>
  </link>
</robot>"""


class _KukaRobot(_Robot):
    """The KUKA iiwa of ``pybullet_data`` with a brush pen on its flange, the pen pointing at
    the board.  IK with joint limits: pybullet's ``calculateInverseKinematics`` with limits,
    ranges and rest poses (its null-space solver) for the first waypoint, from the rest pose;
    then Newton steps on pybullet's Jacobian (position and pen orientation, least-norm, clipped
    to the limits) from there and along ``knots`` points per segment, each from the previous
    solution; joint-space interpolation between knots.  A waypoint the IK cannot reach within
    ``reach_tol`` metres is flagged; the arm goes where the clipped IK leaves it.
    """

    pen_length = 0.12
    rest = np.array([0.0, 0.55, 0.0, -1.75, 0.0, 0.85, 0.0])
    down = np.array(pb.getQuaternionFromEuler([np.pi, 0.0, 0.0]))  # pen pointing at the board

    def __init__(self, client: int, knots: int = 2, reach_tol: float = 1e-4):
        import pybullet_data

        src = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"
        text = src.read_text().replace('filename="meshes/', f'filename="{src.parent}/meshes/')
        # nothing but the brush touches anything in this world: the arm's collision meshes
        # would only cost time (they double the cost of a physics step)
        text = re.sub(r"<collision>.*?</collision>", "", text, flags=re.S)
        text = text.replace("</robot>", _KUKA_PEN.format(length=self.pen_length, half=self.pen_length / 2))
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "kuka_iiwa_pen.urdf"
            path.write_text(text)
            super().__init__(client, path)
        if int(knots) < 1:
            raise ValueError(f"kuka_knots must be >= 1; got {knots}")
        self.knots = int(knots)
        self.reach_tol = float(reach_tol)
        self._zeros = [0.0] * len(self.joints)
        self._down = tuple(float(v) for v in self.down)

    def _pose_error(self, target):
        """6-vector: tip position error and pen orientation error (rotation vector)."""
        s = pb.getLinkState(self.body, self.tip, computeForwardKinematics=True, physicsClientId=self.client)
        (px, py, pz), (x2, y2, z2, w2) = s[4], s[5]
        # rotation taking the current orientation to the pen-down one: down * conj(current)
        x1, y1, z1, w1 = self._down
        x2, y2, z2 = -x2, -y2, -z2
        vx = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
        vy = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
        vz = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
        w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        if w < 0:
            vx, vy, vz, w = -vx, -vy, -vz, -w
        n = math.sqrt(vx * vx + vy * vy + vz * vz)
        f = 2 * math.atan2(n, w) / n if n > 1e-12 else 2.0
        return np.array([target[0] - px, target[1] - py, target[2] - pz, f * vx, f * vy, f * vz])

    def _newton(self, target, q, iterations=8, tol=1e-5):
        c = self.client
        for _ in range(iterations):
            self.set_joints(q)
            err = self._pose_error(target)
            if err[:3] @ err[:3] < tol * tol and err[3:] @ err[3:] < 1e-8:
                break
            jl, ja = pb.calculateJacobian(self.body, self.tip, [0.0, 0.0, 0.0], q.tolist(), self._zeros,
                                          self._zeros, physicsClientId=c)
            jac = np.array(jl + ja)
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-9 * np.eye(6), err)  # least-norm step
            q = np.clip(q + dq, self.lower, self.upper)
        self.set_joints(q)
        return q, float(np.linalg.norm(self.tip_position() - target))

    def _first(self, target):
        self.set_joints(self.rest)
        q = pb.calculateInverseKinematics(
            self.body, self.tip, target, self.down, lowerLimits=self.lower.tolist(),
            upperLimits=self.upper.tolist(), jointRanges=(self.upper - self.lower).tolist(),
            restPoses=self.rest.tolist(), maxNumIterations=40, physicsClientId=self.client)
        return self._newton(target, np.clip(q, self.lower, self.upper))

    def plan(self, targets, substeps):
        b, n, _ = targets.shape
        k = self.knots
        m = 1 + (n - 1) * substeps
        joints = np.empty((b, m, len(self.joints)))
        reached = np.empty((b, n), dtype=np.bool_)
        knot_t = np.arange((n - 1) * k + 1) / k  # in waypoint units: i + j / k
        sub_t = np.arange(m) / substeps
        for i in range(b):
            pts = _straight_lines(targets[i:i + 1], k)[0]  # knots along the straight segments
            q, err = self._first(pts[0])
            qs, errs = [q], [err]
            for p in pts[1:]:
                q, err = self._newton(p, q)
                qs.append(q)
                errs.append(err)
            qs = np.array(qs)
            reached[i] = np.array(errs)[::k] <= self.reach_tol
            for j in range(qs.shape[1]):  # joint-space interpolation between knots
                joints[i, :, j] = np.interp(sub_t, knot_t, qs[:, j])
        return joints, reached


@dataclass(frozen=True)
class _Setup:
    centre: tuple[float, float, float]  # world point of the numeral's centre on the board
    home: tuple[float, ...]  # a pose out of the camera's view (after writing, paper 000)
    substeps: int  # the controller's default sub-targets per segment


_SETUPS = {
    "writer4": _Setup((0.26, 0.0, 0.0), (1.5, 1.2, 1.2, 0.0), 6),
    "three_dof": _Setup((0.20, 0.0, 0.0), (1.5, 1.2, 1.2, 0.0), 6),
    # the KUKA interpolates in joint space between IK knots anyway: 4 sub-targets per segment
    # write within 0.003 IoU of 6 at 1.4x the speed (tests/benchmarks/test_bench_arm.py)
    "kuka": _Setup((0.55, 0.0, 0.10), (1.5, 0.0, 0.0, -1.2, 0.0, 1.2, 0.0), 4),
}


# ----------------------------------------------------------------------------------- writer
class ArmWriter(Writer):
    """The pybullet arm writer.

    Args:
        arm: ``"writer4"`` (paper 000's 4-axis arm), ``"three_dof"`` (paper 002), ``"kuka"``.
        n_points: trajectory points ``N_p`` (any ``N_p >= 1``).
        mapping: eq. 8, paper units to the board frame (default: 56 mm numerals).
        brush, camera: the shared ink model and W(.) (defaults as the fast writer's).
        board_camera: the pinhole camera imaging the board (default: straight above the numeral).
        substeps: sub-targets per segment between waypoints (the controller's interpolation);
            default 6 for the project's arms, 4 for the KUKA.
        physics_steps: physics steps spent on each sub-target.
        position_gain: the servos' position gain (pybullet ``positionGains``): the fraction of
            the joint error closed per physics step (a first-order lag of ``1 - gain`` per step
            while the torque limit is not reached).
        time_step: the physics step (s): 0.01 s, a 100 Hz servo loop; a 6-point numeral then
            takes 0.6 s of simulated time at the defaults.
        servo_noise: standard deviation (rad) of a jitter on every joint sub-target (0: none).
        seed: seeds the servo jitter; the same seed gives the same numbers.
        kuka_knots: IK points per segment for the KUKA (joint interpolation in between).
    """

    name = "arm"

    def __init__(self, arm: str = "writer4", n_points: int = N_P, mapping: BoardMapping | None = None,
                 brush: BrushModel | None = None, camera: Camera | None = None,
                 board_camera: BoardCamera | None = None, substeps: int | None = None, physics_steps: int = 2,
                 position_gain: float = 0.9, time_step: float = 0.01, servo_noise: float = 0.0,
                 seed: int = 0, kuka_knots: int = 2, keep_captures: bool = False):
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; choose one of {', '.join(ARMS)}")
        setup = _SETUPS[arm]
        substeps = setup.substeps if substeps is None else substeps
        if int(n_points) < 1:
            raise ValueError(f"n_points must be >= 1; got {n_points}")
        if int(substeps) < 1 or int(physics_steps) < 1:
            raise ValueError(f"substeps and physics_steps must be >= 1; got {substeps}, {physics_steps}")
        if not 0.0 < position_gain <= 1.0:
            raise ValueError(f"position_gain must lie in (0, 1]; got {position_gain}")
        if not 0.0 < time_step <= 0.05:
            raise ValueError(f"time_step must lie in (0, 0.05] seconds; got {time_step}")
        if servo_noise < 0:
            raise ValueError(f"servo_noise must be >= 0; got {servo_noise}")
        super().__init__(brush, camera, int(n_points), keep_captures)
        self.arm = arm
        self.mapping = mapping or BoardMapping()
        self.substeps = int(substeps)
        self.physics_steps = int(physics_steps)
        self.position_gain = float(position_gain)
        self.time_step = float(time_step)
        self.servo_noise = float(servo_noise)
        self.board = Board.from_centre(setup.centre)
        self.home = np.asarray(setup.home, dtype=np.float64)
        self.board_camera = board_camera or BoardCamera.above(self.board, self.brush, self.mapping)
        self.client = pb.connect(pb.DIRECT)
        try:
            pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
            pb.setPhysicsEngineParameter(fixedTimeStep=float(time_step), physicsClientId=self.client)
            if arm == "kuka":
                self.robot: _Robot = _KukaRobot(self.client, knots=kuka_knots)
            else:
                self.robot = _ClosedFormRobot(self.client, asset(f"{arm}.urdf"))
            self.board_id = self._make_board()
        except Exception:
            pb.disconnect(self.client)
            raise
        self.robot.set_joints(self.home)
        self.set_seed(seed)

    # -- world ----------------------------------------------------------------------------------
    def _make_board(self) -> int:
        """A white board, 0.3 m square and 4 cm thick (thicker than any press, so pybullet's
        penetration depth is measured from its top), its top surface the board plane."""
        c = self.client
        half = [0.15, 0.15, 0.02]
        centre = self.board.to_world(self.mapping.to_board([14.0, 14.0, 0.0]) * [1, 1, 0]) - [0, 0, half[2]]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[1, 1, 1, 1], physicsClientId=c)
        board = pb.createMultiBody(0.0, col, vis, basePosition=list(centre), physicsClientId=c)
        # the bristles give way: no rigid contact between the pen and the board
        for j in range(-1, pb.getNumJoints(self.robot.body, physicsClientId=c)):
            pb.setCollisionFilterPair(self.robot.body, board, j, -1, 0, physicsClientId=c)
        return board

    @property
    def board_camera(self) -> BoardCamera:
        return self._board_camera

    @board_camera.setter
    def board_camera(self, camera: BoardCamera):
        self._board_camera = camera
        self._imager = _Imager(camera.homography(self.board, self.brush, self.mapping), camera.resolution,
                               self.brush.board_px)

    def set_seed(self, seed: int | None):
        self.seed = int(seed) if seed is not None else 0
        self._rng = np.random.default_rng(self.seed)

    def press_depth(self, tip_world) -> np.ndarray:
        """How far the tip is pressed into the board (m; negative: above it)."""
        return self.board.to_board(tip_world)[..., 2]

    # -- Writer template ------------------------------------------------------------------------
    def targets(self, xi: np.ndarray) -> np.ndarray:
        """Clipped trajectories ``[B, N_p, 3]`` -> tip targets in the world ``[B, N_p, 3]`` (eq. 8)."""
        paper = xi.astype(np.float64).copy()
        paper[..., 2] = self.brush.effective_pressure(xi[..., 2])
        return self.board.to_world(self.mapping.to_board(paper))

    def trace(self, xi):
        targets = self.targets(xi)
        joints, reached = self.robot.plan(targets, self.substeps)
        if self.servo_noise > 0:
            joints[:, 1:] += self._rng.normal(0.0, self.servo_noise, joints[:, 1:].shape)
        tips = self._servo(joints)
        paths = self.mapping.to_paper(self.board.to_board(tips))  # inverse of eq. 8
        return paths.astype(np.float32), reached

    def _servo(self, joints: np.ndarray) -> np.ndarray:
        """Position control through joint sub-targets ``[B, M, J]``; the tip after each."""
        r, c = self.robot, self.client
        idx, forces = r.joints, r.max_force
        gains = [self.position_gain] * len(idx)
        tips = np.empty(joints.shape[:2] + (3,))
        body, tip, k = r.body, r.tip, self.physics_steps
        control, step, link = pb.setJointMotorControlArray, pb.stepSimulation, pb.getLinkState
        mode = pb.POSITION_CONTROL
        for b in range(joints.shape[0]):
            rows = joints[b].tolist()
            r.set_joints(rows[0])  # every numeral starts at rest on its first waypoint
            tips[b, 0] = link(body, tip, computeForwardKinematics=True, physicsClientId=c)[4]
            for m in range(1, len(rows)):
                control(body, idx, mode, targetPositions=rows[m], forces=forces, positionGains=gains,
                        physicsClientId=c)
                for _ in range(k):
                    step(physicsClientId=c)
                tips[b, m] = link(body, tip, computeForwardKinematics=True, physicsClientId=c)[4]
        r.set_joints(self.home)  # after writing, the arm returns out of the camera's view
        return tips

    def capture(self, tip_paths):
        return self._imager(self.brush.render(tip_paths))

    # -- pybullet's own view of the board -------------------------------------------------------
    def render(self, resolution: int | None = None):
        """pybullet's image of the board through ``board_camera`` (tiny renderer), the arm at
        home: ``(rgb [H, W, 3] uint8, segmentation [H, W] int)``."""
        cam = self.board_camera
        n = int(resolution or cam.resolution)
        _, _, rgb, _, seg = pb.getCameraImage(n, n, cam.view_matrix(), cam.projection_matrix(),
                                              renderer=pb.ER_TINY_RENDERER, physicsClientId=self.client)
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(n, n, 4)[..., :3]
        return rgb, np.asarray(seg).reshape(n, n)

    def close(self):
        if getattr(self, "client", None) is not None:
            try:
                pb.disconnect(self.client)
            except Exception:  # already gone (e.g. at interpreter exit)
                pass
            self.client = None

    def __del__(self):
        self.close()

    def __getstate__(self):
        raise TypeError("ArmWriter holds a pybullet connection and is not picklable; create it "
                        "inside each worker (e.g. through an env factory)")


# ------------------------------------------------------------------------------ calibration
def random_trajectories(n: int, seed: int, n_points: int = N_P, lifted: float = 0.15) -> np.ndarray:
    """Random valid trajectories ``[n, N_p, 3]``: points in ``[2, 26]^2``, pressure in
    ``[0.3, 5]``, a fraction ``lifted`` of the points with pressure 0 (pen up)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(2.0, 26.0, (n, n_points, 2))
    p = rng.uniform(0.3, 5.0, (n, n_points, 1))
    p[rng.random((n, n_points, 1)) < lifted] = 0.0
    return np.concatenate([xy, p], axis=-1).astype(np.float32)


def image_iou(a: np.ndarray, b: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """Per-image IoU ``[B]`` of the ink (pixels above ``threshold``) of two W(.) image batches;
    1 where both are empty."""
    ia, ib = a > threshold, b > threshold
    axes = tuple(range(1, a.ndim))
    union = (ia | ib).sum(axes)
    return np.where(union > 0, (ia & ib).sum(axes) / np.maximum(union, 1), 1.0)


@dataclass(frozen=True)
class Calibration:
    """The fast writer fitted to an arm (``calibrate``), and how well each model agrees.

    ``tracking`` samples the commanded path at the arm's own sub-target rate and lags like its
    servos; ``cheap`` is its equivalent at one sample per segment (the fast writer's cost of the
    exact polyline: the lag then shortens each segment and the press, without rounding corners).
    ``pressure_gain``/``pressure_offset``: the arm's press against ``tracking``'s
    (``e_arm = gain * e + offset`` on the board); ``brush()`` folds them into the brush's radius
    law.  ``rms`` (tip path: board position in paper units, pressure) and ``iou`` (mean image
    IoU after W(.) against the arm) for ``"exact"`` (the polyline), ``"tracking"`` and ``"cheap"``.
    """

    tracking: TrackingModel
    cheap: TrackingModel
    pressure_gain: float
    pressure_offset: float
    rms: dict
    iou: dict
    n: int

    def brush(self, brush: BrushModel | None = None) -> BrushModel:
        """The brush whose width at commanded pressure ``e`` is the arm's at its press:
        ``r0 + r1 (gain e + offset)``."""
        b = brush or BrushModel()
        return BrushModel(r0=b.r0 + b.r1 * self.pressure_offset, r1=b.r1 * self.pressure_gain,
                          lift=b.lift, px_per_unit=b.px_per_unit, margin=b.margin)


def calibrate(writer: ArmWriter, n: int = 200, seed: int = 0, xi: np.ndarray | None = None) -> Calibration:
    """Fit the fast writer's ``TrackingModel`` to the arm's traced paths on ``n`` random valid
    trajectories (or ``xi``): least squares on the tip path, ``lag`` on the board position,
    ``pressure_lag`` on the effective pressure (each a bounded 1-D search), once at the arm's
    sub-target rate and once at one sample per segment."""
    from scipy.optimize import minimize_scalar

    xi = random_trajectories(n, seed, writer.n_points) if xi is None else clip_to_bounds(as_batch(xi, writer.n_points))
    arm_paths, _ = writer.trace(xi)
    s = writer.substeps
    at_waypoints = arm_paths[:, ::s]

    def fast(tm):
        return FastWriter(brush=writer.brush, camera=writer.camera, tracking=tm, n_points=writer.n_points)

    def paths(substeps, lag, pressure_lag):
        p, _ = fast(TrackingModel(substeps, lag, pressure_lag)).trace(xi)
        return p

    def rms(p, ref, cols):
        return float(np.sqrt(((p[..., cols] - ref[..., cols]) ** 2).sum(-1).mean()))

    def fit(substeps, ref, digits):
        lag = minimize_scalar(lambda a: rms(paths(substeps, a, 0.0), ref, [0, 1]), bounds=(0.0, 0.95),
                              method="bounded", options=dict(xatol=1e-5)).x
        plag = minimize_scalar(lambda a: rms(paths(substeps, 0.0, a), ref, [2]), bounds=(0.0, 0.95),
                               method="bounded", options=dict(xatol=1e-5)).x
        return TrackingModel(substeps, round(float(lag), digits), round(float(plag), digits))

    tracking = fit(s, arm_paths, 3)
    cheap = fit(1, at_waypoints, 4)
    model_paths = paths(s, tracking.lag, tracking.pressure_lag)
    exact_paths = _straight_lines(paths(1, 0.0, 0.0).astype(np.float64), s)  # polyline, arm's samples
    pressed = (model_paths[..., 2] > 0) & (arm_paths[..., 2] > 0)
    gain, offset = np.polyfit(model_paths[..., 2][pressed], arm_paths[..., 2][pressed], 1)
    arm_images = writer.images(arm_paths)[0]
    models = {"exact": TrackingModel(), "tracking": tracking, "cheap": cheap}
    refs = {"exact": (exact_paths, arm_paths), "tracking": (model_paths, arm_paths),
            "cheap": (paths(1, cheap.lag, cheap.pressure_lag), at_waypoints)}
    return Calibration(
        tracking=tracking, cheap=cheap, pressure_gain=float(gain), pressure_offset=float(offset),
        rms={k: (rms(*refs[k], [0, 1]), rms(*refs[k], [2])) for k in models},
        iou={k: float(image_iou(arm_images, fast(tm).write(xi).images).mean()) for k, tm in models.items()},
        n=len(xi))
