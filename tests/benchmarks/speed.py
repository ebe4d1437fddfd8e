"""Speed targets that mean the same on any machine and under any load (the ``speed`` fixture).

Every benchmark times its work in CPU time (``time.process_time``, or a worker process's own
CPU time), so the other processes sharing the 2 cores do not count, and compares it with a
reference op timed the same way in the same process, next to it: 20 products of two 256x256
float32 matrices in torch on one thread (the matrix product is also what DESIGN.md measured
the machine by).  A target is written the way its docstring states it, in items per second on
one core of DESIGN.md's machine, whose core runs the reference at ``REFERENCE_GFLOPS``; the
assertion is the ratio

    (items per CPU second) / (reference GFLOP per CPU second)  >=  target / REFERENCE_GFLOPS,

i.e. a core that runs the reference half as fast must reach half the target.
"""
import os
import time
from pathlib import Path

import torch

# The reference's speed on this kind of machine (2 cores of a Xeon with AVX-512 and AMX, no
# GPU), as reference_gflops() measures it: 137-166 GFLOP per CPU second over some 30 runs here
# while the machine was busy, median about 157 (DESIGN.md: 135-163 for a 2048x512x512 product).
# The stated targets were set on this machine, so they are taken to hold at this speed.
REFERENCE_GFLOPS = 155.0


def reference_gflops(rounds: int = 15) -> float:
    """GFLOP per CPU second of the reference op (the best of ``rounds`` timings)."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(256, 256, generator=g), torch.randn(256, 256, generator=g)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.mm(a, b)
        best = float("inf")
        for _ in range(rounds):
            t = time.process_time()
            for _ in range(20):
                torch.mm(a, b)
            best = min(best, time.process_time() - t)
    finally:
        torch.set_num_threads(threads)
    return 20 * 2 * 256 ** 3 / best / 1e9


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds that process ``pid`` (all its threads) has used so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


class Speed:
    """The reference measured around one benchmark, and that benchmark's targets scaled by it."""

    def __init__(self):
        self.before = reference_gflops()

    def check(self, benchmark, what: str, rate: float, target: float, unit: str) -> float:
        """Assert ``rate`` (``unit`` per CPU second) reaches ``target`` (``unit`` per second on
        one core of DESIGN.md's machine), scaled to this run; returns rate / scaled target."""
        # measured on both sides of the work; each is a best of rounds, so the faster is the truer
        gflops = max(self.before, reference_gflops())
        need = target * gflops / REFERENCE_GFLOPS
        ratio = rate / need
        benchmark.extra_info.update({f"{unit}_per_cpu_s": rate, "target": target, "scaled_target": need,
                                     "reference_gflops": gflops, "ratio_to_target": ratio})
        msg = (f"{what}: {rate:,.0f} {unit}/s of CPU against a target of {target:,.0f} {unit}/s on the "
               f"reference core, {need:,.0f} at this run's reference speed ({gflops:.0f} GFLOP/s vs "
               f"{REFERENCE_GFLOPS:.0f}): {ratio:.2f}x the target")
        print("\n" + msg)
        assert rate >= need, msg
        return ratio

