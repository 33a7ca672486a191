"""Fixtures for the schemas tests: a valid header and matching random columns."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from schemas.transition import FIELDS, BatchHeader

Columns = dict[str, np.ndarray]
MakeColumns = Callable[..., Columns]

REWARD_TERMS = ("tracking_lin_vel", "tracking_ang_vel", "torques")


def _make_header(
    obs_dim: int = 42, reward_terms: tuple[str, ...] = REWARD_TERMS, seq: int = 7
) -> BatchHeader:
    """A valid current-version header."""
    return BatchHeader(
        run_id="run-2024.01",
        collector_id="c0",
        seq=seq,
        obs_dim=obs_dim,
        policy_id="expert/3",
        created_unix_ns=1_700_000_000_123_456_789,
        reward_terms=reward_terms,
    )


def _make_columns(n: int = 16, obs_dim: int = 42, n_terms: int = len(REWARD_TERMS), seed: int = 0) -> Columns:
    """Random, valid columns for ``n`` rows: each ``(n,)`` or ``(n, width)`` with the field dtype."""
    rng = np.random.default_rng(seed)
    out: Columns = {}
    for field in FIELDS:
        width = field.resolve_width(obs_dim, n_terms)
        shape = (n,) if width is None else (n, width)
        if field.dtype == "bool":
            out[field.name] = rng.random(shape) < 0.5
        elif field.dtype.startswith("int"):
            out[field.name] = rng.integers(0, 1000, shape).astype(field.dtype)
        elif field.name == "sim_time":
            out[field.name] = rng.random(shape) * 20.0
        else:
            out[field.name] = rng.standard_normal(shape).astype(field.dtype)
    return out


@pytest.fixture
def make_header() -> Callable[..., BatchHeader]:
    """Factory: ``make_header(obs_dim=42, reward_terms=REWARD_TERMS, seq=7)``."""
    return _make_header


@pytest.fixture
def make_columns() -> MakeColumns:
    """Factory: ``make_columns(n=16, obs_dim=42, n_terms=3, seed=0)``."""
    return _make_columns


@pytest.fixture
def header() -> BatchHeader:
    return _make_header()


@pytest.fixture
def columns() -> Columns:
    return _make_columns()
