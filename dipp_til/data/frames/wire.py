"""Exact vectorised decoding of repeated sub-messages of fixed-size scalar fields from protobuf wire bytes.

Reading a track's 91–201 `ObjectState`s or a polyline's `MapPoint`s attribute by attribute costs ~1 µs
per field through the protobuf API and dominated a scenario's set-up. Here each message's bytes are cut
from the record the scenario was parsed from (`ScenarioWire`), or else serialised once (protobuf's own
encoder, in C), and every entry of one repeated field is decoded with numpy.

Exactness: entries are found as a protobuf parser finds them: from the field's first tag on a top-level
field boundary of the message, each entry starts where the previous one ends (the chain of one-byte
lengths is followed by pointer doubling). Inside an entry, fields are read tag by tag (each known tag
has a fixed size: doubles, floats, one-byte bools); a repeated scalar keeps its last value and an absent
one reads 0, as in protobuf. A message is decoded only if the chain holds exactly as many entries as the
message has and every entry parses completely (no unknown tag, no multi-byte length or bool); otherwise
it is reported as not decoded and the caller reads it through the protobuf API. Values are the wire's
little-endian doubles and floats (protobuf hands floats out widened to double, as numpy does here).
"""

from __future__ import annotations

from collections.abc import Container, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

WIRE_VARINT, WIRE_FIXED64, WIRE_LEN, WIRE_FIXED32 = 0, 1, 2, 5
_SIZE = {WIRE_FIXED64: 9, WIRE_FIXED32: 5, WIRE_VARINT: 2}  # tag byte + value (bool varint: one byte)


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    """(value, position after it) of the varint at pos; raises IndexError past the end."""
    value, shift = 0, 0
    while True:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def field_offset(buf: bytes, field: int) -> int | None:
    """Offset of the first top-level occurrence of length-delimited `field` in message bytes, or None
    (absent, or malformed bytes)."""
    pos, n = 0, len(buf)
    try:
        while pos < n:
            start = pos
            key, pos = _varint(buf, pos)
            number, wire = key >> 3, key & 7
            if number == field and wire == WIRE_LEN:
                return start
            if wire == WIRE_LEN:
                size, pos = _varint(buf, pos)
                pos += size
            else:
                pos = _skip_scalar(buf, pos, wire)
    except (IndexError, ValueError):
        return None
    return None


def _skip_scalar(buf: bytes, pos: int, wire: int) -> int:
    """Position after the varint / 64-bit / 32-bit value at pos; ValueError for another wire type."""
    if wire == WIRE_VARINT:
        return _varint(buf, pos)[1]
    if wire == WIRE_FIXED64:
        return pos + 8
    if wire == WIRE_FIXED32:
        return pos + 4
    raise ValueError(f"wire type {wire}")


def payload_spans(
    buf: bytes, fields: Container[int], lo: int = 0, hi: int | None = None
) -> dict[int, list[tuple[int, int]]] | None:
    """[start, end) of the payload of every top-level length-delimited occurrence of each of `fields` in
    the message bytes buf[lo:hi], in wire order; None when those bytes do not walk as fields up to hi
    exactly (malformed, or a group / unknown wire type)."""
    pos, end = lo, len(buf) if hi is None else hi
    out: dict[int, list[tuple[int, int]]] = {f: [] for f in fields}  # type: ignore[attr-defined]
    try:
        while pos < end:
            key = buf[pos]
            key, pos = (key, pos + 1) if key < 0x80 else _varint(buf, pos)
            wire = key & 7
            if wire == WIRE_LEN:
                size = buf[pos]
                size, pos = (size, pos + 1) if size < 0x80 else _varint(buf, pos)
                spans = out.get(key >> 3)
                if spans is not None:
                    spans.append((pos, pos + size))
                pos += size
            else:
                pos = _skip_scalar(buf, pos, wire)
    except (IndexError, ValueError):
        return None
    return out if pos == end else None


