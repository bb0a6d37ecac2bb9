"""Per-agent lane sequences: (6, 100, 17) LaneCol rows (upstream DIPP data_process.py, lane candidate search).

1. current lanes: vehicles/cyclists take every lane with a point within r and ≤ θ heading difference
   (start = first such point); pedestrians every lane whose polyline is within r_ped (start 0);
   thresholds grow (+3.5 m / +10°, or +5 m) until something is found (at most `lane_search_max_tries`);
2. DFS over exit lanes until more than `dfs_min_points` points are accumulated (work bounded per agent,
   `SearchBudget`: far above real maps, so hostile lane graphs cannot hang or exhaust memory; searches
   from the same lane and distance are remembered per map, `cached_search`);
3. non-pedestrians add the left/right neighbour lanes covering the current index (start = closest
   point) and their DFS sequences;
4. overlapping sequences are removed; the first 6 are kept, concatenated (≤ 300 points) and resampled
   to 100 points with the linspace-index rule.
All orderings are the map's own (lanes in map order, exit lanes as listed, discovery order).
Deviation (README "Deviations"): headings are compared modulo 2π. Upstream folds |a − b| once, which
for a logged heading outside [−π, π] (WOMD has them) accepts lane points of any direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames.geometry import heading_difference, point_segment_distance, resample_indices
from dipp_til.data.frames.map_data import MapData
from dipp_til.types import LANE_FEATURES, LaneCol, ObjectType

BOX_MARGIN = 1e-9  # m, slack on the segment bounding-box distance bound (floating-point safety)
MAX_DFS_DEPTH = 64  # guards against zero-length lane cycles (upstream would recurse forever)
# Work bounds of one agent's search (all its start lanes together). Lane graphs with cycles of short
# lanes, or lanes listing an exit twice, have exponentially many paths; upstream explores them all.
# Real WOMD maps stay far below these (the two samples: ≤ 191 lane visits, ≤ 58 sequences per agent),
# so the result there is upstream's; past them the search stops expanding (first paths kept, in order).
MAX_SEARCH_NODES = 4096  # lane visits
MAX_SEARCH_SEQUENCES = 512  # sequences returned before overlap removal (which is quadratic in them)
# What one map remembers of its searches (`cached_search`): real maps stay far below (the two samples:
# 103 and 31 searches of at most 68 lanes each, 1047 in all), hostile ones cannot hold more than a few MB.
MEMO_MAX_SEARCHES = 2048
MEMO_MAX_LANES = 1024  # lanes over all paths of one remembered search


@dataclass
class SearchBudget:
    """Work left for one agent's lane-sequence search (mutated by `depth_first_search`)."""

    nodes: int = MAX_SEARCH_NODES
    sequences: int = MAX_SEARCH_SEQUENCES

    @property
    def exhausted(self) -> bool:
        return self.nodes <= 0 or self.sequences <= 0


def run_starts(values: np.ndarray) -> np.ndarray:
    """Indices where a run of equal values starts in a non-empty 1-D array (the first of each value when
    sorted)."""
    return np.flatnonzero(np.concatenate([[True], values[1:] != values[:-1]]))


def find_current_lanes(pose: np.ndarray, agent_type: int, m: MapData, cfg: DataConfig) -> dict[int, int]:
    """Current lanes of an agent at pose (3,) [x, y, heading] → {lane id: start index} in map order."""
    if len(m.all_points) == 0:
        return {}
    if agent_type == ObjectType.PEDESTRIAN:
        return _pedestrian_lanes(pose, m, cfg)
    r, tries = cfg.lane_search_radius, cfg.lane_search_max_tries
    # most searches end at the first tries: fetch the points within reach of tries 1, 2, 3–4, 5–8, …
    first = 1
    while first <= tries:
        last = min(max(2 * first - 2, first), tries)
        reach, dist = m.points_near(pose, r * last)
        ddir = heading_difference(pose[2], m.point_columns[2][reach])
        for k in range(first, last + 1):
            hits = reach[(dist <= r * k) & (ddir <= np.radians(cfg.lane_search_heading * k))]
            if hits.size:  # ascending, so lane-major: each lane's first hit starts it
                lane = m.point_lane[hits]
                at = run_starts(lane)
                return dict(zip(m.lane_ids[lane[at]].tolist(), m.point_index[hits[at]].tolist()))
        first = last + 1
    return {}


