"""`benchmarks.bench_processing`: per-repeat (paired) ratios and the table that reports them (no timing is
asserted; the workers themselves run in `make bench`)."""

from __future__ import annotations

import pytest

from benchmarks import bench_processing as bp


def _rep(seconds: dict[str, float]) -> dict:
    """A worker report with one file per source, all CPU time in the extract stage."""
    files = []
    for source, cpu in seconds.items():
        stages = dict.fromkeys(bp.STAGES, 0.0) | {"extract": cpu}
        files.append({"source": source, "frames": 10, "scenarios": 2, "cpu_s": stages, "wall_s": stages})
    return {"files": files}


def test_paired_speedups_pair_each_repeat_and_the_table_shows_their_range():
    before = [_rep({"womd": 2.0, "synthetic": 1.0}), _rep({"womd": 3.0, "synthetic": 1.2})]
    after = [_rep({"womd": 1.0, "synthetic": 1.0}), _rep({"womd": 2.0, "synthetic": 0.8})]
    assert bp.paired_speedups(before, after, "womd") == [2.0, 1.5]
    assert bp.paired_speedups(before, after, "synthetic") == pytest.approx([1.0, 1.5])
    summary = {v: bp._summary(r[0], "womd") for v, r in (("before", before), ("after", after))}
    result = {
        "sources": {"womd": {**summary, "speedup_cpu": 2.0, "paired_speedups_cpu": [2.0, 1.5]}},
        "memory": {v: {"peak_rss_mb": 80.0} for v in ("before", "after")},
        "outputs": {"identical": True, "arrays_compared": 6, "frames": 1},
        "load_average_before": [0.1],
        "load_average_after": [0.2],
    }
    table = bp.format_table(result)
    assert "| womd | after / before | | 2.00× (per repeat 1.50–2.00×) |" in table
    assert "| womd | before | 10 | 5.0 |" in table and "| womd | after | 10 | 10.0 |" in table
