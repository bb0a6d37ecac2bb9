"""Shared pytest fixtures. Engineers add fixtures here with small edits (one section each)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from dipp_til.allocator import keep_freed_memory
from dipp_til.data.frame_factory import write_tiny_frames

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
WOMD_DIR = SHARED / "data" / "womd"

# Keep the suite stable on the 2-core CI machine.
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
# As the entry points do (dipp_til.allocator): large freed tensors are reused instead of faulted in again.
keep_freed_memory()


@pytest.fixture(scope="session")
def womd_dir() -> Path:
    """Folder of the two real WOMD scenarios (../shared/data/womd); skips when absent."""
    if not WOMD_DIR.is_dir() or not any(WOMD_DIR.glob("*.tfrecord")):
        pytest.skip("real WOMD samples not available (../shared/data/womd)")
    return WOMD_DIR


@pytest.fixture
def single_thread():
    """Run a test with one torch thread (small tensors: on the 2-core machine intra-op threads mostly wait
    on each other); folders that want it for every test use it from an autouse fixture."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


# ---------------------------------------------------------------------------------------------
# Tiny synthetic frames, from the library's frame factory (dipp_til.data.frame_factory).
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def tiny_frames(tmp_path_factory) -> Path:
    """16 tiny synthetic road frames (`frame_factory.write_tiny_frames`); shared, do not modify."""
    out = tmp_path_factory.mktemp("tiny_frames")
    write_tiny_frames(out, num_frames=16, seed=0)
    return out
