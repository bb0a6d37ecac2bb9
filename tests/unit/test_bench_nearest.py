"""`benchmarks.bench_nearest`: the cases it measures, the pick it reports, and its check that both searches
give the same rows (no timing is asserted)."""

from __future__ import annotations

import pytest

from benchmarks import bench_nearest
from dipp_til.planning.costs.lane import ODD_STEPS
from dipp_til.planning.costs.safety import KEY_STEPS
from dipp_til.planning.nearest import BlockedSearch, dense_is_faster


def test_quick_run_covers_both_searches_per_batch_and_reports_the_pick():
    result = bench_nearest.run(quick=True)
    cases = result["cases"]
    assert [(c["case"], c["batch"]) for c in cases] == [
        (case, b) for b in (1, 2, 4) for case in ("ego", "neighbours")
    ]
    per_scene = {"ego": len(set(ODD_STEPS) | set(KEY_STEPS)), "neighbours": 10 * len(KEY_STEPS)}
    for c in cases:
        assert c["points"] == c["batch"] * per_scene[c["case"]]
        assert c["picks"] == ("dense" if dense_is_faster(c["points"]) else "pruned")
        assert c["dense_us"] > 0 and c["pruned_us"] > 0
        assert c["picks_faster"] == ((c["picks"] == "dense") == (c["dense_us"] <= c["pruned_us"]))
    assert result["table"].count("\n") == len(cases) + 1


def test_rows_that_differ_between_the_searches_stop_the_benchmark(monkeypatch):
    index = BlockedSearch.index
    monkeypatch.setattr(BlockedSearch, "index", lambda self, points: index(self, points) + 1)
    with pytest.raises(AssertionError, match="rows differ"):
        bench_nearest.run(quick=True)
