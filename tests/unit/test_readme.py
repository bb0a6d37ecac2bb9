"""The README's cost-term swapping example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"


def _python_block(after_heading: str) -> str:
    text = README.read_text()
    section = text.split(after_heading, 1)[1]
    match = re.search(r"```python\n(.*?)```", section, flags=re.S)
    assert match, f"no python block after {after_heading!r}"
    return match.group(1)


def test_swap_cost_term_example_runs(capsys):
    namespace: dict = {}
    exec(compile(_python_block("## Swapping a planner cost term"), "README-swap", "exec"), namespace)
    planner, out = namespace["planner"], namespace["out"]
    assert planner.num_terms == 8
    assert "cautious_speed" in planner.term_names and "lane_theta" not in planner.term_names
    assert tuple(out.controls.shape) == (2, 50, 2)
    assert "cautious_speed" in capsys.readouterr().out
    # The user-defined residual is zero when cruising at 80 % of the 10 m/s limit.
    term = namespace["CautiousSpeed"]()
    state = namespace["state"].clone()
    state[:, 0, 3] = 8.0
    aux = {"current_state": state, "ref_line_info": namespace["ref"]}
    r = term.residual(namespace["torch"].zeros(2, 50, 2), aux)
    assert float(r.abs().max()) < 1e-5
    assert term.has_analytic_jacobian  # the example keeps the fast path