def _pedestrian_lanes(pose: np.ndarray, m: MapData, cfg: DataConfig) -> dict[int, int]:
    """Lanes (≥ 2 points) whose polyline distance to the pedestrian is below a growing threshold."""
    if m.segments.size == 0:
        return {}
    for k in range(1, cfg.lane_search_max_tries + 1):
        radius = cfg.pedestrian_search_radius * k
        cand = _segments_near(pose, m, radius)  # only these segments can be closer than `radius`
        if cand.size == 0:
            continue
        seg = m.segments[cand]
        d = point_segment_distance(pose[:2], m.all_points[seg, :2], m.all_points[seg + 1, :2])
        lane = m.point_lane[seg]  # ascending: segments are lane-major
        first = run_starts(lane)
        near = lane[first][np.minimum.reduceat(d, first) < radius]  # each lane's nearest segment
        if near.size:
            return {int(m.lane_ids[i]): 0 for i in near}
    return {}


def _segments_near(pose: np.ndarray, m: MapData, radius: float) -> np.ndarray:
    """Indices into `m.segments` (ascending) of the segments whose bounding box is nearer than radius.

    A segment nearer than radius has an end point within radius + half its length: the k-d tree
    proposes those, the box bound decides as a full scan would.
    """
    ends, _ = m.points_near(pose, radius + m.max_segment_length / 2)
    starts = np.union1d(ends, ends - 1)  # a segment starts at one of its end points or one before
    pos = np.searchsorted(m.segments, starts)
    ok = pos < m.segments.size
    pos, starts = pos[ok], starts[ok]
    cand = pos[m.segments[pos] == starts]  # ascending, like a full scan
    box = m.segment_boxes[cand]
    gap_x = np.maximum(np.maximum(box[:, 0] - pose[0], pose[0] - box[:, 2]), 0.0)
    gap_y = np.maximum(np.maximum(box[:, 1] - pose[1], pose[1] - box[:, 3]), 0.0)
    bound = np.hypot(gap_x, gap_y) - BOX_MARGIN  # ≤ the distance to each segment
    return cand[bound < radius]


def find_neighbor_lanes(current: dict[int, int], pose: np.ndarray, m: MapData) -> dict[int, int]:
    """Left/right neighbour lanes covering each current lane's start index (last covering link wins)."""
    found: dict[int, int] = {}
    for lane_id, start in current.items():
        lane = m.lanes[lane_id]
        for links in (lane.left, lane.right):
            chosen = None
            for nb in links:
                if nb.self_start <= start <= nb.self_end and nb.feature_id not in current:
                    chosen = nb
            if chosen is not None:
                pts = m.lanes[chosen.feature_id].points
                if len(pts):
                    found[chosen.feature_id] = int(
                        np.argmin(np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1]))
                    )
    return found


def depth_first_search(
    lane_id: int, m: MapData, dist: int, threshold: int, depth: int = 0, budget: SearchBudget | None = None
) -> list[list[int]]:
    """Lane-id sequences from `lane_id` along exit lanes until more than `threshold` points accumulate.

    Exits in map order, depth first (upstream's order): a lane at `dist` points is expanded while
    dist ≤ threshold and depth < MAX_DFS_DEPTH, a lane with no expanded exit ends a sequence. `budget`
    bounds the work (see `SearchBudget`): once it is spent no further lane is expanded and the paths
    found so far are returned. Iterative (an explicit stack), in the recursive definition's order.
    """
    budget = SearchBudget() if budget is None else budget
    exits, sizes = m.lane_graph
    found: list[list[int]] = []
    path: list[int] = []
    stack: list[list] = []  # per lane on the path: [exits to try, next index, dist, depth, expanded]

    def enter(lane: int, at: int, level: int) -> None:
        budget.nodes -= 1
        path.append(lane)
        grow = at <= threshold and level < MAX_DFS_DEPTH
        stack.append([exits[lane] if grow else (), 0, at, level, False])

    enter(lane_id, dist, depth)
    while stack:
        top = stack[-1]
        children, k = top[0], top[1]
        if k < len(children) and budget.nodes > 0 and budget.sequences > 0:  # not budget.exhausted
            top[1], top[4] = k + 1, True
            child = children[k]
            enter(child, top[2] + sizes[child], top[3] + 1)
            continue
        if not top[4]:
            budget.sequences -= 1
            found.append(path.copy())
        stack.pop()
        path.pop()
    return found


