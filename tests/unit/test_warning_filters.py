"""Importing dipp_til installs no warning filter; the entry points' filters silence the known warnings."""

from __future__ import annotations

import subprocess
import sys
import warnings

from dipp_til.warning_filters import KNOWN_WARNINGS, install_warning_filters

PROBE = """
import warnings
before = list(warnings.filters)
import dipp_til
assert warnings.filters == before, "import dipp_til changed warnings.filters"
import numpy, torch  # third-party packages install filters of their own at import
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import theseus  # its import-time warning is emitted here, before our modules
before = list(warnings.filters)
import dipp_til.evaluation.open_loop, dipp_til.learning.finetune, dipp_til.planning.planner
assert warnings.filters == before, [f for f in warnings.filters if f not in before]
print(len(caught))
"""


def test_importing_the_package_installs_no_warning_filter() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.split()[-1]) >= 1  # the probe did see Theseus's warning, so it was live


def test_planner_import_is_quiet_without_filters() -> None:
    code = "import warnings; warnings.simplefilter('default'); import dipp_til.planning.planner"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "skparse" not in out.stderr


def test_install_warning_filters_ignores_each_known_warning() -> None:
    messages = {
        UserWarning: "Couldn't import skparse.cholmod. Cholmod solver won't work.",
        DeprecationWarning: "__array__ implementation doesn't accept a copy keyword, so passing copy=False",
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        install_warning_filters()
        for category, message in messages.items():
            warnings.warn(message, category, stacklevel=1)
        warnings.warn("an unrelated warning", UserWarning, stacklevel=1)
    assert [str(w.message) for w in caught] == ["an unrelated warning"]
    assert {category for _, category in KNOWN_WARNINGS} == set(messages)
