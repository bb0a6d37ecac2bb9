"""keep_freed_memory: freed large tensors are reused instead of faulted in again (glibc only)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dipp_til import allocator

CHILD = """
import json, resource, sys
if sys.argv[1] == "1":
    from dipp_til.allocator import keep_freed_memory
    applied = keep_freed_memory()
else:
    applied = False
import torch
torch.set_num_threads(1)
# a point-net layer pair with its backward, as the lane encoder runs it: 20-80 MB tensors per step
x = torch.randn(200_000, 27)
w1, w2 = torch.randn(96, 27, requires_grad=True), torch.randn(64, 96, requires_grad=True)
def step():
    h = torch.relu(torch.nn.functional.linear(x, w1))
    torch.relu(torch.nn.functional.linear(h, w2)).sum().backward()
step()
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(6):
    step()
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0
import os
print(json.dumps({"applied": applied, "faults": faults, "env": os.environ.get("MALLOC_MMAP_MAX_")}))
"""


def _child(tuned: bool, **env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in {n for _, _, n in allocator.SETTINGS}}
    clean.pop(allocator.OPT_OUT, None)
    out = subprocess.run(
        [sys.executable, "-c", CHILD, "1" if tuned else "0"],
        env={**clean, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


glibc_only = pytest.mark.skipif(allocator._glibc() is None, reason="C library is not glibc")


@glibc_only
def test_freed_tensors_are_reused_without_page_faults() -> None:
    base, tuned = _child(False), _child(True)
    assert not base["applied"] and tuned["applied"]
    pages = 6 * 200_000 * (96 + 64) * 4 // 4096  # the two activations of six steps, in pages
    assert base["faults"] > pages  # glibc's default: every large tensor is a fresh mmap, faulted in
    assert tuned["faults"] < 0.5 * base["faults"]  # mostly reused heap memory
    assert tuned["env"] == "0"  # exported for the processes it starts


@glibc_only
def test_opt_out_and_user_settings_are_respected() -> None:
    assert not _child(True, **{allocator.OPT_OUT: "0"})["applied"]
    user = _child(True, MALLOC_MMAP_MAX_="7")
    assert not user["applied"] and user["env"] == "7"
