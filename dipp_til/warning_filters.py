"""Known third-party warnings that the entry points silence.

Importing `dipp_til` changes no warning filter: the command-line entry points (the top-level scripts and
the `python -m` mains) call it through `entry.setup_entry_point()`, and the test suite lists the same
filters in `pyproject.toml` (pytest's `filterwarnings`). The planning modules import Theseus inside
`theseus_import_quiet()`, which silences its import-time warning for that import only.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator

# Theseus warns at import that the optional scikit-sparse Cholmod solver is missing (we never use it).
SKPARSE_MESSAGE = "Couldn't import skparse"
# NumPy 2 warns when a library's `__array__` lacks the `copy` keyword (Theseus / PyTorch internals).
ARRAY_COPY_MESSAGE = ".*__array__ implementation doesn't accept a copy keyword.*"

KNOWN_WARNINGS: tuple[tuple[str, type[Warning]], ...] = (
    (SKPARSE_MESSAGE, UserWarning),
    (ARRAY_COPY_MESSAGE, DeprecationWarning),
)


def install_warning_filters() -> None:
    """Ignore the `KNOWN_WARNINGS` for the rest of the process (entry points only, never at import)."""
    for message, category in KNOWN_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)


@contextlib.contextmanager
def theseus_import_quiet() -> Iterator[None]:
    """Context for `import theseus`: its scikit-sparse warning is ignored inside, filters restored after."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=SKPARSE_MESSAGE, category=UserWarning)
        yield
