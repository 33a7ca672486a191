"""The paired episode bootstrap: its 95 % interval covers a known difference on synthetic data with
episode-level correlation (where a window-level bootstrap would be far too narrow)."""

from __future__ import annotations

import numpy as np
import pytest

from learners.paired import paired_bootstrap


def synthetic(rng: np.random.Generator, true_diff: float, episodes: int = 12, per_episode: int = 15):
    """Per-window errors of two models: a shared episode effect, an episode effect on the difference, noise."""
    ep = np.repeat(np.arange(episodes), per_episode)
    base = 1.0 + rng.normal(0, 0.3, episodes)[ep] + rng.normal(0, 0.1, len(ep))
    d_ep = rng.normal(0, 0.1, episodes)[ep]  # the difference varies by episode: windows are correlated
    b = base
    a = base + true_diff + d_ep + rng.normal(0, 0.02, len(ep))
    # three "seeds" of a with small seed noise, two of b
    return np.stack([a + rng.normal(0, 0.01, len(ep)) for _ in range(3)]), np.stack([b, b]), ep


def test_episode_bootstrap_covers_a_known_difference() -> None:
    rng = np.random.default_rng(0)
    true = -0.2
    cover, trials = 0, 150
    for t in range(trials):
        a, b, ep = synthetic(rng, true)
        # the population difference of this data set's generating process is `true`
        r = paired_bootstrap(a, b, ep, n_boot=400, seed=t)
        cover += r["diff_lo"] <= true <= r["diff_hi"]
    rate = cover / trials
    assert 0.85 <= rate <= 1.0, f"coverage {rate}"
    a, b, ep = synthetic(np.random.default_rng(1), true)
    r = paired_bootstrap(a, b, ep)
    assert r["excludes_zero"] and r["diff_hi"] < 0 and r["rel_hi"] < 0
    assert r["diff"] == pytest.approx(float((a.mean(0) - b.mean(0)).mean()))
    assert r["episodes"] == 12 and r["windows"] == 180


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        paired_bootstrap(np.array([1.0, np.nan]), np.array([1.0, 1.0]), np.array([0, 1]))
    with pytest.raises(ValueError, match="window counts"):
        paired_bootstrap(np.ones(3), np.ones(2), np.arange(3))
