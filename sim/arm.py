"""The pybullet writing arm: the ``arm`` writer, ``ArmWriter`` (DESIGN decision 2).

``ArmWriter.write(xi)`` follows the foundation's template, ``W(capture(trace(clip(xi))))``.
Two modes trace the pen:

* ``mode="dynamic"`` (the default, the model): the joints are PD servos at a fixed control rate
  (240 Hz) driving the URDF's masses, inertias and joint damping through pybullet's forward
  dynamics, the pen moves at a writing speed (mm/s), and the brush touches the board through a
  compliant contact; the ink is laid from pybullet's contact points, the line's width from the
  bristles' deflection (``sim.dynamics`` has the model; ``ArmWriter.run`` returns everything it
  measured: reference, tip, contact force, ink, as an ``ArmTrace``);
* ``mode="kinematic"`` (for speed), as follows.

* **trace** (kinematic; pybullet, ``p.DIRECT``).  Each waypoint ``(x, y, p)`` becomes a pen-tip target on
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

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from sim.assets import asset
from sim.board import Board, BoardCamera, Imager
from sim.brush import BrushModel
from sim.camera import Camera
from sim.dynamics import ArmDynamics, reference, servo_gains, waypoint_phase
from sim.robots import ARMS, SETUPS, ClosedFormRobot, KukaRobot, Robot
from sim.trajectory import N_P, BoardMapping
from sim.writer import Writer


MODES = ("dynamic", "kinematic")
_TOUCH = 1e-4  # the least |e| (pressure units) of an ink sample: a touch inks, the air does not


@dataclass
class ArmTrace:
    """What the dynamic arm did writing a batch (``ArmWriter.run``), one sample per control tick
    (sample 0: the pen placed on its first waypoint and held one tick), padded after each
    numeral's end (``ticks``) with the pen lifted at its last point.

    ``ink`` ``[B, M, 3]`` (x, y, e) in paper units is what the brush inks: while the brush
    touches the board, the contact point and the bristles' deflection ``e > 0`` (pressure units,
    the inverse of eq. 8); in the air, the tip and ``e < 0`` (its height).  ``reference`` is the
    commanded tip (x, y, e), ``tip`` the tip's position (x, y, e: its geometric depth), ``force``
    the contact's normal force (N), ``contact`` where the brush touches; ``ticks`` each numeral's
    samples before the padding; ``phase`` ``[B, M]`` where the reference is along the
    trajectory (``i + t``: the fraction ``t`` of segment ``i``; the waypoints at integers).
    """

    ink: np.ndarray
    reference: np.ndarray
    tip: np.ndarray
    force: np.ndarray
    contact: np.ndarray
    ticks: np.ndarray
    phase: np.ndarray
    reached: np.ndarray
    gamma: float

    def tracking_error_mm(self, axes: str = "xy") -> np.ndarray:
        """Distance between tip and reference (mm) at every written tick, all numerals flat:
        on the board (``"xy"``, the writing's shape), in the press (``"z"``: the brush pushes
        the arm back) or both (``"xyz"``)."""
        cols = {"xy": [0, 1], "z": [2], "xyz": [0, 1, 2]}[axes]
        err = np.linalg.norm((self.tip - self.reference)[..., cols], axis=-1) * self.gamma * 1e3
        written = np.arange(self.tip.shape[1])[None, :] < self.ticks[:, None]
        return err[written]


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
        mode: ``"dynamic"`` (servos, dynamics and the compliant brush; ``dynamics`` sets them) or
            ``"kinematic"`` (``substeps``, ``physics_steps``, ``position_gain`` and ``time_step``
            set its stiff position control; no contact).
        dynamics: the dynamic arm's settings (``sim.dynamics.ArmDynamics``).
    """

    name = "arm"

    def __init__(self, arm: str = "writer4", n_points: int = N_P, mapping: BoardMapping | None = None,
                 brush: BrushModel | None = None, camera: Camera | None = None,
                 board_camera: BoardCamera | None = None, substeps: int | None = None, physics_steps: int = 2,
                 position_gain: float = 0.9, time_step: float = 0.01, servo_noise: float = 0.0,
                 seed: int = 0, kuka_knots: int = 2, keep_captures: bool = False, mode: str = "dynamic",
                 dynamics: ArmDynamics | None = None):
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; choose one of {', '.join(ARMS)}")
        if mode not in MODES:
            raise ValueError(f"unknown arm mode {mode!r}; choose one of {', '.join(MODES)}")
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
        self.mode = mode
        # the arm's own servo bandwidth unless the settings are given
        self.dynamics = dynamics or ArmDynamics(bandwidth=setup.bandwidth)
        self.board = Board.from_centre(setup.centre)
        self.centre_world = np.asarray(setup.centre, dtype=np.float64)  # the numeral's centre on the board
        self.home = np.asarray(setup.home, dtype=np.float64)
        self.board_camera = board_camera or BoardCamera.above(self.board, self.brush, self.mapping)
        self.client = pb.connect(pb.DIRECT)
        try:
            dynamic = mode == "dynamic"
            # an ideal gravity feedforward (ArmDynamics.gravity_compensation) cancels the arm's weight
            g = 0.0 if dynamic and self.dynamics.gravity_compensation else -9.81
            pb.setGravity(0, 0, g, physicsClientId=self.client)
            step = self.dynamics.dt if dynamic else float(time_step)
            pb.setPhysicsEngineParameter(fixedTimeStep=step, physicsClientId=self.client)
            if arm == "kuka":
                self.robot: Robot = KukaRobot(self.client, knots=kuka_knots)
            else:
                self.robot = ClosedFormRobot(self.client, asset(f"{arm}.urdf"))
            self.board_id = self._make_board()
            if dynamic:
                self._setup_dynamics()
        except Exception:
            pb.disconnect(self.client)
            raise
        self.robot.set_joints(self.home)
        self.set_seed(seed)
        self.last_trace: ArmTrace | None = None
        # called after every control tick of the dynamic arm as hook(tick, ink so far (world
        # points), touching so far): sim.show renders the arm writing through it
        self.on_tick = None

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
        # kinematic: the bristles give way, no contact between the pen and the board at all;
        # dynamic: the brush tip touches the board (a compliant contact, _setup_dynamics)
        for j in range(-1, pb.getNumJoints(self.robot.body, physicsClientId=c)):
            touches = self.mode == "dynamic" and j == self.robot.tip
            pb.setCollisionFilterPair(self.robot.body, board, j, -1, int(touches), physicsClientId=c)
        return board

    def _setup_dynamics(self):
        """The dynamic arm (``sim.dynamics``): the brush a compliant contact on the board, the
        joints' default motors off (torque control), the servo's gains from the arm's inertia."""
        c, r, d = self.client, self.robot, self.dynamics
        pb.changeDynamics(r.body, r.tip, contactStiffness=d.bristle_stiffness, contactDamping=d.bristle_damping,
                          lateralFriction=d.friction, physicsClientId=c)
        pb.changeDynamics(self.board_id, -1, lateralFriction=1.0, physicsClientId=c)  # Bullet multiplies them
        pb.setJointMotorControlArray(r.body, r.joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(r.joints),
                                     physicsClientId=c)
        self.tip_radius = float(pb.getCollisionShapeData(r.body, r.tip, physicsClientId=c)[0][3][0])
        # the project's arms hold the pen vertical by a linkage (three_dof) or a wrist axis slaved
        # to it (writer4): that joint is held stiffly (pybullet's constraint motor), the others
        # are the PD servos; the KUKA's light wrist (joints 5-7, whose link inertias are too
        # small for a PD servo at this rate without the motors' rotor inertia, which the URDF
        # leaves out) is held the same way, its four heavy joints are the PD servos
        n_pd = 3 if isinstance(r, ClosedFormRobot) else 4
        self._pd = list(range(n_pd))
        self._held = list(range(n_pd, len(r.joints)))
        q_centre, _ = r.plan(self.targets(np.array([[[14.0, 14.0, 2.0]]], np.float32)), 1)
        self.kp, self.kd = servo_gains(r.body, c, [r.joints[j] for j in self._pd], q_centre[0, 0, self._pd], d)
        # the longest segment of any clipped trajectory (eq. 4 bounds, a lifted end at -lift)
        g = self.mapping.gamma
        longest = g * float(np.sqrt(2 * 28.0 ** 2 + (5.0 + self.brush.lift) ** 2))
        self.path_len = 2 + d.max_ticks(longest, self.n_points)  # + the touch-down tick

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
        if self.mode == "dynamic":
            t = self.run(xi)
            return t.ink, t.reached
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

    # -- the dynamic arm -------------------------------------------------------------------
    def _joint_reference(self, targets: np.ndarray, ticks: np.ndarray):
        """One numeral's reference: tip targets ``[N, 3]`` (world) -> (reference tip ``[T, 3]``,
        its phase ``[T]``, joint angles ``[T, J]``, waypoint reached ``[N]``),
        ``T = 1 + sum(ticks) + settle``."""
        d, r = self.dynamics, self.robot
        ref = reference(targets, ticks, d.settle_ticks)
        phase = waypoint_phase(ticks, d.settle_ticks)
        if isinstance(r, ClosedFormRobot):  # closed-form IK at every control tick (eqs. 5-7)
            q, ok = r.solve(ref[None])
            ends = np.concatenate([[0], np.cumsum(ticks)])
            return ref, phase, q[0], ok[0, ends]
        # the KUKA: its planner's joint sub-targets, interpolated in joint space at the ticks
        s = self.substeps
        q_sub, reached = r.plan(targets[None], s)
        grid = np.arange(q_sub.shape[1], dtype=np.float64)
        q = np.stack([np.interp(phase * s, grid, q_sub[0, :, j]) for j in range(q_sub.shape[2])], axis=1)
        return ref, phase, q, reached[0]

    def run(self, xi: np.ndarray) -> ArmTrace:
        """Write clipped trajectories ``[B, N_p, 3]`` with the dynamic arm (``sim.dynamics``):
        the PD servo at the control rate on the reference path at the writing speed, the brush
        on the board through its compliant contact, ink from the contact points."""
        if self.mode != "dynamic":
            raise ValueError("ArmWriter.run needs mode='dynamic'")
        d, r = self.dynamics, self.robot
        b, m = xi.shape[0], self.path_len
        # the tip's sphere centre sits its radius above the bristles' end (the brush's target)
        lift_r = np.array([0.0, 0.0, self.tip_radius])
        targets = self.targets(xi) + lift_r
        ticks = d.segment_ticks(targets)
        ink = np.empty((b, m, 3))
        tips = np.empty((b, m, 3))
        refs = np.empty((b, m, 3))
        force = np.zeros((b, m))
        contact = np.zeros((b, m), dtype=np.bool_)
        reached = np.empty((b, xi.shape[1]), dtype=np.bool_)
        n_ticks = np.empty(b, dtype=np.int64)
        phase = np.empty((b, m))
        for i in range(b):
            ref, ph, q, reached[i] = self._joint_reference(targets[i], ticks[i])
            if self.servo_noise > 0:
                q = q + self._rng.normal(0.0, self.servo_noise, q.shape)
            n_ref = len(q)
            q = np.concatenate([q[:1], q])  # the touch-down tick: hold the first pose
            ref = np.concatenate([ref[:1], ref])
            phase[i, :n_ref + 1] = np.concatenate([[0.0], ph])
            phase[i, n_ref + 1:] = ph[-1]
            qd = np.diff(q, axis=0, prepend=q[:1]) / d.dt
            n = len(q)
            n_ticks[i] = n
            world_tip, world_ink, f, touch = self._servo_dynamic(q, qd)
            refs[i, :n], tips[i, :n], ink[i, :n], force[i, :n], contact[i, :n] = ref, world_tip, world_ink, f, touch
            # after the numeral the pen is lifted where it stopped
            refs[i, n:] = ref[-1]
            tips[i, n:] = world_tip[-1]
            ink[i, n:] = world_tip[-1] - lift_r
            ink[i, n:, 2] += self.brush.lift * self.mapping.gamma  # world z is up
        r.set_joints(self.home)  # after writing, the arm returns out of the camera's view

        def paper(world, bottom=True):  # tip centre -> the bristles' end, board frame, inverse of eq. 8
            q = self.board.to_board(world - lift_r if bottom else world)
            return self.mapping.to_paper(q).astype(np.float32)

        ink = paper(ink, bottom=False)
        # the ink follows the contact sensor: a touch (normal force > 0) inks, however slight its
        # deflection; a sample without a contact force does not, even where the tip sank a little
        # into the board in the step before the contact formed (touching down)
        ink[..., 2] = np.where(contact, np.maximum(ink[..., 2], _TOUCH), np.minimum(ink[..., 2], -_TOUCH))
        trace = ArmTrace(ink=ink, reference=paper(refs), tip=paper(tips), force=force,
                         contact=contact, ticks=n_ticks, phase=phase, reached=reached, gamma=self.mapping.gamma)
        self.last_trace = trace
        return trace

    def _servo_dynamic(self, q: np.ndarray, qd: np.ndarray):
        """One numeral: joint references ``[T, J]`` -> per tick the tip centre (world), the ink
        point (world: the contact point at the bristles' deflection below the board surface, or
        the bristles' end in the air), the contact's normal force and whether the brush touches."""
        r, c = self.robot, self.client
        body, tip, board = r.body, r.tip, self.board_id
        idx = [r.joints[j] for j in self._pd]
        held = [r.joints[j] for j in self._held]
        held_force = [r.max_force[j] for j in self._held]
        kp, kd = self.kp.tolist(), self.kd.tolist()
        fmax = [r.max_force[j] for j in self._pd]
        nj = len(idx)
        position = pb.POSITION_CONTROL
        states, control, step = pb.getJointStates, pb.setJointMotorControlArray, pb.stepSimulation
        link, contacts, torque = pb.getLinkState, pb.getContactPoints, pb.TORQUE_CONTROL
        rows, vels = q[:, self._pd].tolist(), qd[:, self._pd].tolist()
        held_rows = q[:, self._held].tolist()
        n = len(rows)
        tips, ink, force = [], [], [0.0] * n
        touch = np.zeros(n, dtype=np.bool_)
        r_tip = self.tip_radius
        r.set_joints(q[0])  # every numeral starts at rest on its first waypoint
        hook = self.on_tick
        for k in range(n):
            qr, vr = rows[k], vels[k]
            s = states(body, idx, physicsClientId=c)
            tau = [0.0] * nj
            for j in range(nj):  # the PD servo, clipped to the URDF's force limit
                t = kp[j] * (qr[j] - s[j][0]) + kd[j] * (vr[j] - s[j][1])
                lim = fmax[j]
                tau[j] = lim if t > lim else (-lim if t < -lim else t)
            control(body, idx, torque, forces=tau, physicsClientId=c)
            if held:
                control(body, held, position, targetPositions=held_rows[k], forces=held_force, physicsClientId=c)
            step(physicsClientId=c)
            p = link(body, tip, physicsClientId=c)[4]  # the link states of the step just taken
            tips.append(p)
            best = None
            for cp in contacts(body, board, tip, -1, physicsClientId=c):
                if cp[9] > 0.0 and (best is None or cp[8] < best[8]):
                    best = cp
            if best is None:  # in the air: the bristles' end, below the tip's sphere
                ink.append((p[0], p[1], p[2] - r_tip))
            else:  # touching: the contact point, the deflection (contact distance < 0) below it
                touch[k] = True
                force[k] = best[9]
                b6 = best[6]
                ink.append((b6[0], b6[1], b6[2] + best[8]))
            if hook is not None:
                hook(k, ink, touch)
        return np.array(tips), np.array(ink), np.array(force), touch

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
