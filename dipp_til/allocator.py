"""Keep freed memory in the process: glibc malloc settings for large, short-lived tensors.

PyTorch's CPU allocator takes every tensor from `malloc`. glibc serves blocks above its mmap threshold
(at most 32 MiB) with a fresh `mmap` and unmaps them on free, and it trims the heap top back to the
kernel; the next allocation of the same size faults every page in again, zero-filled. The small
network's lane encoder alone makes tensors of ≈ 80 MiB per fine-tuning step (64 frames × 11 agents ×
6 lanes × 50 points × 96 channels), so on this 2-core machine about half of a fine-tuning step was
kernel page-fault time (README "Benchmarks": `benchmarks/bench_allocator.py`). With mmap off and
trimming off, freed blocks are reused: peak resident memory stays held by the process instead.

`keep_freed_memory()` applies the settings to the running process (`mallopt`) and exports them as
glibc's environment variables so that processes started from it (spawned workers, subprocesses) get
them from their first allocation. The entry points call it (`entry.setup_entry_point()`);
importing `dipp_til` changes nothing. No-op where the C library is not glibc, and when
`DIPP_TIL_KEEP_FREED_MEMORY=0` or the user has set any of the variables already.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

LOG = logging.getLogger(__name__)

OPT_OUT = "DIPP_TIL_KEEP_FREED_MEMORY"
# mallopt parameter numbers (glibc malloc.h) with the value set and glibc's environment variable.
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4
TRIM_THRESHOLD = 2**31 - 1  # give the heap top back only beyond 2 GiB free (mallopt takes an int)
TOP_PAD = 256 << 20  # grow the heap in steps of 256 MiB (address space; pages are touched when used)
SETTINGS = (
    (M_MMAP_MAX, 0, "MALLOC_MMAP_MAX_"),
    (M_TRIM_THRESHOLD, TRIM_THRESHOLD, "MALLOC_TRIM_THRESHOLD_"),
    (M_TOP_PAD, TOP_PAD, "MALLOC_TOP_PAD_"),
)

_applied: bool | None = None


def _glibc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        version = libc.gnu_get_libc_version
    except (OSError, AttributeError):
        return None
    version.restype = ctypes.c_char_p
    LOG.debug("glibc %s", version().decode())
    return libc


def keep_freed_memory() -> bool:
    """Apply the settings once per process; True when they are in effect (see the module docstring)."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get(OPT_OUT, "1") == "0":
        LOG.debug("%s=0: malloc settings left as they are", OPT_OUT)
        return False
    if any(name in os.environ for _, _, name in SETTINGS):
        LOG.debug("malloc environment variables set by the user: left as they are")
        return False
    libc = _glibc()
    if libc is None:
        return False
    libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    if not all(libc.mallopt(param, value) == 1 for param, value, _ in SETTINGS):
        LOG.warning("mallopt refused a setting: glibc malloc left partly at its defaults")
        return False
    for _, value, name in SETTINGS:
        os.environ[name] = str(value)
    _applied = True
    return True
