"""Programs the tests need that pip does not install (Debian's chromium and ROS 1, which .ci/run
installs with apt): a test that finds one missing is skipped locally, with the reason, and fails
under CI, where a missing one means the installation broke and the test would silently not run.
"""

from __future__ import annotations

import os
from typing import NoReturn

import pytest


def in_ci() -> bool:
    """Whether this is a CI run: the environment variable CI is "true" (or "1"), as CI services
    and .ci/run set it."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1")


def missing(what: str, why: str) -> NoReturn:
    """Skip the running test because `what` is not installed (`why`: the details); under CI, fail it."""
    message = f"{what} is not installed here: {why}"
    if in_ci():
        pytest.fail(f"{message} (CI={os.environ['CI']}: .ci/run installs it, so this is a "
                    "failure, not a skip)", pytrace=False)
    pytest.skip(message)
