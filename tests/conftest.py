"""Fixtures shared by the test packages, and the CI rule for root-only tests.

Root-only tests (network namespaces, tmpfs mounts for a full disk or a read-only directory) skip
where they cannot run, visibly (``-ra`` lists each skip with its reason). In CI (``CI=true``), which
runs as root, such a skip means a promise went unchecked, so there it is reported as a failure. A test
is root-only when it carries ``@pytest.mark.root_only`` or its skip reason names one of
:data:`ROOT_ONLY_REASONS`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.pipeline.test_recorder_harness import Procs, procs_in

ROOT_ONLY_REASONS = ("needs root", "network namespaces unavailable")
"""Skip reasons that mean "this machine lacks root": the wording of the root-only tests' skips."""


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "root_only: needs root; in CI (CI=true) a skip of it is a failure")


def _skip_reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    return longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if not report.skipped or os.environ.get("CI") != "true" or hasattr(report, "wasxfail"):
        return
    reason = _skip_reason(report)
    if item.get_closest_marker("root_only") is not None or any(r in reason for r in ROOT_ONLY_REASONS):
        report.outcome = "failed"
        report.longrepr = f"root-only test skipped in CI (CI=true), its promise unchecked: {reason}"


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    """Child processes (router, recorder, collectors) started by a test; all stopped afterwards."""
    yield from procs_in(tmp_path)
