"""Paired comparison of two dynamics variants on the same test windows, with a bootstrap over test *episodes*.

Windows from one episode are not independent (they overlap and share the episode's command and gait),
so the confidence interval resamples whole episodes: each replicate draws the test episodes with
replacement and takes every window of each drawn episode (as often as it was drawn). Per window the
error of a variant is first averaged over its seeds; the statistic is the mean over windows of the
paired difference ``err_a - err_b`` and the relative change ``mean(err_a) / mean(err_b) - 1``
(negative: ``a`` is better). The interval is the percentile interval of the replicates.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def paired_bootstrap(err_a: np.ndarray, err_b: np.ndarray, episode: np.ndarray, n_boot: int = 2000,
                     seed: int = 0, level: float = 0.95) -> dict[str, Any]:
    """Mean paired difference and relative change with their episode-bootstrap intervals.

    Args:
        err_a: Shape (S_a, W) or (W,): per-seed, per-window errors of variant a (finite: cap diverged
            windows first, :func:`learners.kstep.capped`).
        err_b: Shape (S_b, W) or (W,): the same windows for variant b.
        episode: Shape (W,): each window's test episode id.
        n_boot: bootstrap replicates.
        seed: RNG seed of the resampling.
        level: coverage of the interval.

    Returns:
        ``diff`` (mean of ``a - b``), ``diff_lo``, ``diff_hi``, ``rel`` (``mean a / mean b - 1``),
        ``rel_lo``, ``rel_hi``, ``mean_a``, ``mean_b``, ``episodes``, ``windows``, ``excludes_zero``
        (the diff interval does not contain 0).
    """
    a = np.atleast_2d(np.asarray(err_a, dtype=np.float64)).mean(0)
    b = np.atleast_2d(np.asarray(err_b, dtype=np.float64)).mean(0)
    ep = np.asarray(episode)
    if a.shape != b.shape or a.shape != ep.shape:
        raise ValueError(f"window counts differ: a {a.shape}, b {b.shape}, episode {ep.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("errors must be finite (cap the diverged windows first)")
    ids, inv = np.unique(ep, return_inverse=True)
    E = len(ids)
    sum_a, sum_b = np.bincount(inv, a, E), np.bincount(inv, b, E)
    n_w = np.bincount(inv, minlength=E).astype(np.float64)
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(E, np.full(E, 1.0 / E), size=n_boot).astype(np.float64)  # (n_boot, E)
    na, nb, nw = counts @ sum_a, counts @ sum_b, counts @ n_w
    diff_bs = (na - nb) / nw
    rel_bs = na / nb - 1.0
    lo, hi = (1 - level) / 2 * 100, (1 + level) / 2 * 100
    diff = float((a - b).mean())
    d_lo, d_hi = (float(x) for x in np.percentile(diff_bs, [lo, hi]))
    r_lo, r_hi = (float(x) for x in np.percentile(rel_bs, [lo, hi]))
    return {"diff": diff, "diff_lo": d_lo, "diff_hi": d_hi, "rel": float(a.mean() / b.mean() - 1.0),
            "rel_lo": r_lo, "rel_hi": r_hi, "mean_a": float(a.mean()), "mean_b": float(b.mean()),
            "episodes": int(E), "windows": len(a), "excludes_zero": bool(d_lo > 0 or d_hi < 0)}


__all__ = ["paired_bootstrap"]
