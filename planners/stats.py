"""Statistics of paired survival trials: Clopper–Pearson intervals and the exact McNemar test.

Every controller of ``loco eval-push`` meets the identical kicked states, so two controllers are
compared trial by trial: of the pairs where they disagree, ``b`` trials the second survives and the
first does not (rescued) and ``c`` the reverse (lost). Under the null hypothesis of equal survival
each disagreement is a fair coin, so the exact two-sided McNemar p-value is the binomial test of
``b`` of ``b + c`` at 1/2. Survival rates get the exact (Clopper–Pearson) binomial interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy.stats import beta


def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Exact two-sided ``1 − alpha`` interval of a binomial proportion from ``k`` successes of ``n``."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    lo = 0.0 if k == 0 else float(beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of ``b`` and ``c`` discordant pairs (1.0 when there are none)."""
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got {b}, {c}")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def paired_counts(first: Sequence[bool], second: Sequence[bool]) -> dict[str, int]:
    """Counts of paired outcomes: ``both``, ``neither``, ``rescued`` (second only), ``lost`` (first only)."""
    if len(first) != len(second):
        raise ValueError(f"paired outcomes need equal lengths, got {len(first)} and {len(second)}")
    out = {"both": 0, "neither": 0, "rescued": 0, "lost": 0}
    for a, b in zip(first, second):
        out["both" if a and b else "neither" if not a and not b else "rescued" if b else "lost"] += 1
    return out


def compare(first: Sequence[bool], second: Sequence[bool]) -> dict[str, float | int]:
    """``second`` against ``first`` on the same trials: the paired counts and the exact McNemar p."""
    counts = paired_counts(first, second)
    return {**counts, "n": len(first), "mcnemar_p": mcnemar_exact(counts["rescued"], counts["lost"])}
