"""The robots that hold the brush pen: pybullet arms with their IK planners (DESIGN decision 2).

``Robot`` is a loaded arm (joints, pen tip, limits, the servo interface) and its ``plan``: tip
waypoints on the board -> joint sub-targets along the straight segments between them
(``straight_lines``), IK with joint limits.  Two kinds:

* ``ClosedFormRobot``: the project's own arms (``sim/assets``: paper 000's 4-axis ``writer4``,
  paper 002's ``three_dof``), IK in closed form (eqs. 5-7, ``sim.kinematics``) at every
  sub-target;
* ``KukaRobot``: the KUKA iiwa of ``pybullet_data`` holding a brush pen, pybullet's numerical
  IK at a few knots per segment, joint-space interpolation between them.

``ARMS`` names the arms and ``SETUPS`` gives each its place in the world: where the numeral's
centre lies, the home pose out of the camera's view, the controller's default sub-targets.
"""
from __future__ import annotations

import abc
import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from sim.kinematics import kinematics_from_urdf

ARMS = ("writer4", "three_dof", "kuka")


class Robot(abc.ABC):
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


def straight_lines(targets: np.ndarray, substeps: int) -> np.ndarray:
    """Sub-targets along the straight segments between waypoints: ``[B, 1 + (N-1) s, 3]``,
    the same samples as ``TrackingModel.follow``'s commanded path."""
    b, n, _ = targets.shape
    t = (np.arange(substeps) + 1.0) / substeps
    seg = targets[:, :-1, None] + t[None, None, :, None] * (targets[:, 1:] - targets[:, :-1])[:, :, None]
    return np.concatenate([targets[:, :1], seg.reshape(b, (n - 1) * substeps, 3)], axis=1)


class ClosedFormRobot(Robot):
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
        joints, ok = self.solve(straight_lines(targets, substeps))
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


class KukaRobot(Robot):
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
            pts = straight_lines(targets[i:i + 1], k)[0]  # knots along the straight segments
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
class RobotSetup:
    centre: tuple[float, float, float]  # world point of the numeral's centre on the board
    home: tuple[float, ...]  # a pose out of the camera's view (after writing, paper 000)
    substeps: int  # the controller's default sub-targets per segment
    bandwidth: float = 20.0  # the dynamic arm's default servo bandwidth (Hz; sim.dynamics)


SETUPS = {
    "writer4": RobotSetup((0.26, 0.0, 0.0), (1.5, 1.2, 1.2, 0.0), 6),
    "three_dof": RobotSetup((0.20, 0.0, 0.0), (1.5, 1.2, 1.2, 0.0), 6),
    # the KUKA interpolates in joint space between IK knots anyway: 4 sub-targets per segment
    # write within 0.003 IoU of 6 at 1.4x the speed (tests/benchmarks/test_bench_arm.py); its
    # heavy joints' PD servos (sim.dynamics) track within a few mm at 5 Hz and go unstable from
    # about 10 Hz at 240 Hz control (the joints' coupling), so 5 Hz
    "kuka": RobotSetup((0.55, 0.0, 0.10), (1.5, 0.0, 0.0, -1.2, 0.0, 1.2, 0.0), 4, bandwidth=5.0),
}
