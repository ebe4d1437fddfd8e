"""CPU seconds per named part of a computation.

Process time (``time.process_time``): the CPU this process spent, which other processes on a
shared machine do not inflate, so parts measured in one run compare with each other and with an
arithmetic floor measured the same way (``studies.bench``).
"""
from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager


class PartClock:
    """``with clock("reward"): ...`` adds the block's CPU seconds to ``clock.seconds["reward"]``."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    @contextmanager
    def __call__(self, part: str):
        t = time.process_time()
        try:
            yield
        finally:
            self.seconds[part] += time.process_time() - t
            self.calls[part] += 1

    def snapshot(self) -> dict[str, float]:
        return dict(self.seconds)