@dataclass
class ScenarioWire:
    """Serialised sub-messages of a parsed `Scenario` cut from the record bytes it was parsed from, so that
    `track_states` and `polylines_xy` decode them without serialising them again (one `SerializeToString`
    per track and map feature was most of the decoding's cost).

    `tracks`: the bytes of each track (views of the record, as `scenario.tracks`), or None; `features`:
    per map feature the bytes of its set `feature_data` member, or None where a feature must be serialised
    instead. A part is cut only where it is exactly what the parser read into that message: the record
    walks as fields, the repeated fields hold as many occurrences as the parsed scenario has, and the
    feature's member is the one occurrence of any `feature_data` field in it (a repeated or replaced
    member is merged or reset by the parser, and is then serialised)."""

    tracks: list[memoryview] | None
    features: list[memoryview | None]

    @classmethod
    def of(cls, scenario, data: bytes) -> ScenarioWire:
        fields = scenario.DESCRIPTOR.fields_by_name
        track_no, feature_no = fields["tracks"].number, fields["map_features"].number
        top = payload_spans(data, (track_no, feature_no))
        none = cls(None, [None] * len(scenario.map_features))
        if top is None:
            return none
        tracks = top[track_no]
        view = memoryview(data)  # parts are views of the record: `decode_entries` joins them once
        tracks_bytes = [view[a:b] for a, b in tracks] if len(tracks) == len(scenario.tracks) else None
        spans = top[feature_no]
        if len(spans) != len(scenario.map_features):
            return cls(tracks_bytes, none.features)
        member = {f.name: f.number for f in _feature_oneof(scenario).fields}
        numbers = tuple(member.values())
        features: list[memoryview | None] = []
        for (a, b), feature in zip(spans, scenario.map_features):
            kind = feature.WhichOneof("feature_data")
            span = None if kind is None else _id_and_member(data, a, b, member[kind])
            if span is None and kind is not None:  # any other layout: walk every field
                inner = payload_spans(data, numbers, a, b)
                if inner is not None and sum(map(len, inner.values())) == 1 and len(inner[member[kind]]) == 1:
                    span = inner[member[kind]][0]
            features.append(None if span is None else view[span[0] : span[1]])
        return cls(tracks_bytes, features)


def _id_and_member(data: bytes, a: int, b: int, number: int) -> tuple[int, int] | None:
    """The payload span of a map feature data[a:b] laid out as serialisers write one: field `number`
    (length-delimited) and an optional `id` varint (field 1) before or after it, nothing else; else None."""
    if number >= 16:  # two-byte tags: not this layout
        return None
    try:
        pos = _skip_id(data, a)
        if data[pos] != (number << 3 | WIRE_LEN):
            return None
        size, start = _varint(data, pos + 1)
        end = start + size
        after = _skip_id(data, end) if pos == a and end < b else end  # no id before it: one may follow
    except (IndexError, ValueError):
        return None
    return (start, end) if after == b else None


def _skip_id(data: bytes, pos: int) -> int:
    """Position after an `id` field (tag 0x08 and its varint) at pos, or pos when there is none."""
    if data[pos] != 0x08:
        return pos
    pos += 1
    while data[pos] & 0x80:
        pos += 1
    return pos + 1


def _feature_oneof(scenario):
    return scenario.DESCRIPTOR.fields_by_name["map_features"].message_type.oneofs_by_name["feature_data"]


@dataclass
class Entries:
    """The entries of one repeated field of many messages, in message then wire order: `owner` (E,)
    message index, `step` (E,) index within the message; `groups`: per byte layout, the entry indices
    (g,), their payload bytes (g, L) uint8 and {field number: value offset in the payload}. `decoded`
    (M,) per message (False: read it through the protobuf API; its entries are not listed)."""

    owner: np.ndarray
    step: np.ndarray
    groups: list[tuple[np.ndarray, np.ndarray, dict[int, int]]]
    decoded: np.ndarray

    def values(self, field: int, dtype: str) -> np.ndarray:
        """(E,) float64 value of scalar `field` ('<f8', '<f4' or '|u1') per entry, 0 where absent."""
        out = np.zeros(len(self.owner))
        for index, rows, offsets in self.groups:
            if field in offsets:
                out[index] = field_column(rows, offsets[field], dtype)
        return out


