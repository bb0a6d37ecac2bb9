"""Exact pruned nearest-row search for the fused planner path.

`reference.nearest_index` compares every point with every ref-line row; in the planner's test mode
that search is about half of an iteration. `BlockedSearch` gives the same index with far fewer
distances: the rows are split into blocks of `block` consecutive rows, each with a centre row and a
radius (max distance of its rows from the centre, per ref line, computed once per solve). For a
point at distance d_c from a centre, every row of that block is at least d_c − radius away, and the
nearest centre row is an actual row. Exact squared distances (the same formula and operand order as
`nearest_index`) are then computed only for a window of `candidates` consecutive blocks around the
nearest centre; when some block outside the window could still hold a row as near as the nearest
centre (plus a margin for rounding), that point is searched in a 5× wider window, and densely (only
the x, y columns of its ref line) if that is still not enough. Candidate rows are visited in
ascending row order, so ties resolve to the first row, as `argmin` does in the dense search. The
safety term's `prepare` uses the same search for the neighbours' Frenet coordinates.
"""

from __future__ import annotations

import torch

from dipp_til.planning.reference import nearest_index
from dipp_til.types import RefCol

MARGIN = 1e-2  # m, slack on the pruning bound against rounding
# Up to about this many points in all (batch × points per ref line) the dense search is the faster of the
# two; both give the same rows, so callers pick by `dense_is_faster`. `benchmarks/bench_nearest.py` (1 CPU
# thread, 1200-row ref lines, search objects built once): 56 vs 107 µs for 29 points at B = 1, 136 vs
# 140 µs for 87 at B = 3, 177 vs 157 µs for 116 at B = 4.
DENSE_POINTS = 100


def dense_is_faster(points: int) -> bool:
    """Whether `reference.nearest_index` beats the pruned search for this many points in all."""
    return points <= DENSE_POINTS


