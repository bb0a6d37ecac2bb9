"""Atomic, exclusive file writes shared by every writer of results.

`atomic_file(target)` yields a file object on a fresh temp file in the target's folder, created with
O_CREAT | O_EXCL | O_NOFOLLOW and a random name (`tempfile.mkstemp`), so a planted file or symlink is
never written through; on success the temp file gets the usual permissions (0666 & ~umask) and
replaces `target` with `os.replace` (which replaces a link at `target` itself, never its destination).
On any error the temp file is removed and `target` is untouched.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_file(
    target: str | os.PathLike, mode: str = "wb", prefix: str | None = None, fsync: bool = False
) -> Iterator[IO]:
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


def other_files(folder: Path, patterns: tuple[str, ...]) -> list[str]:
    """Names in `folder` matching none of the glob `patterns` ([] when the folder does not exist)."""
    if not folder.is_dir():
        return []
    ours = {p.name for pat in patterns for p in folder.glob(pat)}
    return sorted(p.name for p in folder.iterdir() if p.name not in ours)


def replace_folder(new: Path, out: Path) -> None:
    """Put the complete folder `new` in place of `out`: the old contents go as a whole, never mixed with
    the new ones (two renames in the same parent folder, then the old copy is deleted)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(new, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
