"""Open-loop inputs: a bad test frame is a named skip; a class without frames is reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dipp_til.data.process_io import write_frame
from dipp_til.evaluation import open_loop
from dipp_til.evaluation.open_loop import OpenLoopConfig, missing_classes
from dipp_til.types import FRAME_SHAPES


def test_bad_test_frame_is_skipped_and_named(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for i in range(3):
        write_frame(tmp_path / f"t_{i}.npz", {k: rng.standard_normal(s).astype(np.float32)
                                              for k, s in FRAME_SHAPES.items()})  # fmt: skip
    (tmp_path / "t_bad.npz").write_bytes(b"PK\x03\x04" + bytes(40))
    loader = open_loop.test_batches(OpenLoopConfig(test_set=str(tmp_path), batch_size=2, num_workers=0))
    assert [i for b in loader for i in b.frame_ids] == ["t_0", "t_1", "t_2"]
    assert list(loader.skipped) == [str(tmp_path / "t_bad.npz")]


def test_missing_classes_named_per_domain() -> None:
    recs = [{"domain": "out", "class": "straight"}, {"domain": "in", "class": "straight"},
            {"domain": "in", "class": "turn"}]  # fmt: skip
    assert missing_classes(recs) == ["out/turn"]
    assert missing_classes(recs + [{"domain": "out", "class": "turn"}]) == []
    assert missing_classes(recs, out_domain=False) == []  # capped / plan-classified test split
