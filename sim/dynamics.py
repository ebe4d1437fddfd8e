"""The arm's dynamics and its brush: the servo, the writing speed and the bristles
(DESIGN decision 2, the ``arm`` writer in ``mode="dynamic"``).

``ArmDynamics`` holds the settings (names as in the papers where they have one):

* **the pen's motion**: the tip moves along the straight segments between waypoints (paper 002:
  "connecting the coordinate point M_{i-1} of the last loop to M_i") at the writing ``speed``
  (mm/s; a person's pen moves at 20-100 mm/s), sampled at the ``control_rate`` (Hz): one
  reference point per control tick, IK at each, the joint velocity reference by differences;
* **the servo**: per joint a PD torque law ``tau = K_p (q* - q) + K_d (qd* - qd)`` clipped to
  the URDF's force limit (``effort``), at the control rate, one physics step per tick; the
  gains come from the arm's own inertia (``servo_gains``: ``K_p = M_jj omega^2``,
  ``K_d = 2 zeta M_jj omega``, the joint-space mass matrix's diagonal at the numeral's centre)
  so that each joint is a second-order servo of natural frequency ``bandwidth`` (Hz) and
  damping ratio ``damping_ratio``; the URDF's masses, inertias and joint damping drive the
  motion (pybullet's forward dynamics), so the tip lags, overshoots corners and sags under the
  brush's push as a real servo arm does.  ``gravity_compensation`` (on by default, as in any
  servo arm that holds its pose) is ideal: the arm's weight is cancelled exactly, by writing in
  zero gravity (the board is static; nothing else has weight);
* **the brush**: the tip (the bristles' end) touches the board through a compliant contact
  (pybullet's ``contactStiffness`` and ``contactDamping``: the bristles a spring-damper of
  ``bristle_stiffness`` N/m and ``bristle_damping`` N s/m) with ``friction`` against the board;
  the bristles' deflection is the contact's penetration, the normal force ``k * deflection``
  plus damping.  The press depth is therefore what the arm and the bristles settle on, not the
  command: the arm's finite stiffness gives way to the brush's push.  The ink is laid from the
  contact points (``getContactPoints``): where the brush touches, with the brush's radius law
  ``r0 + r1 e`` at the deflection ``e`` in pressure units (paper 001 eq. 11 sets the brush's
  height ``z_r = z_S + tau`` for its width; paper 000 eq. 8, ``p_z = z_S + gamma p``, maps the
  pressure to that depth; here the depth is the bristles' measured deflection);
* ``settle`` (s): the pen holds the last waypoint this long before it lifts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb


@dataclass(frozen=True)
class ArmDynamics:
    """The dynamic arm's settings (see the module's docstring)."""

    speed: float = 100.0  # writing speed of the pen tip (mm/s)
    control_rate: float = 240.0  # control ticks per second (Hz); one physics step each
    bandwidth: float = 20.0  # the servo's natural frequency (Hz)
    damping_ratio: float = 1.0  # the servo's damping ratio zeta
    bristle_stiffness: float = 150.0  # the brush's spring (N/m): 1.5 N at a 10 mm press
    bristle_damping: float = 2.0  # the brush's damper (N s/m)
    friction: float = 0.3  # the brush's friction coefficient on the board
    settle: float = 0.05  # seconds the pen holds the last waypoint
    gravity_compensation: bool = True  # the servo cancels the arm's weight (ideal feedforward)

    def __post_init__(self):
        if not 1.0 <= self.speed <= 1000.0:
            raise ValueError(f"ArmDynamics.speed must lie in [1, 1000] mm/s; got {self.speed}")
        if not 20.0 <= self.control_rate <= 2000.0:
            raise ValueError(f"ArmDynamics.control_rate must lie in [20, 2000] Hz; got {self.control_rate}")
        if not 0.0 < self.bandwidth < self.control_rate / 8:
            raise ValueError(f"ArmDynamics.bandwidth must lie in (0, control_rate / 8) Hz for a stable "
                             f"discrete servo; got {self.bandwidth}")
        for name in ("damping_ratio", "bristle_stiffness"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ArmDynamics.{name} must be positive; got {getattr(self, name)}")
        for name in ("bristle_damping", "friction", "settle"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ArmDynamics.{name} must be >= 0; got {getattr(self, name)}")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate

    @property
    def step_m(self) -> float:
        """How far the reference moves in one control tick (m)."""
        return self.speed * 1e-3 * self.dt

    @property
    def settle_ticks(self) -> int:
        return int(round(self.settle * self.control_rate))

    def segment_ticks(self, targets: np.ndarray) -> np.ndarray:
        """Control ticks per segment ``[B, N - 1]`` (at least 1) for tip targets ``[B, N, 3]``
        (m): the segment's length at the writing speed."""
        length = np.linalg.norm(np.diff(targets, axis=1), axis=-1)
        return np.maximum(1, np.ceil(length / self.step_m - 1e-9)).astype(np.int64)

    def max_ticks(self, longest_segment_m: float, n_points: int) -> int:
        """An upper bound of the ticks of any numeral (its segments at most ``longest_segment_m``)."""
        per = max(1, math.ceil(longest_segment_m / self.step_m - 1e-9))
        return per * max(n_points - 1, 0) + self.settle_ticks


def reference(targets: np.ndarray, ticks: np.ndarray, settle: int) -> np.ndarray:
    """The reference tip path of one numeral: waypoints ``[N, 3]`` -> ``[1 + sum(ticks) +
    settle, 3]``, the segments walked at constant speed (``ticks[i]`` samples each, the last
    at the waypoint), then ``settle`` ticks at the last waypoint."""
    parts = [targets[:1]]
    for i, n in enumerate(ticks):
        t = (np.arange(int(n)) + 1.0) / int(n)
        parts.append(targets[i] + t[:, None] * (targets[i + 1] - targets[i]))
    parts.append(np.repeat(targets[-1:], settle, axis=0))
    return np.concatenate(parts, axis=0)


def waypoint_phase(ticks: np.ndarray, settle: int) -> np.ndarray:
    """Where each sample of ``reference(targets, ticks, settle)`` lies along the trajectory:
    ``i + t`` for the fraction ``t`` of segment ``i`` (the waypoints at the integers)."""
    parts = [[0.0]] + [i + (np.arange(int(n)) + 1.0) / int(n) for i, n in enumerate(ticks)]
    return np.concatenate(parts + [np.full(settle, float(len(ticks)))])


def servo_gains(body: int, client: int, joints: list[int], q: np.ndarray, dyn: ArmDynamics):
    """PD gains ``(K_p, K_d)`` per joint: a second-order servo of natural frequency
    ``dyn.bandwidth`` and damping ratio ``dyn.damping_ratio`` on the joint's own inertia (the
    mass matrix's diagonal at pose ``q``; a servo tuned per joint on the arm it moves)."""
    n = pb.getNumJoints(body, physicsClientId=client)
    full = [0.0] * sum(1 for j in range(n) if pb.getJointInfo(body, j, physicsClientId=client)[2] != pb.JOINT_FIXED)
    movable = [j for j in range(n) if pb.getJointInfo(body, j, physicsClientId=client)[2] != pb.JOINT_FIXED]
    for j, v in zip(joints, q):
        full[movable.index(j)] = float(v)
    mass = np.array(pb.calculateMassMatrix(body, full, physicsClientId=client))
    inertia = np.array([mass[movable.index(j), movable.index(j)] for j in joints])
    omega = 2.0 * np.pi * dyn.bandwidth
    return inertia * omega ** 2, 2.0 * dyn.damping_ratio * inertia * omega
