"""Model tests run single-threaded: their tensors are small, and on the shared 2-core CI machine
intra-op threads mostly wait on each other (measured: 10× slower with 2 threads under load)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
