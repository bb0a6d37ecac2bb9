"""The paper's qualitative claims, each called from the 95 % intervals of `stats` (findings.md).

Calls: "A lower than B" holds when A's interval lies wholly below B's, does not hold when it lies wholly
above, and is inconclusive when they overlap. "A not higher than B" (no raise in a safety rate; TIL's
curve not turning up) does not hold only when A's interval lies wholly above B's. "IL's curve turns up" holds
when its last point lies wholly above its lowest point and does not hold when the curve ends on its lowest
point, wholly below the point before. A claim made of several parts holds when every part
holds, does not hold when any part does not, and is inconclusive otherwise; a claim whose rows were not
run says so. Nothing here depends on which way the numbers came out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from dipp_til.experiments.stats import Estimate

HOLDS, NOT, INCONCLUSIVE, NOT_RUN = "holds", "does not hold", "inconclusive", "not run"
STYLE_OUT = "style_error_out"
# step curves (grid.ALL_CURVES names) of IL and TIL per structure
CURVES = {"NN": ("NN / IL", "(NN)/NN"), "NN&CF": ("DIPP", "(NN&CF)/NN&CF")}


@dataclass(frozen=True)
class ResultRow:
    """One configuration of a part ("table", "alpha", "proportion", "steps") and its column estimates."""

    part: str
    structure: str
    label: str
    x: float | None
    estimates: dict[str, Estimate] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.structure}: {self.label}"


@dataclass(frozen=True)
class Finding:
    claim: str
    verdict: str
    evidence: str


def lower(a: Estimate, b: Estimate) -> str:
    """Is a lower than b? (intervals must separate)."""
    if a.high < b.low:
        return HOLDS
    if a.low > b.high:
        return NOT
    return INCONCLUSIVE


def not_higher(a: Estimate, b: Estimate) -> str:
    """Is a not raised above b? (only a separated interval above b counts as a raise)."""
    return NOT if a.low > b.high else HOLDS


def combine(verdicts: Sequence[str]) -> str:
    if not verdicts or NOT_RUN in verdicts:
        return NOT_RUN
    if NOT in verdicts:
        return NOT
    return HOLDS if all(v == HOLDS for v in verdicts) else INCONCLUSIVE


def _find(rows: Sequence[ResultRow], part: str, structure: str, label: str, x: float | None = None):
    for r in rows:
        if r.part == part and r.structure == structure and r.label == label and (x is None or r.x == x):
            return r
    return None


def _ev(row: ResultRow, column: str) -> str:
    return f"{row.name}{'' if row.x is None else f' @{row.x:g}'} {column} {row.estimates[column].fmt(5)}"


def _lower_claim(
    claim: str, pairs: Sequence[tuple[ResultRow | None, ResultRow | None, str, object]]
) -> Finding:
    """pairs: (a, b, column, test) with test(a_est, b_est) → verdict."""
    verdicts, evidence = [], []
    for a, b, column, test in pairs:
        if a is None or b is None or column not in a.estimates or column not in b.estimates:
            verdicts.append(NOT_RUN)
            continue
        verdicts.append(test(a.estimates[column], b.estimates[column]))
        evidence.append(f"{_ev(a, column)} vs {_ev(b, column)} → {verdicts[-1]}")
    return Finding(claim, combine(verdicts), "; ".join(evidence))


def _best(claim: str, rows: Sequence[ResultRow], best_x: float) -> Finding:
    best = next((r for r in rows if r.x == best_x), None)
    others = [r for r in rows if r.x != best_x]
    if best is None or not others:
        return Finding(claim, NOT_RUN, "")
    return _lower_claim(claim, [(best, o, STYLE_OUT, lower) for o in others])


def _turns_up(curve: Sequence[ResultRow], should: bool) -> tuple[str, str]:
    """Does the curve's style error end significantly above its minimum? Verdict of "turns up" (should)
    or of "does not turn up" (not should), with the evidence."""
    if len(curve) < 2:
        return NOT_RUN, ""
    pts = sorted(curve, key=lambda r: r.x)
    low = min(pts, key=lambda r: r.estimates[STYLE_OUT].value)
    last = pts[-1]
    up = lower(low.estimates[STYLE_OUT], last.estimates[STYLE_OUT]) == HOLDS
    text = f"{last.label}: min {_ev(low, STYLE_OUT)}, last {_ev(last, STYLE_OUT)}"
    if should:  # does not hold only when the curve is still falling significantly at its end
        falling = low is last and lower(last.estimates[STYLE_OUT], pts[-2].estimates[STYLE_OUT]) == HOLDS
        return (HOLDS if up else NOT if falling else INCONCLUSIVE), text
    return (NOT if up else HOLDS), text


def findings(rows: Sequence[ResultRow]) -> list[Finding]:
    """The paper's claims, in a fixed order, called from the estimates of `rows`."""
    t = {(r.structure, r.label): r for r in rows if r.part == "table"}
    nn = {k: t.get(("NN", k)) for k in ("None", "NN / IL", "NN / TIL")}
    cf = {k: t.get(("NN&CF", k)) for k in ("None", "CF / Human", "NN&CF / IL (DIPP)", "NN&CF / TIL")}
    out = [
        _lower_claim(
            "NN: TIL lowers the out-of-domain style error against None",
            [(nn["NN / TIL"], nn["None"], STYLE_OUT, lower)],
        ),
        _lower_claim(
            "NN: TIL lowers the out-of-domain style error against IL",
            [(nn["NN / TIL"], nn["NN / IL"], STYLE_OUT, lower)],
        ),
        _lower_claim(
            "NN&CF: TIL lowers the out-of-domain style error against None",
            [(cf["NN&CF / TIL"], cf["None"], STYLE_OUT, lower)],
        ),
        _lower_claim(
            "NN&CF: TIL lowers the out-of-domain style error against IL",
            [(cf["NN&CF / TIL"], cf["NN&CF / IL (DIPP)"], STYLE_OUT, lower)],
        ),
    ]
    for s, il, til in (
        ("NN", nn["NN / IL"], nn["NN / TIL"]),
        ("NN&CF", cf["NN&CF / IL (DIPP)"], cf["NN&CF / TIL"]),
    ):
        out.append(
            _lower_claim(
                f"{s}: IL fits the user's own frames better than TIL (in-domain plan error @3s) but "
                "generalises worse (higher out-of-domain style error)",
                [(il, til, "plan_error_3s", lower), (til, il, STYLE_OUT, lower)],
            )
        )
    others = [r for r in rows if r.part == "table" and r.structure == "NN&CF" and r.label != "NN&CF / TIL"]
    til = cf["NN&CF / TIL"]
    out.append(
        _lower_claim(
            "NN&CF / TIL has the lowest out-of-domain style error of the NN&CF rows, without raising the "
            "collision or red-light rate against NN&CF None",
            [(til, o, STYLE_OUT, lower) for o in others]
            + [(til, cf["None"], "collision", not_higher), (til, cf["None"], "red_light", not_higher)],
        )
    )
    for part, name, best in (("alpha", "α", 100.0), ("proportion", "P", 0.5)):
        for s in ("NN", "NN&CF"):
            sweep = [r for r in rows if r.part == part and r.structure == s]
            out.append(
                _best(
                    f"{s} / TIL: the best {name} (lowest out-of-domain style error) is the paper's {best:g}",
                    sweep,
                    best,
                )
            )
    for structure, (il_name, til_name) in CURVES.items():
        il_curve = [r for r in rows if r.part == "steps" and r.label == il_name]
        til_curve = [r for r in rows if r.part == "steps" and r.label == til_name]
        (v_il, e_il), (v_til, e_til) = _turns_up(il_curve, True), _turns_up(til_curve, False)
        out.append(
            Finding(
                f"{structure}: IL's out-of-domain style error turns up with more fine-tuning steps while "
                "TIL's does not",
                combine([v_il, v_til]),
                "; ".join(e for e in (e_il, e_til) if e),
            )
        )
    return out


def write_findings(path, items: Sequence[Finding], header: str = "") -> None:
    """findings.md: one line per claim: verdict, claim, the numbers behind it."""
    lines = ["# Findings: the paper's claims against our 95 % intervals", ""]
    if header:
        lines += [header, ""]
    lines += [f"- **{f.verdict}** — {f.claim}. {f.evidence}" for f in items]
    lines += ["", (__doc__ or "").split("\n\n")[1].replace("\n", " ")]
    path.write_text("\n".join(lines) + "\n")