def _sq_dist(points: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """points (..., S, 2), row coordinates x, y (..., S|1, M) → squared distances (..., S, M)."""
    px, py = points[..., None].unbind(-2)  # (..., S, 1) each: two operations where indexing takes four
    dx = px - x
    dy = py - y
    return dx.mul_(dx).add_(dy.mul_(dy))


class DenseSearch:
    """`reference.nearest_index` of one batch of ref lines (B, R, 5) from their contiguous x, y columns:
    the same distances (formula and operand order), so the same rows, but the strided columns of the
    (B, R, 5) line make the dense search's subtractions about 3× slower (the eager planner's dense case,
    `dense_is_faster`, at every iteration of a solve). `index(points (B, S, 2))` → (B, S) long."""

    def __init__(self, ref_line: torch.Tensor):
        with torch.no_grad():
            self.ref = ref_line.detach()
            # (B, 1, R): broadcast against the points (B, S, 1)
            self.x = self.ref[..., None, :, RefCol.X].contiguous()
            self.y = self.ref[..., None, :, RefCol.Y].contiguous()

    def index(self, points: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            points = points.detach()
            if points.ndim != 3 or points.shape[0] != self.ref.shape[0] or self.ref.ndim != 3:
                return nearest_index(points, self.ref)
            return _sq_dist(points, self.x, self.y).argmin(dim=-1)


class BlockedSearch:
    """Nearest rows of one batch of ref lines (B, R, 5); `index(points (B, S, 2))` → (B, S) long."""

    def __init__(self, ref_line: torch.Tensor, block: int = 10, candidates: int = 6):
        with torch.no_grad():
            self.ref = ref_line.detach()
            batch, rows = self.ref.shape[0], self.ref.shape[-2]
            self.usable = rows % block == 0 and rows // block > candidates
            if not self.usable:
                return
            self.block, self.candidates = block, candidates
            self.x = self.ref[..., RefCol.X].contiguous()  # (B, R)
            self.y = self.ref[..., RefCol.Y].contiguous()
            bx, by = self.x.view(batch, -1, block), self.y.view(batch, -1, block)
            self.cx, self.cy = bx[..., block // 2], by[..., block // 2]  # (B, nb)
            spread = (bx - self.cx[..., None]).square() + (by - self.cy[..., None]).square()
            self.radius = spread.amax(dim=-1).sqrt()  # (B, nb)
            self.rows, self.blocks = rows, rows // block
            self.wide = min(self.blocks, 5 * candidates)  # second window, for points far from the line
            self.fallbacks = 0  # points searched densely since construction

    def index(self, points: torch.Tensor) -> torch.Tensor:
        if _EAGER_INDEX is not None and torch.compiler.is_compiling():
            return _EAGER_INDEX(self, points)  # traced: run eagerly, between two graphs
        return self._index(points)

    def _index(self, points: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            points = points.detach()
            if not self.usable or points.shape[0] != self.ref.shape[0]:
                return nearest_index(points, self.ref)
            batch, count = points.shape[:2]
            centre_d = _sq_dist(points, self.cx[:, None], self.cy[:, None]).sqrt_()  # (B, S, nb)
            lower = (centre_d - self.radius[:, None]).view(-1, self.blocks)  # (N, nb) row-distance bounds
            # bound: distance to the nearest centre row (an actual row: ≥ the true minimum).
            bound, nearest = centre_d.view(-1, self.blocks).min(dim=-1)
            flat = points.reshape(-1, 2)
            owner = torch.arange(batch, device=points.device).repeat_interleave(count)
            best, safe = self._window(flat, owner, lower, bound, nearest, self.candidates)
            todo = (~safe).nonzero()[:, 0]
            if todo.numel():  # a wider window for the rest (points far from the line)
                wide, safe = self._window(
                    flat[todo], owner[todo], lower[todo], bound[todo], nearest[todo], self.wide
                )
                best[todo] = wide
                todo = todo[~safe]
            if todo.numel():
                best[todo] = self._dense(flat[todo], owner[todo])
                self.fallbacks += int(todo.numel())
            return best.view(batch, count)

    def _window(self, points, owner, lower, bound, nearest, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact search of points (n, 2) of ref lines `owner` (n,) in `width` consecutive blocks around
        the nearest centre → (row (n,), safe (n,): no block outside the window can hold a nearer or
        equally near row, i.e. every block whose bound is not above the nearest centre's distance plus
        the margin (NaN bounds included) lies inside the window)."""
        first = (nearest - (width - 1) // 2).clamp_(0, self.blocks - width)
        near = ~(lower > (bound + MARGIN)[:, None])  # (n, nb)
        picks = torch.arange(len(first), device=first.device)
        safe = near.sum(dim=-1) == near.unfold(-1, width, 1)[picks, first].sum(dim=-1)
        # the window's rows: `width` blocks from `first`, ascending (ties resolve to the first row)
        size = width * self.block
        x = self.x.unfold(-1, size, self.block)[owner, first]  # (n, width · block)
        y = self.y.unfold(-1, size, self.block)[owner, first]
        dx = points[:, 0:1] - x
        dy = points[:, 1:2] - y
        return first * self.block + dx.mul_(dx).add_(dy.mul_(dy)).argmin(dim=-1), safe

    def _dense(self, points: torch.Tensor, owner: torch.Tensor) -> torch.Tensor:
        """Dense search of points (n, 2) on the ref lines `owner` (n,): only their x, y columns are copied."""
        dx = points[:, 0:1] - self.x[owner]
        dy = points[:, 1:2] - self.y[owner]
        return dx.mul_(dx).add_(dy.mul_(dy)).argmin(dim=-1)


# `BlockedSearch._index` as `torch.compiler.disable` makes it, once `search_eagerly_when_traced()` ran: where
# `torch.compile` traces a search (the fused planner's compiled kernels), it then runs eagerly between two
# graphs instead of being split at its data-dependent sizes into many small ones.
_EAGER_INDEX = None


def search_eagerly_when_traced() -> None:
    """Let traced calls of `BlockedSearch.index` run eagerly (this imports the compiler: call it only where
    compiling)."""
    global _EAGER_INDEX
    if _EAGER_INDEX is None:
        _EAGER_INDEX = torch.compiler.disable(BlockedSearch._index)