def field_column(rows: np.ndarray, at: int, dtype: str) -> np.ndarray:
    """(g,) values of the fixed-size scalar at byte `at` of each payload row (g, L) uint8: a strided view
    of the rows' bytes as `dtype` (one loop over the rows where a copy of each row's bytes loops byte by
    byte)."""
    rows = np.ascontiguousarray(rows)
    if len(rows) == 0:
        return np.zeros(0, dtype=dtype)
    return np.ndarray((len(rows),), dtype=dtype, buffer=rows, offset=at, strides=(rows.strides[0],))


def _uniform(data: np.ndarray, tag: int, first_at: np.ndarray, ends: np.ndarray, counts: np.ndarray):
    """Messages whose entries all have their first entry's length: (ok (M,), pos (E,), owner (E,)).

    Entry k of such a message starts at first + k·(L + 2); each start is checked to hold the tag and the
    length byte L, so these are exactly the positions the chain of lengths visits."""
    has = (first_at >= 0) & (counts > 0)
    if not has.any():
        none = np.zeros(0, dtype=np.int64)
        return has, none, none
    length = np.where(has, data[np.where(has, first_at + 1, 0)].astype(np.int64), 0)
    fits = has & (length < 0x80) & (first_at + counts * (length + 2) <= ends)
    idx = np.flatnonzero(fits)
    owner = np.repeat(idx, counts[idx])
    k = np.arange(len(owner)) - np.repeat(np.cumsum(counts[idx]) - counts[idx], counts[idx])
    pos = first_at[owner] + k * (length[owner] + 2)
    good = (data[pos] == tag) & (data[pos + 1] == length[owner])
    ok = fits.copy()
    ok[owner[~good]] = False
    keep = ok[owner]
    return ok, pos[keep], owner[keep]


def _chain(
    data: np.ndarray, tag: int, starts: np.ndarray, ends: np.ndarray, firsts: np.ndarray, counts: np.ndarray
):
    """Entry positions reachable from each message's first entry (see module doc): (pos (E,), owner)."""
    first_at = np.where(firsts >= 0, starts + firsts, -1)
    ok, upos, uowner = _uniform(data, tag, first_at, ends, counts)
    rest = ~ok & (first_at >= 0)
    if not rest.any():
        return upos, uowner
    pos, owner = _general_chain(data, tag, ends, first_at[rest], int(counts[rest].max(initial=0)))
    order = np.argsort(np.concatenate([upos, pos]), kind="stable")
    return np.concatenate([upos, pos])[order], np.concatenate([uowner, owner])[order]


def _general_chain(data: np.ndarray, tag: int, ends: np.ndarray, first_at: np.ndarray, longest: int):
    """Entry positions reachable from the entries at first_at by following lengths (pointer doubling)."""
    pos = np.flatnonzero(data == tag)
    pos = pos[pos + 1 < len(data)]
    length = data[pos + 1].astype(np.int64)
    owner = np.searchsorted(ends, pos, side="right")
    nxt = pos + 2 + length
    keep = (length < 0x80) & (nxt <= ends[owner])  # one-byte length, entry inside its message
    pos, owner, nxt = pos[keep], owner[keep], nxt[keep]
    c = len(pos)
    j = np.searchsorted(pos, nxt)
    linked = (j < c) & (nxt < ends[owner])
    linked[linked] &= pos[j[linked]] == nxt[linked]
    jump = np.append(np.where(linked, j, c), c)  # c: end of the chain
    reached = np.zeros(c + 1, dtype=bool)
    k = np.searchsorted(pos, first_at)
    hit = k < c
    hit[hit] = pos[k[hit]] == first_at[hit]  # a first entry is a candidate (not one past its message)
    reached[k[hit]] = True
    span = 1
    while span < longest:  # pointer doubling: chains of up to 2·span entries after each round
        reached[jump[reached]] = True
        jump = jump[jump]
        span *= 2
    reached[jump[reached]] = True
    reached = reached[:c]
    return pos[reached], owner[reached]


