"""Closed-form kinematics of paper 002's 3-DOF arm (eqs. 5-7) against pybullet's own."""
import numpy as np
import pybullet as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.assets import asset
from sim.kinematics import ThreeDofArm, kinematics_from_urdf


def _random_reachable(arm: ThreeDofArm, n: int, seed: int) -> np.ndarray:
    """Random targets in the arm's workspace: tips of random joint angles within the limits,
    kept where eq. 5-7's branch reaches them (the arm facing the target, elbow up)."""
    rng = np.random.default_rng(seed)
    pts = arm.fk(rng.uniform(arm.lower, arm.upper, (4 * n, 3)))
    pts = pts[arm.reachable(pts)]
    assert len(pts) >= n
    return pts[:n]


@pytest.fixture(params=["three_dof", "writer4"])
def loaded(request):
    client = pb.connect(pb.DIRECT)
    path = asset(f"{request.param}.urdf")
    body = pb.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
    tip = [j for j in range(pb.getNumJoints(body, physicsClientId=client))
           if pb.getJointInfo(body, j, physicsClientId=client)[12] == b"pen_tip"][0]
    yield kinematics_from_urdf(path), client, body, tip
    pb.disconnect(client)


def _pybullet_tip(client, body, tip, q):
    # the pen joint (linkage / 4th axis) holds the pen vertical at theta2 - theta3
    full = [q[0], q[1], q[2], q[1] - q[2]]
    for j, v in enumerate(full):
        pb.resetJointState(body, j, float(v), physicsClientId=client)
    s = pb.getLinkState(body, tip, computeForwardKinematics=True, physicsClientId=client)
    return np.array(s[4]), np.array(s[5])


def test_closed_form_ik_agrees_with_pybullet_fk_to_under_a_tenth_of_a_millimetre(loaded):
    arm, client, body, tip = loaded
    targets = _random_reachable(arm, 300, seed=7)
    joints = arm.ik(targets)
    assert np.isfinite(joints).all()
    assert np.all((joints >= np.array(arm.lower) - 1e-12) & (joints <= np.array(arm.upper) + 1e-12))
    errs, tilts = [], []
    for q, x in zip(joints, targets):
        pos, orn = _pybullet_tip(client, body, tip, q)
        errs.append(np.linalg.norm(pos - x))
        axis = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        tilts.append(np.degrees(np.arccos(min(1.0, abs(axis[2])))))
    assert max(errs) < 1e-4, max(errs)  # the bound: 0.1 mm
    assert max(errs) < 1e-6  # in fact exact up to pybullet's float precision
    assert max(tilts) < 1e-3  # and the pen stays vertical


def test_urdf_lengths_are_the_documented_arms():
    assert kinematics_from_urdf(asset("three_dof.urdf")) == ThreeDofArm(
        l1=0.10, l2=0.16, l3=0.16, l4=0.07, l5=0.0, lower=(-1.570796, 0.15, 0.25), upper=(1.570796, 2.9, 2.95))
    w4 = kinematics_from_urdf(asset("writer4.urdf"))
    assert (w4.l1, w4.l2, w4.l3, w4.l4, w4.l5) == (0.12, 0.20, 0.20, 0.09, 0.03)


def test_eq6_and_eq7_as_printed_would_be_wrong():
    """The corrections matter: with eq. 7's unsquared height or eq. 6's minus sign the
    closed form misses the target that the corrected one hits exactly."""
    arm = ThreeDofArm()
    x = np.array([0.21, 0.03, -0.005])
    d, h = np.hypot(x[0], x[1]), x[2] - arm.l1 + arm.l4
    t3_printed = np.arccos((arm.l2 ** 2 + arm.l3 ** 2 - h - d ** 2) / (2 * arm.l2 * arm.l3))
    q = arm.ik(x)
    assert abs(t3_printed - q[2]) > 0.05
    a, b = arm.l2 - arm.l3 * np.cos(q[2]), arm.l3 * np.sin(q[2])
    t2_printed = np.pi - np.arccos(np.clip((a * h - b * d) / (a * a - b * b), -1, 1))
    assert np.linalg.norm(arm.fk([q[0], t2_printed, q[2]]) - x) > 1e-3
    np.testing.assert_allclose(arm.fk(q), x, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.5, 1.5), st.floats(0.2, 2.8), st.floats(0.3, 2.9))
def test_ik_inverts_fk_on_the_papers_branch(t1, t2, t3):
    arm = ThreeDofArm()
    x = arm.fk([t1, t2, t3])
    if arm.reachable(x):
        np.testing.assert_allclose(arm.ik(x), [t1, t2, t3], atol=1e-7)
        q, ok = arm.solve(x)
        assert ok and np.allclose(q, [t1, t2, t3], atol=1e-7)


def test_out_of_reach_is_nan_for_ik_and_clamped_by_solve():
    arm = ThreeDofArm()
    pts = np.array([[0.20, 0.0, 0.0],  # in reach
                    [1.00, 0.0, 0.0],  # beyond the links' span
                    [-0.20, 0.0, 0.0],  # behind: beyond the yaw limits
                    [0.0, 0.0, 0.0],  # on the base axis
                    [0.03, 0.0, 0.5]])  # far above
    assert arm.reachable(pts).tolist() == [True, False, False, False, False]
    q = arm.ik(pts)
    assert np.isfinite(q[0]).all() and np.isnan(q[1:]).all()
    qs, ok = arm.solve(pts)
    assert ok.tolist() == [True, False, False, False, False]
    lo, hi = np.array(arm.lower), np.array(arm.upper)
    assert np.all((qs >= lo - 1e-12) & (qs <= hi + 1e-12)) and np.isfinite(qs).all()
    # a target beyond the span is clamped onto it, in the same direction
    far = arm.fk(qs[1])
    assert far[0] > 0.2 and abs(far[1]) < 1e-12
    assert abs(np.hypot(far[0], far[2] - arm.l1 + arm.l4) - np.sqrt(
        arm.l2 ** 2 + arm.l3 ** 2 - 2 * arm.l2 * arm.l3 * np.cos(arm.upper[2]))) < 1e-9


def test_vectorised_over_leading_dimensions_and_bad_input_is_named():
    arm = ThreeDofArm()
    pts = _random_reachable(arm, 24, seed=1).reshape(2, 3, 4, 3)
    q = arm.ik(pts)
    assert q.shape == (2, 3, 4, 3)
    np.testing.assert_allclose(arm.fk(q), pts, atol=1e-12)
    with pytest.raises(ValueError, match=r"\[\.\.\., 3\]"):
        arm.ik(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="l2"):
        ThreeDofArm(l2=0.0)
    with pytest.raises(ValueError, match="lower < upper"):
        ThreeDofArm(lower=(0, 1, 1), upper=(1, 0.5, 2))
