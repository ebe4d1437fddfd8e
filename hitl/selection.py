"""Which pairs to show (Algorithm 1, line 5).

* :func:`select_pairs` — either, by name.
* :func:`random_pairs` — the paper: K pairs chosen at random without replacement from the N
  images written this iteration (2K distinct images).
* :func:`active_pairs` — disagreement of an ensemble of preference networks (Christiano et al.
  2017): among all pairs of the N images, greedily take the K pairs whose predicted preference
  probability varies most across the ensemble, never reusing an image.
* a rule from outside the package, by import path (``selection = "my_rules:closest"``): a
  function ``rule(n, k, rng, member_scores) -> [k, 2]`` indices into ``range(n)``, 2k distinct,
  given the ensemble's rewards ``member_scores [E, n]`` of the n images; what it returns is
  checked before any pair is shown (:func:`checked_pairs`).
"""
from __future__ import annotations

import numpy as np
import torch

from sim.plugins import is_plugin, load_plugin

SELECTIONS = ("random", "active")  # by name; or MODULE:RULE


def check_selection(selection: str) -> None:
    """A selection by name, or a rule that imports (raises ``ConfigError`` naming it)."""
    if is_plugin(selection):
        load_plugin(selection, "pair-selection rule")
    elif selection not in SELECTIONS:
        from sim.config import ConfigError

        raise ConfigError(f"selection must be one of {', '.join(SELECTIONS)} or MODULE:RULE; got {selection!r}")


def uses_scores(selection: str) -> bool:
    """Whether the rule reads the ensemble's scores of the images (all but ``random``)."""
    return selection != "random"


def checked_pairs(pairs, n: int, k: int, rule: str) -> np.ndarray:
    """A rule's pairs as ``[k, 2]`` int64 indices, refused unless they are 2k distinct images of ``range(n)``."""
    out = np.asarray(pairs)
    if out.shape != (k, 2) or not np.issubdtype(out.dtype, np.integer):
        raise ValueError(f"pair-selection rule {rule}: expected {k} pairs of integer indices, shape ({k}, 2); "
                         f"got shape {out.shape} of {out.dtype}")
    if out.min() < 0 or out.max() >= n or len(np.unique(out)) != 2 * k:
        raise ValueError(f"pair-selection rule {rule}: the {2 * k} indices must be distinct images of range({n})")
    return out.astype(np.int64)


def select_pairs(selection: str, n: int, k: int, rng: np.random.Generator, member_scores: torch.Tensor | None = None):
    """Algorithm 1, line 5: ``[k, 2]`` distinct indices into ``range(n)``, by ``selection``
    (``"active"`` needs the ensemble's rewards ``member_scores [E, n]`` of the n images)."""
    if selection == "active":
        if member_scores is None:
            raise ValueError("active selection needs the preference ensemble's scores of the images")
        return active_pairs(member_scores, k, rng)
    if selection == "random":
        return random_pairs(n, k, rng)
    if is_plugin(selection):
        return checked_pairs(load_plugin(selection, "pair-selection rule")(n, k, rng, member_scores), n, k, selection)
    raise ValueError(f"selection must be one of {', '.join(SELECTIONS)} or MODULE:RULE; got {selection!r}")


def random_pairs(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """``[k, 2]`` indices into ``range(n)``, all 2k distinct."""
    if 2 * k > n:
        raise ValueError(f"{k} pairs without replacement need at least {2 * k} images; got {n}")
    return rng.permutation(n)[: 2 * k].reshape(k, 2)


def active_pairs(h: torch.Tensor, k: int, rng: np.random.Generator) -> np.ndarray:
    """``h``: ensemble rewards ``[E, n]`` of the n images.  Returns ``[k, 2]`` distinct indices
    maximising the ensemble's disagreement ``std_e sigmoid(h_e[i] - h_e[j])``."""
    e, n = h.shape
    if 2 * k > n:
        raise ValueError(f"{k} pairs without replacement need at least {2 * k} images; got {n}")
    p = torch.sigmoid(h[:, :, None] - h[:, None, :])  # [E, n, n]
    score = p.std(0).double().numpy() if e > 1 else np.zeros((n, n))
    score = score + rng.uniform(0, 1e-9, size=score.shape)  # random tie-breaking
    iu = np.triu_indices(n, 1)
    order = np.argsort(-score[iu], kind="stable")
    used = np.zeros(n, dtype=bool)
    chosen = []
    for idx in order:
        i, j = iu[0][idx], iu[1][idx]
        if used[i] or used[j]:
            continue
        used[i] = used[j] = True
        chosen.append((i, j) if rng.random() < 0.5 else (j, i))  # random left/right placement
        if len(chosen) == k:
            break
    return np.asarray(chosen, dtype=np.int64)
