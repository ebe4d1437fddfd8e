"""Seeds: the project's one way of deriving a random stream from a study's seed.

Every random draw of a study is keyed by its parts (a seed, a run's name, an iteration, the
stream's role ...), so a run resumed from a checkpoint, replayed from a log or trained in
another process retraces the same numbers.  ``stream_seed`` hashes the parts with a crc32
chain: stable across processes and machines (never Python's salted ``hash``).
"""
from __future__ import annotations

import zlib

import numpy as np


SEED_MAX = 2**63 - 1  # a seed is an integer in [0, SEED_MAX]


def seed_error(value, what: str) -> str | None:
    """Why ``value`` is not a seed (None: it is), naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= SEED_MAX:
        return f"{what} must be an integer in [0, 2**63 - 1]; got {value!r}"
    return None


def stream_seed(*parts) -> int:
    """A stable 63-bit seed from any parts (their ``str``), e.g. ``stream_seed(seed, run, i, "pairs")``."""
    h = 0
    for p in parts:
        h = zlib.crc32(str(p).encode(), h) ^ (h << 7 & 0xFFFFFFFF)
    return (h * 2654435761 + 97) % (2**63 - 1)


def numpy_rng(*parts) -> np.random.Generator:
    """A numpy generator on the stream named by ``parts``."""
    return np.random.default_rng(stream_seed(*parts))


def torch_generator(*parts):
    """A torch generator on the stream named by ``parts``."""
    import torch

    return torch.Generator().manual_seed(stream_seed(*parts))
