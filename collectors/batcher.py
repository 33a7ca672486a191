"""Accumulate env steps into transition-batch columns (rows = steps x envs, step-major).

Row ``t * num_envs + i`` of a batch is env ``i`` at the batch's ``t``-th step. Columns are allocated
once per batch with the schema's dtypes (``schemas.transition.allocate_columns``), so filling a row
block is one cast-and-copy per column and ``build_batch`` needs no further conversion.
"""

from __future__ import annotations

import numpy as np

from schemas import FIELD_NAMES
from schemas.transition import allocate_columns

STEP_COLUMNS: tuple[str, ...] = tuple(name for name in FIELD_NAMES if name != "policy_action")
"""Columns copied from the env's ``StepOutput`` (``policy_action`` comes from the policy)."""


class Batcher:
    """Fills ``steps_per_batch`` control steps of ``num_envs`` robots into one set of columns.

    Args:
        num_envs: N robots per step.
        steps_per_batch: control steps per batch; a full batch has ``steps_per_batch * num_envs`` rows.
        obs_dim: observation width.
        n_terms: number of reward terms.
    """

    def __init__(self, num_envs: int, steps_per_batch: int, obs_dim: int, n_terms: int) -> None:
        if num_envs < 1 or steps_per_batch < 1:
            raise ValueError("num_envs and steps_per_batch must be >= 1")
        self.num_envs = num_envs
        self.steps_per_batch = steps_per_batch
        self.obs_dim = obs_dim
        self.n_terms = n_terms
        self.steps = 0
        self._columns = self._allocate()

    def _allocate(self) -> dict[str, np.ndarray]:
        return allocate_columns(self.num_envs * self.steps_per_batch, self.obs_dim, self.n_terms)

    @property
    def full(self) -> bool:
        return self.steps >= self.steps_per_batch

    @property
    def rows(self) -> int:
        """Rows filled so far."""
        return self.steps * self.num_envs

    def add(self, out: object, policy_action: np.ndarray) -> None:
        """Append one step: ``out`` is a ``StepOutput`` (fields Shape (N, ...)), ``policy_action`` (N, 12)."""
        if self.full:
            raise RuntimeError("batch is full; take() it first")
        lo = self.steps * self.num_envs
        hi = lo + self.num_envs
        cols = self._columns
        for name in STEP_COLUMNS:
            cols[name][lo:hi] = getattr(out, name)
        cols["policy_action"][lo:hi] = policy_action
        self.steps += 1

    def take(self) -> dict[str, np.ndarray]:
        """The filled rows as columns (a partial batch is sliced); starts a fresh batch."""
        rows = self.rows
        cols = self._columns
        if rows < len(cols["env_id"]):
            cols = {name: np.ascontiguousarray(value[:rows]) for name, value in cols.items()}
        self._columns = self._allocate()
        self.steps = 0
        return cols