def _layout(payload: bytes, scalars: dict[int, int]) -> list[tuple[int, int, int]] | None:
    """[(offset of the tag byte, tag byte, field number)] of a payload holding only `scalars` fields
    (one-byte tags, fixed sizes), or None when it holds anything else."""
    tags = {(number << 3) | wire: number for number, wire in scalars.items()}
    out, pos = [], 0
    while pos < len(payload):
        number = tags.get(payload[pos])
        if number is None:
            return None
        out.append((pos, payload[pos], number))
        pos += _SIZE[scalars[number]]
    return out if pos == len(payload) else None


def _parse_payloads(data: np.ndarray, pos: np.ndarray, scalars: dict[int, int]):
    """Layout groups [(entry indices, payload rows (g, L), {field: offset})] of the entries at pos and
    which entries parsed (E,) bool.

    The first entry not yet matched gives a layout (parsed in Python); every entry with the same length
    and the same tag bytes at its tag offsets shares it, since every field has a fixed size (a field
    listed twice keeps its last value, as in protobuf). Bool values must be one byte 0 or 1."""
    clean = np.zeros(len(pos), dtype=bool)
    length = data[pos + 1].astype(np.int64)
    pending = np.ones(len(pos), dtype=bool)  # entries not yet matched to a layout (nor given up)
    groups = []
    for _ in range(64):  # distinct layouts; past that the rest goes to the protobuf API
        if not pending.any():
            break
        head = int(np.argmax(pending))
        first, size = pos[head] + 2, int(length[head])
        layout = _layout(data[first : first + size].tobytes(), scalars)
        pending[head] = False  # matched below, or not decodable here (its message goes to the API)
        if layout is None:
            continue
        cand = np.concatenate([[head], np.flatnonzero(pending & (length == size))])
        rows = sliding_window_view(data, size)[pos[cand] + 2] if size else np.zeros((len(cand), 0), np.uint8)
        same = np.ones(len(cand), dtype=bool)
        for offset, byte, number in layout:
            same &= rows[:, offset] == byte
            if scalars[number] == WIRE_VARINT:
                same &= rows[:, offset + 1] <= 1
        matched, rows = (cand, rows) if same.all() else (cand[same], rows[same])
        groups.append((matched, rows, {number: offset + 1 for offset, _, number in layout}))
        clean[matched] = True
        pending[matched] = False
    return groups, clean


def decode_entries(
    messages: Sequence[bytes], field: int, counts: Sequence[int], scalars: dict[int, int]
) -> Entries:
    """Entries of repeated `field` in serialised messages (counts[i] entries in message i) whose payloads
    hold only the scalar fields `scalars` {field number: wire type} (see module doc)."""
    m = len(messages)
    sizes = np.array([len(b) for b in messages], dtype=np.int64)
    ends = np.cumsum(sizes)
    data = np.frombuffer(b"".join(messages), dtype=np.uint8)
    counts_arr = np.asarray(counts, dtype=np.int64).reshape(m)
    firsts = np.array([field_offset(b, field) if c else None for b, c in zip(messages, counts)], dtype=float)
    firsts = np.nan_to_num(firsts, nan=-1).astype(np.int64)
    pos, owner = _chain(data, (field << 3) | WIRE_LEN, ends - sizes, ends, firsts, counts_arr)
    groups, clean = _parse_payloads(data, pos, scalars)
    good = np.bincount(owner[clean], minlength=m)
    decoded = (good == counts_arr) & (np.bincount(owner, minlength=m) == counts_arr)
    keep = decoded[owner]
    new = np.cumsum(keep) - 1
    if not keep.all():
        groups = [(new[i[keep[i]]], rows[keep[i]], off) for i, rows, off in groups]
        owner = owner[keep]
    step = np.arange(len(owner)) - np.searchsorted(owner, np.arange(m))[owner]
    return Entries(owner, step, groups, decoded)


