"""The pybullet writing arm: the ``arm`` writer, ``ArmWriter`` (DESIGN decision 2).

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
holding a brush pen).  The robots and their IK planners are in ``sim.robots``, the board and
its camera in ``sim.board``; ``sim.calibration`` fits the fast writer to this arm.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from sim.assets import asset
from sim.board import Board, BoardCamera, Imager
from sim.brush import BrushModel
from sim.camera import Camera
from sim.robots import ARMS, SETUPS, ClosedFormRobot, KukaRobot, Robot
from sim.trajectory import N_P, BoardMapping
from sim.writer import Writer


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
        setup = SETUPS[arm]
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
                self.robot: Robot = KukaRobot(self.client, knots=kuka_knots)
            else:
                self.robot = ClosedFormRobot(self.client, asset(f"{arm}.urdf"))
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
        self._imager = Imager(camera.homography(self.board, self.brush, self.mapping), camera.resolution,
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
