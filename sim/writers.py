"""Writers by name: ``make_writer`` and ``WRITERS`` (DESIGN decision 2).

* ``fast``: :class:`~sim.fast_writer.FastWriter`, batched and vectorised; the arm's tracking
  behaviour is a :class:`~sim.fast_writer.TrackingModel` calibrated from the arm.
* ``arm``: :class:`~sim.arm.ArmWriter`, the pybullet arm (imported lazily: pybullet is not
  needed for the fast writer).

Both follow the :class:`~sim.writer.Writer` interface.
"""
from __future__ import annotations

from sim.fast_writer import FastWriter
from sim.writer import Writer

WRITERS = ("fast", "arm")


def make_writer(name: str = "fast", **kwargs) -> Writer:
    """Writer by name: ``fast`` or ``arm`` (keyword arguments go to its constructor)."""
    if name == "fast":
        return FastWriter(**kwargs)
    if name == "arm":
        from sim.arm import ArmWriter  # pybullet only when asked for

        return ArmWriter(**kwargs)
    raise ValueError(f"unknown writer {name!r}; choose one of {', '.join(WRITERS)}")
