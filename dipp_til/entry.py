"""Process set-up of the command-line entry points (the top-level scripts and the `python -m` mains).

Importing `dipp_til` changes no process-wide state; each entry point calls `setup_entry_point()` first.
"""

from __future__ import annotations

from dipp_til.allocator import keep_freed_memory
from dipp_til.warning_filters import install_warning_filters


def setup_entry_point() -> None:
    """Silence the known third-party warnings and keep freed memory in the process (`allocator`)."""
    install_warning_filters()
    keep_freed_memory()
