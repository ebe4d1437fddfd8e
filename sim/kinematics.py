"""Closed-form kinematics of the small writing arms (paper 002, section 3.2, eqs. 5-8).

Paper 002's arm has three servos: a base yaw ``theta_1`` and two pitch joints, shoulder
``theta_2`` and elbow ``theta_3``, on links ``l_1`` (base column, shoulder height), ``l_2``
(upper arm) and ``l_3`` (forearm).  A parallel linkage keeps the brush pen vertical, hanging
``l_4`` below the wrist, so the tip ``(x, y, z)`` fixes the wrist and the inverse kinematics
is closed-form.  With ``d^2 = x^2 + y^2`` and ``h = z - l_1 + l_4`` (the wrist's height above
the shoulder):

* eq. 5: ``theta_1 = atan2(y, x)``
* eq. 7: ``theta_3 = arccos((l_2^2 + l_3^2 - h^2 - d^2) / (2 l_2 l_3))``
* eq. 6: ``theta_2 = pi - arccos(((l_2 - l_3 cos theta_3) h - d l_3 sin theta_3) / r^2)``,
  ``r^2 = (l_2 - l_3 cos theta_3)^2 + (l_3 sin theta_3)^2 = d^2 + h^2``
* eq. 8: ``theta_i = T(M_i)``, the whole transformation: ``ThreeDofArm.ik`` (and ``solve``,
  which clamps what is out of reach instead of returning NaN).

Corrections to the OCR'd text (each checked against the forward kinematics below, and in
``tests/test_kinematics.py`` against pybullet's):

* eq. 5 prints ``arctan(y / x)``: the quadrant-aware ``atan2(y, x)`` is meant (the same for
  ``x > 0``, the half-plane in front of the robot).
* eq. 7 prints ``(z_i - l_1 + l_4)`` unsquared; the law of cosines needs ``h^2``.
* eq. 6 prints the denominator as ``(l_2 - l_3 cos theta_3)^2 - (l_3 sin theta_3)^2``; the
  minus is a plus (the squared distance from shoulder to wrist), else the argument of the
  arccos is not a cosine.

Angles, as the equations define them: ``theta_3`` is the elbow's interior angle between the
upper arm and the forearm (pi = stretched), ``theta_2`` the shoulder's angle between the base
column (pointing down) and the upper arm (pi/2 = upper arm horizontal).  Eq. 6's arccos picks
the branch with the upper arm leaning forward; the other branch needs ``theta_2 > pi``, beyond
any joint limit, so it is treated as out of reach.  The pen's pitch joint (the linkage, or the
fourth axis of paper 000's 4-axis arm) keeps the pen vertical at ``theta_2 - theta_3``.

An optional horizontal offset ``l_5`` of the pen from the wrist (a tool mounted in front of
the flange) replaces ``d`` by ``d - l_5``; ``l_5 = 0`` is paper 002's arm.  Units: metres and
radians; all functions are vectorised over leading dimensions.

``kinematics_from_urdf`` builds the model of one of the project's arm URDFs (``sim/assets``):
link lengths and joint limits read from the file.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ThreeDofArm:
    """Paper 002's 3-DOF arm: closed-form IK (eqs. 5-7), FK, reach test and clamping.

    ``lower``/``upper`` are the joint limits of ``(theta_1, theta_2, theta_3)``.
    """

    l1: float = 0.10  # base column: height of the shoulder axis above the base (m)
    l2: float = 0.16  # upper arm (m)
    l3: float = 0.16  # forearm (m)
    l4: float = 0.07  # pen: tip below the wrist axis (m)
    l5: float = 0.0  # pen: tip in front of the wrist axis (m); 0 in paper 002
    lower: tuple[float, float, float] = (-np.pi / 2, 0.15, 0.25)
    upper: tuple[float, float, float] = (np.pi / 2, 2.9, 2.95)

    def __post_init__(self):
        for name in ("l1", "l2", "l3", "l4"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ThreeDofArm.{name} must be a positive length; got {getattr(self, name)}")
        if self.l5 < 0:
            raise ValueError(f"ThreeDofArm.l5 must be >= 0; got {self.l5}")
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(f"ThreeDofArm needs 3 joint limits with lower < upper; got {self.lower}, {self.upper}")
        if lo[1] < 0 or hi[1] > np.pi or lo[2] < 0 or hi[2] > np.pi:
            raise ValueError("theta_2 and theta_3 limits must lie in [0, pi] (the branch of eqs. 6-7)")

    # -- forward kinematics ------------------------------------------------------------------
    def fk(self, joints) -> np.ndarray:
        """Joints ``[..., 3]`` ``(theta_1, theta_2, theta_3)`` -> pen tip ``[..., 3]`` (m)."""
        q = np.asarray(joints, dtype=np.float64)
        t1, t2, t3 = q[..., 0], q[..., 1], q[..., 2]
        # shoulder -> elbow: l2 at theta_2 from the downward column; elbow -> wrist: l3 at
        # (theta_3 - theta_2) from the upward vertical
        d = self.l2 * np.sin(t2) + self.l3 * np.sin(t3 - t2) + self.l5
        z = self.l1 - self.l2 * np.cos(t2) + self.l3 * np.cos(t3 - t2) - self.l4
        return np.stack([d * np.cos(t1), d * np.sin(t1), z], axis=-1)

    @staticmethod
    def pen_pitch(joints) -> np.ndarray:
        """Pen joint angle relative to the forearm that keeps the pen vertical: theta_2 - theta_3."""
        q = np.asarray(joints, dtype=np.float64)
        return q[..., 1] - q[..., 2]

    # -- inverse kinematics (eqs. 5-7) --------------------------------------------------------
    def _planar(self, points):
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape [..., 3] (x, y, z); got {p.shape}")
        d = np.hypot(p[..., 0], p[..., 1]) - self.l5  # wrist's horizontal distance
        h = p[..., 2] - self.l1 + self.l4  # wrist's height above the shoulder
        return p, d, h

    def _elbow_shoulder(self, d, h):
        """Eqs. 7 and 6 (corrected) for wrist coordinates (d, h); returns theta_2, theta_3 and
        ``ok`` (the wrist is within the links' span and on eq. 6's branch)."""
        r2 = d * d + h * h
        c3 = (self.l2 ** 2 + self.l3 ** 2 - r2) / (2 * self.l2 * self.l3)  # eq. 7
        ok = np.abs(c3) <= 1.0
        t3 = np.arccos(np.clip(c3, -1.0, 1.0))
        a = self.l2 - self.l3 * np.cos(t3)
        b = self.l3 * np.sin(t3)
        denom = np.maximum(a * a + b * b, 1e-300)  # = r^2 (eq. 6's denominator, sign corrected)
        c_psi = (a * h - b * d) / denom
        t2 = np.pi - np.arccos(np.clip(c_psi, -1.0, 1.0))  # eq. 6
        ok &= (a * d + b * h) >= -1e-12  # sin(psi) >= 0: eq. 6's branch (theta_2 <= pi)
        return t2, t3, ok

    def ik(self, points) -> np.ndarray:
        """Tip points ``[..., 3]`` -> joints ``[..., 3]`` by eqs. 5-7; NaN where out of reach
        (beyond the links' span or the joint limits)."""
        p, d, h = self._planar(points)
        t1 = np.arctan2(p[..., 1], p[..., 0])  # eq. 5
        t2, t3 = self._elbow_shoulder(d, h)[:2]
        q = np.stack([t1, t2, t3], axis=-1)
        return np.where(self.reachable(points)[..., None], q, np.nan)

    def reachable(self, points) -> np.ndarray:
        """Boolean mask ``[...]``: the tip can reach this point within the joint limits."""
        p, d, h = self._planar(points)
        t1 = np.arctan2(p[..., 1], p[..., 0])
        t2, t3, ok = self._elbow_shoulder(d, h)
        q = np.stack([t1, t2, t3], axis=-1)
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return ok & np.all((q >= lo) & (q <= hi), axis=-1)

    def solve(self, points, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
        """IK that never fails: joints ``[..., 3]`` within the limits and ``reached [...]``.

        A point out of reach is clamped to the workspace: the yaw to its limits, the wrist's
        distance from the shoulder to the span the elbow limits allow (same direction), the
        shoulder to its limits.  ``reached`` is False where the clamped tip misses the target
        by more than ``tol`` metres.
        """
        p, _, _ = self._planar(points)
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        t1 = np.clip(np.arctan2(p[..., 1], p[..., 0]), lo[0], hi[0])
        # radial coordinate in the (clamped) arm plane; a lateral miss is dropped
        d = p[..., 0] * np.cos(t1) + p[..., 1] * np.sin(t1) - self.l5
        h = p[..., 2] - self.l1 + self.l4
        r = np.hypot(d, h)
        span = lambda t: np.sqrt(self.l2 ** 2 + self.l3 ** 2 - 2 * self.l2 * self.l3 * np.cos(t))
        r_c = np.clip(r, span(lo[2]), span(hi[2]))
        scale = np.where(r > 1e-12, r_c / np.maximum(r, 1e-12), 1.0)
        d_c = np.where(r > 1e-12, d * scale, r_c)
        h_c = h * scale
        t2, t3, _ = self._elbow_shoulder(d_c, h_c)
        t3 = np.clip(t3, lo[2], hi[2])
        # the branch check: a wrist behind the shoulder's reach (sin psi < 0) clamps theta_2
        a = self.l2 - self.l3 * np.cos(t3)
        b = self.l3 * np.sin(t3)
        behind = (a * d_c + b * h_c) < 0
        t2 = np.where(behind, hi[1], np.clip(t2, lo[1], hi[1]))
        q = np.stack([t1, t2, t3], axis=-1)
        reached = np.linalg.norm(self.fk(q) - p, axis=-1) <= tol
        return q, reached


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
