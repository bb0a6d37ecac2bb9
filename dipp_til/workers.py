"""Worker-process hygiene: workers end when their parent dies.

`die_with_parent` is a pool initializer / DataLoader `worker_init_fn`: on Linux it asks the kernel to
send SIGKILL to this process when its parent exits (prctl PR_SET_PDEATHSIG), so killing `process` or a
training run never leaves orphaned workers behind. Elsewhere it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys

log = logging.getLogger(__name__)
_PR_SET_PDEATHSIG = 1


def die_with_parent(*_args: object) -> None:
    """Make the calling (worker) process receive SIGKILL when its parent dies (Linux only)."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            log.debug("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())
            return
    except OSError as exc:  # no libc: keep the default behaviour
        log.debug("cannot load libc for prctl: %s", exc)
        return
    if os.getppid() != parent:  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGKILL)
