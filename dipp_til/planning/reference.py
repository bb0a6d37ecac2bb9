"""Reference-line helpers: info-column decoding, nearest points, Frenet projection.

`ref_line`: (..., R, 5) [x, y, yaw, curvature, info] at 0.1 m spacing (types.RefCol). The `info`
column multiplexes three things (upstream DIPP data_process.py): 0 = red-light stop point, 1 = inside a
crosswalk, otherwise the lane speed limit in m/s. Everything here is pure tensor code (vmap-safe:
no data-dependent Python control flow, no `.item()`).

Deviation from upstream (README deviations): upstream assumes the ego sits at row 200 of the cropped line,
which is false when the crop starts at row 0; here arc length is measured from the ego's own
nearest row (`ego_index`).
"""

from __future__ import annotations

import torch

from dipp_til.types import REF_LINE_SPACING, RefCol

RED_LIGHT = 0.0


def speed_limit(ref_line: torch.Tensor) -> torch.Tensor:
    """v_lim = max of the info column: (..., R, 5) → (...) m/s."""
    return ref_line[..., RefCol.INFO].amax(dim=-1)


def pairwise_sq_dist(points: torch.Tensor, ref_line: torch.Tensor) -> torch.Tensor:
    """Squared distances (..., T, R) between points (..., T, 2) and ref-line rows (..., R, 5)."""
    dx = points[..., :, None, 0] - ref_line[..., None, :, RefCol.X]
    dy = points[..., :, None, 1] - ref_line[..., None, :, RefCol.Y]
    return dx * dx + dy * dy  # per coordinate: no (..., T, R, 2) intermediate


_SEARCH_BLOCK = 1 << 20  # elements of one (..., t, R) distance block in `nearest_index`


def nearest_index(points: torch.Tensor, ref_line: torch.Tensor) -> torch.Tensor:
    """Index (..., T) of the nearest ref-line row for each point (..., T, 2).

    The same squared distances as `pairwise_sq_dist` (an index carries no gradient), computed in place
    and in blocks of points so the (..., t, R) temporaries stay small: large temporaries cost far more
    than their arithmetic on a CPU."""
    with torch.no_grad():
        lead = max(points.shape[:-2].numel(), ref_line.shape[:-2].numel())  # the broadcast size
        per_point = ref_line.shape[-2] * max(1, lead)
        step = max(1, _SEARCH_BLOCK // per_point)
        ref_x, ref_y = ref_line[..., None, :, RefCol.X], ref_line[..., None, :, RefCol.Y]
        blocks = []
        for start in range(0, points.shape[-2], step):
            chunk = points[..., start : start + step, :]
            dx = chunk[..., :, None, 0] - ref_x
            dy = chunk[..., :, None, 1] - ref_y
            dist = dx.mul_(dx).add_(dy.mul_(dy))
            blocks.append(dist.argmin(dim=-1))
        return blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=-1)


def nearest_distance(points: torch.Tensor, ref_line: torch.Tensor) -> torch.Tensor:
    """Euclidean distance (..., T) from each point to the nearest ref-line row (differentiable)."""
    d2 = pairwise_sq_dist(points, ref_line).amin(dim=-1)
    return torch.sqrt(d2 + 1e-12)


def gather_rows(ref_line: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Rows (..., T, 5) of ref_line (..., R, 5) at index (..., T)."""
    idx = index[..., None].expand(*index.shape, ref_line.shape[-1])
    return torch.gather(ref_line, -2, idx)


def ego_index(ref_line: torch.Tensor) -> torch.Tensor:
    """Row (...) of the ref line nearest to the ego at the origin of the ego frame."""
    origin = torch.zeros_like(ref_line[..., :1, :2])
    return nearest_index(origin, ref_line)[..., 0]


def red_light_stop(ref_line: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Arc length from the ego to the first red-light stop row ahead of it.

    Returns (distance (...) m, has_stop (...) bool). distance is 0 where has_stop is False.
    """
    rows = ref_line.shape[-2]
    idx = torch.arange(rows, device=ref_line.device)
    start = ego_index(ref_line)[..., None]
    is_red = (ref_line[..., RefCol.INFO] == RED_LIGHT) & (idx >= start)
    first = torch.where(is_red, idx, torch.full_like(idx, rows)).amin(dim=-1)
    has_stop = first < rows
    dist = torch.where(
        has_stop,
        (first - start[..., 0]).to(ref_line.dtype) * REF_LINE_SPACING,
        torch.zeros_like(first, dtype=ref_line.dtype),
    )
    return dist, has_stop


def lateral_table(ref_line: torch.Tensor) -> torch.Tensor:
    """(..., R, 4) [x, y, −sin yaw, cos yaw] of ref-line rows (..., R, 5): what `lateral_offset` reads."""
    yaw = ref_line[..., RefCol.YAW]
    return torch.cat([ref_line[..., : RefCol.Y + 1], torch.stack([-torch.sin(yaw), torch.cos(yaw)], -1)], -1)


def lateral_offset(
    points: torch.Tensor, ref_line: torch.Tensor, index: torch.Tensor, table: torch.Tensor | None = None
) -> torch.Tensor:
    """Signed lateral offset l (..., T) of points (..., T, 2) from their ref-line rows `index` (..., T):
    left of the row's heading positive, m (the l of `frenet`): sign(dy·cos yaw − dx·sin yaw)·|(dx, dy)|.

    table: `lateral_table(ref_line)` where already made (once per solve; the same values)."""
    rows = lateral_table(gather_rows(ref_line, index)) if table is None else gather_rows(table, index)
    diff = (points if points.shape[-1] == 2 else points[..., :2]) - rows[..., :2]  # (dx, dy)
    side = torch.sign(
        (diff * rows[..., 2:]).sum(dim=-1)
    )  # dx·(−sin) + dy·cos: one rounding, as dy·cos − dx·sin
    return side * torch.sqrt((diff * diff).sum(dim=-1) + 1e-12)


def frenet(
    points: torch.Tensor,
    ref_line: torch.Tensor,
    ego_row: torch.Tensor | None = None,
    index: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project points (..., T, 2) onto the ref line: (s, l), each (..., T).

    s = 0.1·(k − ego_index) along the line (m); l = signed lateral offset (left positive, m).
    ego_row: `ego_index(ref_line)` (...) if already known (saves a search); index: the points'
    `nearest_index` (..., T) if already known. With one ego row, s orders points as their rows k do
    (s strictly increasing in k), so comparisons of s are comparisons of k.
    """
    k = nearest_index(points, ref_line) if index is None else index
    l = lateral_offset(points, ref_line, k)
    ego_row = ego_index(ref_line) if ego_row is None else ego_row
    s = (k - ego_row[..., None]).to(points.dtype) * REF_LINE_SPACING
    return s, l
