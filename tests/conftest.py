"""Rules for the whole suite.

A test that needs a system package it cannot find skips with a reason naming the Debian package,
e.g. `pytest.skip("needs podman (Debian package podman)")`, and one that needs a Python package of
the `test` extra uses `pytest.importorskip`. Under CI (environment CI=true), where `.ci/run`
installs all of them, such a skip is turned into a failure, so that CI cannot pass with a suite
that silently ran less. Other skips (e.g. "this machine has CUDA") stay skips.
"""
from __future__ import annotations

import os
import re

import pytest

#: skip reasons that say something installable is missing
MISSING_PACKAGE = re.compile(r"Debian package|Debian's package|apt-get install|could not import", re.IGNORECASE)


def in_ci() -> bool:
    """True when the environment says this is a CI run (CI=true, as `.ci/run` and most CI services set)."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def fail_missing_package_skip(report) -> None:
    """Under CI, turn `report` from skipped into failed when its reason names a missing package."""
    if not (in_ci() and report.skipped) or hasattr(report, "wasxfail"):
        return
    longrepr = report.longrepr
    reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    if MISSING_PACKAGE.search(reason):
        report.outcome = "failed"
        report.longrepr = f"CI=true and a package is missing (.ci/run installs it), so this skip fails: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    fail_missing_package_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    fail_missing_package_skip(outcome.get_result())
