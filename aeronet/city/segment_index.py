"""A candidate index for short segments (movers' steps): the pieces nearest to each grid cell.

A segment from ``a`` of length ``L`` stays within ``L`` of ``a``, so it can only meet pieces
whose box is within ``L`` of ``a``'s grid cell. Each cell keeps its pieces sorted by that
box-to-cell distance: the first ``c`` are the box columns gathered for a segment, and the
distance of candidate ``c`` (the first one left out) is the cell's threshold. A segment is
answered from its cell when it starts inside the grid and ``L`` is below the threshold; the box
test on the ``c`` columns is the full query's slab arithmetic, so the answer is the same. Others
(few: long steps near many buildings) go to the full query. Boxes are inflated by a few
millimetres and ``L`` by 1e-4 (relative), so rounding can only add candidates.

``c`` adapts to the segments seen, as in :mod:`aeronet.city.los_index` (speed only, never the
answer). With 2 m cells, a walker in the paper city's 20 m streets needs one or two columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from aeronet.city.index_tables import ColumnTables

#: Grid cell side [m] (at most CELLS_MAX cells along the longer side).
CELL_M = 2.0
CELLS_MAX = 256
#: The most candidate columns a segment may gather.
MAX_COLUMNS = 6
_GROW_ABOVE = 1.0 / 64.0
_SHRINK_BELOW = 1.0 / 512.0


@dataclass
class SegmentIndex(ColumnTables):
    """Nearest pieces per grid cell (see the module docstring); the interface of
    :class:`aeronet.city.los_index.LinkIndex` (``lookup``, ``table``, ``general``, ``piece``).

    Attributes:
        origin, cell_m, nx, ny: the grid.
        fields: ``(4, C, cells)`` candidate ``x_lo, x_hi, y_lo, y_hi`` per cell, nearest
            first (padding: an empty box far away, never met).
        piece, general: ``(C, cells)`` piece index and non-rectangular flag.
        dist_next: ``(C + 1, cells)``: row ``c`` is the threshold when ``c`` columns are used.
    """

    origin: tuple[float, float]
    cell_m: float
    nx: int
    ny: int
    fields: torch.Tensor
    piece: torch.Tensor
    general: torch.Tensor
    dist_next: torch.Tensor
    any_general: bool
    columns: int = 2
    _tables: dict = field(default_factory=dict, repr=False)
    _calls: int = 0

    @classmethod
    def build(
        cls,
        x_lo: np.ndarray,
        x_hi: np.ndarray,
        y_lo: np.ndarray,
        y_hi: np.ndarray,
        num_rect: int,
        device: torch.device,
        dtype: torch.dtype,
        max_columns: int = MAX_COLUMNS,
    ) -> SegmentIndex:
        """The table for pieces with boxes ``x_lo .. y_hi (P,)`` (float64), rectangles first."""
        num_p = x_lo.shape[0]
        lo = np.array([x_lo.min(), y_lo.min()])
        hi = np.array([x_hi.max(), y_hi.max()])
        span = float((hi - lo).max())
        pad = 0.1 * span + 4 * CELL_M  # movers in the streets around the buildings
        lo, hi = lo - pad, hi + pad
        cell = max(CELL_M, float((hi - lo).max()) / CELLS_MAX)
        nx = max(1, math.ceil((hi[0] - lo[0]) / cell))
        ny = max(1, math.ceil((hi[1] - lo[1]) / cell))
        eps = 5e-3 + 1e-6 * span
        iy, ix = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
        cx0 = (lo[0] + ix.reshape(-1) * cell)[:, None]
        cy0 = (lo[1] + iy.reshape(-1) * cell)[:, None]
        gap_x = np.maximum(0.0, np.maximum(x_lo - eps - (cx0 + cell), cx0 - (x_hi + eps)))
        gap_y = np.maximum(0.0, np.maximum(y_lo - eps - (cy0 + cell), cy0 - (y_hi + eps)))
        dist = np.hypot(gap_x, gap_y)  # (cells, P)
        order = np.argsort(dist, axis=1, kind="stable")
        dsorted = np.take_along_axis(dist, order, 1)
        c = min(max_columns, num_p)
        take = order[:, :c]
        thresholds = np.full((c + 1, dist.shape[0]), np.inf)
        thresholds[: min(c + 1, num_p)] = dsorted[:, : c + 1].T
        fields = np.stack([x_lo[take], x_hi[take], y_lo[take], y_hi[take]])  # (4, cells, c)

        def t(a: np.ndarray, dt: torch.dtype = dtype) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=dt, device=device)

        general = (take >= num_rect).T
        return cls(
            origin=(float(lo[0]), float(lo[1])),
            cell_m=cell,
            nx=nx,
            ny=ny,
            fields=t(fields.transpose(0, 2, 1)),
            piece=t(take.T, torch.int64),
            general=t(general, torch.bool),
            dist_next=t(thresholds),
            any_general=bool(general.any()),
            columns=min(2, c),
        )

    def lookup(
        self, a: torch.Tensor, d: torch.Tensor, want_one: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor, int, torch.Tensor | None]:
        """Cells of the segments from ``a (2, N)`` along ``d (2, N)`` (component-major):
        ``cell (N,)`` int64, ``ok (N,)`` bool (answered exactly from the cell), ``c``, and
        ``one (N,)`` bool, the segments that the first column alone answers exactly (None
        when ``c`` is 1 or not ``want_one``)."""
        gx = torch.floor((a[0] - self.origin[0]) * (1.0 / self.cell_m))
        gy = torch.floor((a[1] - self.origin[1]) * (1.0 / self.cell_m))
        base = (gx >= 0) & (gx < self.nx) & (gy >= 0) & (gy < self.ny)
        cell = gy.clamp_(0, self.ny - 1).mul_(self.nx).add_(gx.clamp_(0, self.nx - 1))
        cell = torch.where(base, cell, 0.0).long()
        length = torch.hypot(d[0], d[1]).mul_(1.0 + 1e-4).add_(1e-6)
        n = max(1, cell.shape[0])
        c = self.columns
        while True:
            ok = base & (length < self.dist_next[c].index_select(0, cell))
            short = int((~ok).sum())
            if short <= n * _GROW_ABOVE or c == self.max_columns:
                break
            c = min(self.max_columns, c + 1)
        self._calls += 1
        c_next = c
        if c > 1 and short <= n * _SHRINK_BELOW and self._calls % 8 == 0:
            fewer = base & (length < self.dist_next[c - 1].index_select(0, cell))
            if int((~fewer).sum()) <= n * _SHRINK_BELOW:
                c_next = c - 1
        self.columns = c_next
        one = (
            None
            if c == 1 or not want_one
            else base & (length < self.dist_next[1].index_select(0, cell))
        )
        return cell, ok, c, one
