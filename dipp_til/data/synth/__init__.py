"""Synthetic WOMD-format urban scenarios: the embedded default dataset (README: synthetic data).

`generate(seed, index)` simulates one scenario (numpy), `to_proto` converts it to a WOMD `Scenario`,
`write_dataset` / `main` write sharded TFRecords (`python -m dipp_til.data synth`).
"""

from __future__ import annotations

from dipp_til.data.synth.cli import main, write_dataset
from dipp_til.data.synth.convert import to_proto
from dipp_til.data.synth.scenario import SynthScenario, generate

__all__ = ["main", "write_dataset", "to_proto", "generate", "SynthScenario"]