@dataclass(frozen=True)
class _Search:
    """A finished `depth_first_search` that no budget check stopped: its paths and the work it took."""

    paths: tuple[tuple[int, ...], ...]
    nodes: int
    sequences: int


def cached_search(
    lane_id: int, m: MapData, dist: int, threshold: int, budget: SearchBudget
) -> list[list[int]]:
    """`depth_first_search(lane_id, m, dist, threshold, budget=budget)`, remembered per map (agents and
    frames of one scenario start many searches at the same lane and distance).

    A search is remembered (within `MEMO_MAX_SEARCHES` / `MEMO_MAX_LANES`) only when the budget was never
    spent during it (both counts still > 0 after it). Such a search of N nodes and S sequences makes every
    budget check with ≤ N − 1 nodes and ≤ S − 1 sequences used (each passing check enters a lane, and each
    entered lane ends at least one sequence), so from any budget of ≥ N nodes and ≥ S sequences it runs the
    same way: the remembered paths are returned and the budget charged N and S, as the search itself
    would. Otherwise it is searched."""
    key = (lane_id, dist, threshold)
    done = m.search_memo.get(key)
    if done is not None and budget.nodes >= done.nodes and budget.sequences >= done.sequences:
        budget.nodes -= done.nodes
        budget.sequences -= done.sequences
        return [list(path) for path in done.paths]
    nodes, sequences = budget.nodes, budget.sequences
    found = depth_first_search(lane_id, m, dist, threshold, budget=budget)
    unstopped = budget.nodes > 0 and budget.sequences > 0
    if unstopped and len(m.search_memo) < MEMO_MAX_SEARCHES and sum(map(len, found)) <= MEMO_MAX_LANES:
        used = (nodes - budget.nodes, sequences - budget.sequences)
        m.search_memo[key] = _Search(tuple(map(tuple, found)), *used)
    return found


def remove_overlapping(seqs: list[list[int]]) -> list[list[int]]:
    """Drop every j overlapping a not-yet-dropped i (i, j in list order); keeps order.

    j overlaps i when it has the same lanes after the first, or its lanes are a subset of i's; tails and
    lane sets are built once, and pairs whose j is already dropped are skipped (no change)."""
    n = len(seqs)
    tails = [tuple(s[1:]) for s in seqs]
    sets = [frozenset(s) for s in seqs]
    redundant = [False] * n
    for i in range(n):
        if redundant[i]:
            continue
        tail, lanes = tails[i], sets[i]
        for j in range(n):
            if j != i and not redundant[j] and (tails[j] == tail or sets[j] <= lanes):
                redundant[j] = True
    return [s for k, s in enumerate(seqs) if not redundant[k]]


def lane_sequences(
    pose: np.ndarray, agent_type: int, m: MapData, cfg: DataConfig
) -> tuple[list[list[int]], dict[int, int]]:
    """Candidate sequences (after overlap removal) and the start index of each start lane."""
    starts = find_current_lanes(pose, agent_type, m, cfg)
    budget = SearchBudget()

    def search(lanes: dict[int, int]) -> list[list[int]]:
        found: list[list[int]] = []
        for lane_id, start in lanes.items():
            if budget.exhausted:
                break
            dist = len(m.lanes[lane_id].points) - start
            found += cached_search(lane_id, m, dist, cfg.dfs_min_points, budget)
        return found

    seqs = search(starts)
    if agent_type != ObjectType.PEDESTRIAN:
        neighbors = find_neighbor_lanes(starts, pose, m)
        seqs += search(neighbors)
        starts.update(neighbors)
    return remove_overlapping(seqs), starts


def _sequence_pieces(seq: list[int], starts: dict[int, int], m: MapData, cfg: DataConfig) -> list[tuple]:
    """(lane id, first row, row count) of each lane of a sequence's concatenation (≤ max_lane_points rows:
    each lane from its start index, the first ones whole, the last one cut)."""
    pieces, total = [], 0
    for lane_id in seq:
        if total >= cfg.max_lane_points:
            break
        first = starts.get(lane_id, 0)
        take = max(min(len(m.lanes[lane_id].points) - first, cfg.max_lane_points - total), 0)
        pieces.append((lane_id, first, take))
        total += take
    return pieces


