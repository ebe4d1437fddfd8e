"""The camera of paper 002's writing loop: what the board shows so far, imaged for the LSTM."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.brush import BrushModel
from sim.camera import Camera


@dataclass(frozen=True)
class LoopCamera:
    """The camera of paper 002's writing loop (eq. 9): what the board shows *so far*.

    Paper 002 feeds the image written so far back to the LSTM at every loop.  W(.) (crop, fit
    the longer side to 20 px, centre the mass) would blow the first loop's single dot up to a
    disc filling the frame and would hide where on the board the pen is, which the next point
    must be placed relative to; so ``view="frame"`` (the default) images the fixed [0, 28]
    writing frame at 28x28 by exact area averaging of the brush raster, no refitting.
    ``view="trimmed"`` uses W(.) as eq. 9 literally says.  Either way the image is binarised
    (``threshold``), as 002 section 3.2 does before each loop, unless ``threshold`` is None.
    The final image given to the discriminator always goes through W(.), like the real strokes.
    """

    brush: BrushModel = field(default_factory=BrushModel)
    camera: Camera = field(default_factory=Camera)
    view: str = "frame"
    threshold: float | None = 0.5

    VIEWS = ("frame", "trimmed")

    def __post_init__(self):
        if self.view not in self.VIEWS:
            raise ValueError(f"unknown loop view {self.view!r}; choose one of {', '.join(self.VIEWS)}")

    def _weights(self) -> np.ndarray:
        """``A [28, board_px]``: output cell i (paper units [i, i+1]) over board pixels."""
        s, m, n = self.brush.px_per_unit, self.brush.margin, self.brush.board_px
        lo = (np.arange(28) + m) * s
        hi = lo + s
        k = np.arange(n)
        overlap = np.clip(np.minimum(hi[:, None], k[None] + 1) - np.maximum(lo[:, None], k[None]), 0, None)
        return (overlap / s).astype(np.float32)

    def __call__(self, tip_paths: np.ndarray) -> np.ndarray:
        """Tip paths ``[B, M, 3]`` (what the writer traced) -> images ``[B, 1, 28, 28]``."""
        ink = self.brush.render(tip_paths)
        if self.view == "frame":
            a = self._weights()
            img = np.clip(a @ ink @ a.T, 0.0, 1.0)[:, None]  # separable area average
        else:
            img, _ = self.camera(1.0 - ink)
        if self.threshold is not None:
            img = (img > self.threshold).astype(np.float32)
        return img.astype(np.float32)
