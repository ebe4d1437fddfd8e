"""Ordinary handwriting as the yardstick of taste: measurements in "z" units.

An oracle user states its targets relative to how people ordinarily write each numeral:
:class:`ReferenceStats` holds, per numeral, the centre (median) and spread (IQR / 1.349, the
normal's sigma) of every style measurement on a set of reference digits, fitted by
:meth:`ReferenceStats.fit`, and standardises values into z units.  The reference the oracles
use, the project's MNIST training digits, is :func:`oracles.style.reference_stats`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceStats:
    """Per-numeral centre (median) and spread (IQR / 1.349, the normal's sigma) of every
    measurement on a set of reference digits: ``centre[name][numeral]``."""

    centre: dict[str, np.ndarray]
    spread: dict[str, np.ndarray]

    def standardise(self, name: str, values, numerals) -> np.ndarray:
        """``(value - centre) / spread`` of the image's numeral: "z" units."""
        n = np.asarray(numerals)
        return (np.asarray(values, np.float64) - self.centre[name][n]) / self.spread[name][n]

    @classmethod
    def fit(cls, measurements: dict[str, np.ndarray], labels: np.ndarray) -> ReferenceStats:
        """Centre and spread of each measurement ``{name: float64 [B]}`` over the images of each
        numeral 0-9 (``labels [B]``), non-finite values (empty images) left out."""
        centre, spread = {}, {}
        for name, v in measurements.items():
            c = np.zeros(10)
            s = np.zeros(10)
            for n in range(10):
                vn = v[labels == n]
                vn = vn[np.isfinite(vn)]
                q1, med, q3 = np.percentile(vn, [25, 50, 75])
                c[n] = med
                s[n] = max((q3 - q1) / 1.349, 1e-6)
            centre[name], spread[name] = c, s
        return cls(centre, spread)
