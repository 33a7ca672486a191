"""Fixtures shared by the test packages."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.pipeline.test_recorder_harness import Procs, procs_in


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    """Child processes (router, recorder, collectors) started by a test; all stopped afterwards."""
    yield from procs_in(tmp_path)
