"""The users' style-feature expectation tables (`user_expectations.md` / `.csv`, the paper's layout).

Written by `python -m dipp_til.data users` (`data/users.py`) next to the user sets.
"""

from __future__ import annotations

import csv
from pathlib import Path

from dipp_til.atomic import atomic_file
from dipp_til.style.features import PAPER_LABELS

# Paper Table "style feature expectations" (README "Open-loop evaluation"), PAPER_LABELS order.
PAPER_EXPECTATIONS: dict[str, dict[int, tuple[float, ...]]] = {
    "straight": {
        1: (0.03089, 0.00030, 0.00620, 0.00417, 0.03358, 0.00671, 0.00127),
        2: (0.10873, 0.00549, 0.00001, 0.00166, 0.04181, 0.00465, 0.00073),
        3: (0.00126, 0.00030, 0.00333, 0.00123, 0.02078, 0.00678, 0.00002),
    },
    "turn": {
        1: (0.04955, 0.16039, 0.05637, 0.01409, 0.03583, 0.02098, 0.00207),
        2: (0.26095, 0.11560, 0.02183, 0.01154, 0.04054, 0.02136, 0.00141),
        3: (0.00807, 0.01139, 0.03083, 0.01343, 0.03805, 0.01948, 0.00305),
    },
}


def expectation_table(expect: dict[str, dict[int, list[float]]], digits: int = 5) -> list[list[str]]:
    """Rows [class, user, 7 values] in the paper's layout (straight users then turn users)."""
    return [
        [c, f"U{u}", *[f"{v:.{digits}f}" for v in vals]]
        for c, per in expect.items()
        for u, vals in per.items()
    ]


def write_tables(save_path: Path, expect: dict[str, dict[int, list[float]]]) -> None:
    header = ["Behaviour", "User", *PAPER_LABELS]
    rows = expectation_table(expect)
    with atomic_file(save_path / "user_expectations.csv", "w") as fh:
        csv.writer(fh).writerows([header, *rows])
    paper = expectation_table(
        {c: {u: list(v) for u, v in per.items()} for c, per in PAPER_EXPECTATIONS.items()}
    )
    lines = ["# Style feature expectations", "", "Ours (ground-truth features of each user set):", ""]
    for title, body in (("", rows), ("Paper (WOMD, for reference):", paper)):
        if title:
            lines += ["", title, ""]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in body]
    with atomic_file(save_path / "user_expectations.md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