# --- MapPoint polylines (x, y, z doubles: fields 1–3) ----------------------------------------------

_POINT = {1: WIRE_FIXED64, 2: WIRE_FIXED64, 3: WIRE_FIXED64}


def _points_api(polyline) -> np.ndarray:
    """(n, 2) x, y of a repeated MapPoint through the protobuf API."""
    if len(polyline) == 0:
        return np.zeros((0, 2))
    return np.array([(p.x, p.y) for p in polyline], dtype=np.float64)


def _serialised(messages: Sequence, wire: Sequence[bytes | memoryview | None] | None) -> list:
    """Each message's bytes: `wire`'s where given (the bytes it was parsed from), else serialised."""
    if wire is None:
        return [msg.SerializeToString() for msg in messages]
    return [b if b is not None else msg.SerializeToString() for msg, b in zip(messages, wire, strict=True)]


def polylines_xy(
    messages: Sequence, field: int, name: str, wire: Sequence[bytes | memoryview | None] | None = None
) -> list[np.ndarray]:
    """(n_i, 2) float64 x, y of the repeated MapPoint field `name` (number `field`) of each message;
    `wire`: the bytes each message was parsed from where known (None entries are serialised)."""
    if not messages:
        return []
    lines = [getattr(msg, name) for msg in messages]
    counts = [len(line) for line in lines]
    e = decode_entries(_serialised(messages, wire), field, counts, _POINT)
    xy = np.column_stack([e.values(1, "<f8"), e.values(2, "<f8")])
    ends = np.cumsum(np.bincount(e.owner, minlength=len(messages))).tolist()
    return [
        xy[a:b] if ok else _points_api(line)
        for a, b, ok, line in zip([0, *ends[:-1]], ends, e.decoded.tolist(), lines)
    ]


# --- ObjectState tracks ---------------------------------------------------------------------------

# ObjectState: center_x/y/z doubles (fields 2–4), length, width, height, heading, velocity_x/y floats
# (5–10), valid bool (11). Columns in AgentCol order [x, y, heading, vx, vy, length, width, height].
_STATE = {
    2: WIRE_FIXED64,
    3: WIRE_FIXED64,
    4: WIRE_FIXED64,
    **dict.fromkeys(range(5, 11), WIRE_FIXED32),
    11: WIRE_VARINT,
}
_COLUMNS = ((2, "<f8"), (3, "<f8"), (8, "<f4"), (9, "<f4"), (10, "<f4"), (5, "<f4"), (6, "<f4"), (7, "<f4"))


def track_states(
    tracks: Sequence, num_steps: int, api_fill, wire: Sequence[bytes | memoryview] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """states (N, num_steps, 8) float64 (zeros where invalid) and valid (N, num_steps) of repeated Tracks;
    `wire`: the bytes each track was parsed from, if known (else they are serialised).

    Tracks whose states do not decode here are filled by `api_fill(i, track, states, valid)`."""
    n = len(tracks)
    states = np.zeros((n, num_steps, 8))
    valid = np.zeros((n, num_steps), dtype=bool)
    if n == 0:
        return states, valid
    counts = [len(tr.states) for tr in tracks]
    e = decode_entries(_serialised(tracks, wire), 3, counts, _STATE)
    for index, rows, offsets in e.groups:  # per byte layout; invalid states stay zero unread
        if 11 not in offsets:
            continue
        ok = rows[:, offsets[11]] == 1
        rows, index = rows[ok], index[ok]
        owner, step = e.owner[index], e.step[index]
        valid[owner, step] = True
        block = np.zeros((len(rows), len(_COLUMNS)))
        for col, (f, dtype) in enumerate(_COLUMNS):
            if f in offsets:
                block[:, col] = field_column(rows, offsets[f], dtype)
        states[owner, step] = block
    for i in np.flatnonzero(~e.decoded):
        api_fill(int(i), tracks[int(i)], states, valid)
    return states, valid
