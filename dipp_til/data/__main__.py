"""`python -m dipp_til.data {process,synth,users} ...`: dispatch to the subcommand's `main(argv)`.

Subcommand modules are imported lazily, so a missing or broken one only fails its own subcommand.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from dipp_til.entry import setup_entry_point

SUBCOMMANDS = {
    "process": ("dipp_til.data.process", "scenario TFRecords -> DIPP frame .npz files"),
    "synth": ("dipp_til.data.synth", "write synthetic WOMD-format scenario TFRecords"),
    "users": ("dipp_til.data.users", "rule-based classes + k-means user sets from a test split"),
}


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand with the remaining arguments; returns its exit code (2 on usage errors)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    epilog = "\n".join(f"  {name:8s} {text}" for name, (_, text) in SUBCOMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="python -m dipp_til.data",
        description="dipp-til data commands; `<command> --help` shows each command's options.",
        epilog="commands:\n" + epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("command", choices=sorted(SUBCOMMANDS))
    args = parser.parse_args(argv[:1])
    module_name = SUBCOMMANDS[args.command][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module_name.startswith(exc.name):
            parser.error(f"command {args.command!r} is not available: module {module_name} not found")
        raise
    entry = getattr(module, "main", None)
    if not callable(entry):
        parser.error(f"command {args.command!r} is not available: {module_name} has no main(argv)")
    return int(entry(argv[1:]) or 0)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    sys.exit(main())
