"""Model tests run single-threaded: their tensors are small, and on the shared 2-core CI machine
intra-op threads mostly wait on each other (measured: 10× slower with 2 threads under load)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _single_thread(single_thread):
    """Every test here runs with the shared `single_thread` fixture (tests/conftest.py)."""
