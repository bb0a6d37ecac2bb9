"""Exact pruned nearest-row search for the fused planner path.

`reference.nearest_index` compares every point with every ref-line row; in the planner's test mode
that search is about half of an iteration. `BlockedSearch` gives the same index with far fewer
distances: the rows are split into blocks of `block` consecutive rows, each with a centre row and a
radius (max distance of its rows from the centre, per ref line, computed once per solve). For a
point at distance d_c from a centre, every row of that block is at least d_c − radius away, and the
nearest centre row is an actual row. Exact squared distances (the same formula and operand order as
`nearest_index`) are then computed only for the `candidates` blocks with the smallest lower bounds;
when some block outside them could still hold a row as near as the nearest centre (plus a margin
for rounding), that point is searched densely. Candidate rows are visited in ascending row order,
so ties resolve to the first row, as `argmin` does in the dense search.
"""

from __future__ import annotations

import torch

from dipp_til.planning.reference import nearest_index
from dipp_til.types import RefCol

MARGIN = 1e-2  # m, slack on the pruning bound against rounding


def _sq_dist(points: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """points (..., S, 2), row coordinates x, y (..., S|1, M) → squared distances (..., S, M)."""
    dx = points[..., :, None, 0] - x
    dy = points[..., :, None, 1] - y
    return dx.mul_(dx).add_(dy.mul_(dy))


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
            self.offsets = torch.arange(block, device=self.ref.device)
            self.fallbacks = 0  # points searched densely since construction

    def index(self, points: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            points = points.detach()
            if not self.usable or points.shape[0] != self.ref.shape[0]:
                return nearest_index(points, self.ref)
            centre_d = _sq_dist(points, self.cx[:, None], self.cy[:, None]).sqrt_()  # (B, S, nb)
            lower = centre_d - self.radius[:, None]
            bound = centre_d.amin(dim=-1)  # distance to the nearest centre row: ≥ the true minimum
            low, blocks = lower.topk(self.candidates + 1, dim=-1, largest=False)  # ascending bounds
            safe = low[..., -1] > bound + MARGIN  # no other block can hold a nearer (or equal) row
            blocks = blocks[..., :-1].sort(dim=-1).values  # ascending rows: first-row tie-break
            rows = (blocks[..., None] * self.block + self.offsets).flatten(-2)  # (B, S, C·block)
            flat = rows.flatten(1)
            gx = self.x.gather(1, flat).view_as(rows)
            gy = self.y.gather(1, flat).view_as(rows)
            dx = points[..., 0:1] - gx
            dy = points[..., 1:2] - gy
            best = rows.gather(-1, dx.mul_(dx).add_(dy.mul_(dy)).argmin(dim=-1, keepdim=True))[..., 0]
            if not bool(safe.all()):
                b, s = (~safe).nonzero(as_tuple=True)
                best[b, s] = self._dense(points[b, s], b)
                self.fallbacks += int(b.numel())
            return best

    def _dense(self, points: torch.Tensor, batch: torch.Tensor) -> torch.Tensor:
        """Dense search of points (n, 2) on the ref lines `batch` (n,): only their x, y columns are copied."""
        dx = points[:, 0:1] - self.x[batch]
        dy = points[:, 1:2] - self.y[batch]
        return dx.mul_(dx).add_(dy.mul_(dy)).argmin(dim=-1)
