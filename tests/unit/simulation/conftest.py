"""Closed-loop tests run single-threaded (batch-1 network calls; on the shared 2-core machine intra-op
threads mostly wait on each other, as in tests/unit/model)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
