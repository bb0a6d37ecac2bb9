"""Closed-loop tests run single-threaded (batch-1 network calls; on the shared 2-core machine intra-op
threads mostly wait on each other, as in tests/unit/model)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _single_thread(single_thread):
    """Every test here runs with the shared `single_thread` fixture (tests/conftest.py)."""
