"""Atomic, exclusive file writes shared by every writer of results (issue 14).

`atomic_file(target)` yields a file object on a fresh temp file in the target's folder, created with
O_CREAT | O_EXCL | O_NOFOLLOW and a random name (`tempfile.mkstemp`), so a planted file or symlink is
never written through; on success the temp file gets the usual permissions (0666 & ~umask) and
replaces `target` with `os.replace` (which replaces a link at `target` itself, never its destination).
On any error the temp file is removed and `target` is untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_file(target: str | os.PathLike, mode: str = "wb", prefix: str | None = None,
                fsync: bool = False) -> Iterator[IO]:
    """Write `target` atomically through an exclusively created temp file (see the module docstring).

    mode: "wb" or "w" (text, newline=""); prefix: temp-name prefix (default ".{name}."), suffix ".tmp".
    """
    target = Path(target)
    fd, tmp = tempfile.mkstemp(prefix=prefix or f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": "", "encoding": "utf-8"})) as fh:
            yield fh
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(target: str | os.PathLike, payload: bytes, prefix: str | None = None) -> None:
    """Write `payload` to `target` atomically and exclusively."""
    with atomic_file(target, "wb", prefix) as fh:
        fh.write(payload)


def atomic_write_text(target: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `target` atomically and exclusively."""
    atomic_write_bytes(target, text.encode("utf-8"))
