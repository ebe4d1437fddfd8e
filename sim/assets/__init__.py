"""URDFs of the project's own writing arms (package data; see ``sim.arm``).

* ``three_dof.urdf``: paper 002's 3-DOF arm (yaw, shoulder, elbow; a parallel linkage holds
  the brush pen vertical), the geometry of ``sim.kinematics.ThreeDofArm()``.
* ``writer4.urdf``: paper 000's 4-axis arm (yaw, shoulder, elbow, wrist pitch holding the pen
  vertical, the pen mounted in front of the wrist).

Both end in a ``pen_tip`` link (fixed to the pen) whose origin is the brush tip.
"""
from pathlib import Path

ASSETS = Path(__file__).resolve().parent


def asset(name: str) -> Path:
    """Path of a shipped asset file, e.g. ``asset("three_dof.urdf")``."""
    path = ASSETS / name
    if not path.is_file():
        known = ", ".join(sorted(p.name for p in ASSETS.glob("*.urdf")))
        raise FileNotFoundError(f"no asset {name!r} in {ASSETS}; shipped: {known}")
    return path
