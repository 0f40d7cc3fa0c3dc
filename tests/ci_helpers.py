"""Skips that must not pass quietly in CI: with ``CI=true`` a missing prerequisite fails the test."""

from __future__ import annotations

import os

import pytest


def skip_unless_ci(reason: str) -> None:
    """``pytest.skip(reason)`` locally; ``pytest.fail`` when the ``CI`` environment variable is ``true``."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true, so this may not be skipped: {reason}")
    pytest.skip(reason)
