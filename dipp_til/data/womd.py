"""Read and write WOMD `Scenario` TFRecord files with our own schema (no TensorFlow, docs/ARCHITECTURE.md)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator

from google.protobuf.message import DecodeError

from dipp_til.data.schema import Scenario
from dipp_til.data.tfrecord import CorruptRecordError, read_records, write_records


def parse_scenario(data: bytes) -> Scenario:
    """Parse one serialised `Scenario` (raises `google.protobuf.message.DecodeError` on bad bytes)."""
    scenario = Scenario()
    scenario.ParseFromString(data)
    return scenario


def iter_scenarios(path: str | os.PathLike) -> Iterator[tuple[int, Scenario]]:
    """Stream `(record byte offset, Scenario)` from a TFRecord file.

    A record whose CRCs pass but whose bytes are not a valid `Scenario` raises `CorruptRecordError`
    at its offset, like a framing error.
    """
    for offset, data in read_records(path):
        try:
            scenario = parse_scenario(data)
        except DecodeError as exc:
            raise CorruptRecordError(path, offset, f"not a Scenario protobuf: {exc}") from exc
        yield offset, scenario


def read_scenarios(path: str | os.PathLike) -> Iterator[Scenario]:
    """Stream the `Scenario` records of a TFRecord file (see `iter_scenarios` for errors)."""
    for _, scenario in iter_scenarios(path):
        yield scenario


def write_scenarios(path: str | os.PathLike, scenarios: Iterable[Scenario]) -> int:
    """Write scenarios to a TFRecord file atomically; returns the number of records."""
    return write_records(path, (s.SerializeToString() for s in scenarios))