def _gather_rows(
    sequences: list[list[tuple]], m: MapData, signals: dict, cfg: DataConfig, resample: bool
) -> tuple[np.ndarray, list[int]]:
    """Feature rows with the signal columns at t of each sequence's pieces (`_sequence_pieces`), one
    gather for all: (rows (Σ n, 17), n per sequence), n = every row of the pieces or, resampled,
    num_map_points (the linspace-index rule)."""
    table = m.feature_table({lane_id for pieces in sequences for lane_id, _, _ in pieces})
    sizes = [sum(take for _, _, take in pieces) for pieces in sequences]
    if not any(sizes):
        return np.zeros((0, LANE_FEATURES)), [0] * len(sequences)
    # per piece: its sequence, its first position in the concatenation and its table row minus that
    seq_of, at, base, lane_of = [], [], [], []
    for k, pieces in enumerate(sequences):
        pos = 0
        for lane_id, first, take in pieces:
            if take:
                seq_of.append(k)
                at.append(pos)
                base.append(m.lane_rows[lane_id] + first - pos)
                lane_of.append(lane_id)
                pos += take
    positions = [
        resample_indices(n, cfg.num_map_points) if resample else np.arange(n) for n in sizes
    ]  # positions in each sequence's concatenation
    which = np.repeat(np.arange(len(sequences)), [len(p) for p in positions])
    flat = np.concatenate(positions)
    span = cfg.max_lane_points + 1  # > any position: keys order pieces by sequence, then position
    piece = np.searchsorted(np.array(seq_of) * span + np.array(at), which * span + flat, side="right") - 1
    rows = table[np.array(base)[piece] + flat]
    lit = [k for k, lane_id in enumerate(lane_of) if lane_id in signals]
    if lit:
        states = np.zeros((len(lane_of), 3))
        states[lit] = [signals[lane_of[k]] for k in lit]
        on = np.isin(piece, lit)
        state, sx, sy = states[piece[on]].T
        rows[on, LaneCol.TRAFFIC_LIGHT] = state
        rows[on, LaneCol.STOP_POINT] = np.hypot(rows[on, 0] - sx, rows[on, 1] - sy) < cfg.stop_point_radius
    return rows, [len(p) for p in positions]


def _sequence_rows(
    seq: list[int], starts: dict[int, int], m: MapData, signals: dict, cfg: DataConfig
) -> np.ndarray:
    """Concatenated feature rows (≤ max_lane_points, 17) of one lane sequence with signal columns at t."""
    return _gather_rows([_sequence_pieces(seq, starts, m, cfg)], m, signals, cfg, resample=False)[0]


def frame_lanes(
    poses: np.ndarray, agent_types: list[int], m: MapData, signals: dict, cfg: DataConfig, out: np.ndarray
) -> list[int]:
    """World-frame lane features of each agent (poses (A, 3)) into out (≥ A, num_lanes, num_map_points,
    17) (zeros where a slot has no sequence); returns the number of sequences per agent."""
    counts, sequences, slots = [], [], []
    for agent, (pose, agent_type) in enumerate(zip(poses, agent_types)):
        seqs, starts = lane_sequences(pose, agent_type, m, cfg)
        counts.append(min(len(seqs), cfg.num_lanes))
        for k, seq in enumerate(seqs[: cfg.num_lanes]):
            pieces = _sequence_pieces(seq, starts, m, cfg)
            if any(take for _, _, take in pieces):
                sequences.append(pieces)
                slots.append((agent, k))
    if sequences:
        rows, _ = _gather_rows(sequences, m, signals, cfg, resample=True)  # num_map_points rows each
        agent, k = np.array(slots).T
        out[agent, k] = rows.reshape(len(sequences), cfg.num_map_points, LANE_FEATURES)
    return counts


def agent_lanes(
    pose: np.ndarray, agent_type: int, m: MapData, signals: dict, cfg: DataConfig
) -> tuple[np.ndarray, int]:
    """(num_lanes, num_map_points, 17) world-frame lane features of one agent and the number of sequences."""
    out = np.zeros((1, cfg.num_lanes, cfg.num_map_points, LANE_FEATURES))
    count = frame_lanes(np.asarray(pose)[None], [agent_type], m, signals, cfg, out)[0]
    return out[0], count
