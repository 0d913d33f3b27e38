"""A candidate index for the LoS query: per link, the few pieces that could block it.

A link from its lower end ``w`` (height ``z_w``) to ``q`` can only be blocked by piece ``p``
where the link is below the roof ``h_p``: at a horizontal distance ``s <= (h_p - z_w) kappa``
from ``w``, with ``kappa = |q - w|_xy / (z_q - z_w)`` (the cotangent of the elevation). And ``s``
is at least the distance from ``w`` to the piece's box. So for the links that start in one cell
of a uniform grid and head into one of ``S`` direction sectors, piece ``p`` is a candidate only
if its box meets the region swept from the cell into the sector (a separating-axis test of the
box against the cell plus a triangle covering the sector) and only when ``kappa >= kappa_req =
dist(cell, box) / (h_p - z_ref)``. Each (cell, sector) entry keeps its candidates sorted by
``kappa_req``: the first ``c`` of them are the box columns gathered for a link, and the
``kappa_req`` of candidate ``c`` (the first one left out) is the entry's threshold.

A link is answered from its entry when it starts inside the grid, ``z_w >= z_ref`` and its
``kappa`` is below that threshold (every piece left out provably misses it). The box test on
the ``c`` columns is the full query's slab arithmetic, so the answer is the same; the other
links (few) go to the full query. Boxes are inflated by a few millimetres, sectors by a
micro-radian and ``kappa`` by 1e-4 (relative) before the tests, so float rounding of a link's
cell, sector or ``kappa`` can only add candidates, never drop one.

``c`` adapts to the links seen (more columns while many links fall back, fewer when fewer
suffice); it changes the speed, never the answer. At H = 100 m over the paper city four
columns answer 99.9 % of links (of 49 pieces). The table is built once per city on first use
(numpy, a few ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from aeronet.city.index_tables import ColumnTables

#: Grid cells along the longer side of the (padded) city box, and direction sectors.
CELLS = 24
SECTORS = 32
#: The most candidate columns a link may gather (the table keeps this many per entry).
MAX_COLUMNS = 12
#: Links are answered from the index when their lower end is at least this high [m].
Z_REF_M = 0.0
#: Grow the column count when more than this share of a query falls back.
_GROW_ABOVE = 1.0 / 64.0
#: Try one column fewer when it would leave at most this share falling back.
_SHRINK_BELOW = 1.0 / 512.0


@dataclass
class LinkIndex(ColumnTables):
    """The candidate table of one piece set (see the module docstring).

    Attributes:
        origin: ``(ox, oy)`` lower-left corner of the grid [m]; ``cell_m``: cell side [m].
        nx, ny: grid size; ``sectors``: direction sectors.
        fields: ``(5, C, entries)`` candidate ``x_lo, x_hi, y_lo, y_hi, h`` per entry, sorted
            by ``kappa_req`` (padding: ``h = -inf``, which never blocks).
        piece: ``(C, entries)`` int64 index into the piece set (padding: 0).
        general: ``(C, entries)`` bool, the candidate is a non-rectangular piece.
        kappa_req: ``(C + 1, entries)``: row ``c`` is the threshold when ``c`` columns are
            gathered (inf where the entry has no more candidates).
        any_general: whether ``general`` has a True anywhere.
        columns: the column count the next query gathers (adapts).
    """

    origin: tuple[float, float]
    cell_m: float
    nx: int
    ny: int
    sectors: int
    fields: torch.Tensor
    piece: torch.Tensor
    general: torch.Tensor
    kappa_req: torch.Tensor
    any_general: bool
    columns: int = 4
    _tables: dict = field(default_factory=dict, repr=False)
    _calls: int = 0

    @classmethod
    def build(
        cls,
        x_lo: np.ndarray,
        x_hi: np.ndarray,
        y_lo: np.ndarray,
        y_hi: np.ndarray,
        h: np.ndarray,
        num_rect: int,
        device: torch.device,
        dtype: torch.dtype,
        cells: int = CELLS,
        sectors: int = SECTORS,
        max_columns: int = MAX_COLUMNS,
    ) -> LinkIndex:
        """The table for pieces with boxes ``x_lo .. h (P,)`` (float64), rectangles first."""
        num_p = x_lo.shape[0]
        lo = np.array([x_lo.min(), y_lo.min()])
        hi = np.array([x_hi.max(), y_hi.max()])
        span = float((hi - lo).max())
        pad = 0.1 * span + 1.0  # users a little outside the buildings' box still use the index
        lo, hi = lo - pad, hi + pad
        cell = float((hi - lo).max()) / cells
        nx = max(1, math.ceil((hi[0] - lo[0]) / cell))
        ny = max(1, math.ceil((hi[1] - lo[1]) / cell))
        eps = 5e-3 + 1e-6 * span  # metres: far above the float rounding of any link test
        bx0, bx1, by0, by1 = x_lo - eps, x_hi + eps, y_lo - eps, y_hi + eps
        iy, ix = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
        cx0 = (lo[0] + ix.reshape(-1) * cell)[:, None]  # (cells, 1), cell-major rows
        cy0 = (lo[1] + iy.reshape(-1) * cell)[:, None]
        cx1, cy1 = cx0 + cell, cy0 + cell
        # Box minus cell (Minkowski): every displacement from a point of the cell into the box.
        ex0, ex1, ey0, ey1 = bx0 - cx1, bx1 - cx0, by0 - cy1, by1 - cy0  # (cells, P)
        gap_x = np.maximum(0.0, np.maximum(ex0, -ex1))
        gap_y = np.maximum(0.0, np.maximum(ey0, -ey1))
        dist = np.hypot(gap_x, gap_y)  # (cells, P) lower bound of s
        reach = float(np.hypot(hi[0] - lo[0], hi[1] - lo[1])) + 2 * eps  # any box from any cell
        half = math.pi / sectors + 1e-6
        far = reach / math.cos(half)
        # Sector k covers angles [-pi + k 2pi/S, -pi + (k+1) 2pi/S) (atan2's range, shifted).
        theta = -math.pi + (np.arange(sectors) + 0.5) * (2 * math.pi / sectors)
        e0 = np.stack([np.cos(theta - half), np.sin(theta - half)], -1)
        e1 = np.stack([np.cos(theta + half), np.sin(theta + half)], -1)
        tri = np.stack([np.zeros((sectors, 2)), far * e0, far * e1], 1)  # (S, 3, 2)
        meets = _triangle_meets_box(tri, ex0, ex1, ey0, ey1)  # (cells, S, P)
        depth = np.maximum(h - Z_REF_M, 0.0) + eps
        kappa = np.where(meets, (dist / depth)[:, None, :], np.inf).reshape(-1, num_p)
        order = np.argsort(kappa, axis=1, kind="stable")
        ksorted = np.take_along_axis(kappa, order, 1)
        c = min(max_columns, num_p)
        take = order[:, :c]
        valid = np.isfinite(ksorted[:, :c])
        thresholds = np.full((c + 1, kappa.shape[0]), np.inf)
        thresholds[: min(c + 1, num_p)] = ksorted[:, : c + 1].T
        fields = np.stack([x_lo[take], x_hi[take], y_lo[take], y_hi[take], h[take]])  # (5,ent,c)
        fields[4][~valid] = -np.inf
        fields[:4][:, ~valid] = 0.0

        def t(a: np.ndarray, dt: torch.dtype = dtype) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=dt, device=device)

        general = ((take >= num_rect) & valid).T
        return cls(
            origin=(float(lo[0]), float(lo[1])),
            cell_m=cell,
            nx=nx,
            ny=ny,
            sectors=sectors,
            fields=t(fields.transpose(0, 2, 1)),
            piece=t(np.where(valid, take, 0).T, torch.int64),
            general=t(general, torch.bool),
            kappa_req=t(thresholds),
            any_general=bool(general.any()),
            columns=min(4, c),
        )

    def cells(self, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Grid cells of lower ends ``w (3, N)``: ``cell (N,)`` (float, clamped into the grid)
        and ``base (N,)`` bool, the end is inside the grid and at least ``Z_REF_M`` high.

        A function of the end alone: links that share one (a user's links to every candidate
        of a look-ahead) may compute it once per end (:meth:`lookup`'s ``cells``)."""
        gx = torch.floor((w[0] - self.origin[0]) * (1.0 / self.cell_m))
        gy = torch.floor((w[1] - self.origin[1]) * (1.0 / self.cell_m))
        base = (gx >= 0) & (gx < self.nx) & (gy >= 0) & (gy < self.ny) & (w[2] >= Z_REF_M)
        cell = gy.clamp_(0, self.ny - 1).mul_(self.nx).add_(gx.clamp_(0, self.nx - 1))
        return cell, base

    def lookup(
        self,
        w: torch.Tensor,
        d: torch.Tensor,
        cells: tuple[torch.Tensor, torch.Tensor] | None = None,
        want_one: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor, int, torch.Tensor | None]:
        """Entries of the links from ``w (3, N)`` along ``d = q - w (3, N)`` (component-major):
        ``entry (N,)`` int64, ``ok (N,)`` bool (the entry answers the link exactly; else the
        full query does), the column count ``c`` to gather, and ``one (N,)`` bool, the links
        that the first column alone answers exactly (None when ``c`` is 1 or not
        ``want_one``). ``cells``: the links' :meth:`cells`, if the caller has them (this call
        writes into ``cell``). Adapts :attr:`columns`."""
        cell, base = self.cells(w) if cells is None else cells
        sec = torch.floor(torch.atan2(d[1], d[0]).add_(math.pi).mul_(self.sectors / (2 * math.pi)))
        entry = cell.mul_(self.sectors).add_(sec.clamp_(0, self.sectors - 1))
        entry = torch.where(base, entry, 0.0).long()  # NaN positions: any row, then fall back
        # kappa = |d_xy| / dz >= 0 (inf for a horizontal link, nan for a zero-length one:
        # both fall back), inflated for rounding.
        kappa = torch.hypot(d[0], d[1]).div_(d[2]).mul_(1.0 + 1e-4).add_(1e-6)
        n = max(1, entry.shape[0])
        c = self.columns
        while True:
            ok = base & (kappa < self.kappa_req[c].index_select(0, entry))  # nan: False
            short = int((~ok).sum())
            if short <= n * _GROW_ABOVE or c == self.max_columns:
                break
            c = min(self.max_columns, c + 2)
        self._calls += 1
        if c > 1 and short <= n * _SHRINK_BELOW and self._calls % 8 == 0:
            fewer = base & (kappa < self.kappa_req[c - 1].index_select(0, entry))
            if int((~fewer).sum()) <= n * _SHRINK_BELOW:
                c_next = c - 1  # next time (this query keeps c)
            else:
                c_next = c
        else:
            c_next = c
        self.columns = c_next
        one = (
            None
            if c == 1 or not want_one
            else base & (kappa < self.kappa_req[1].index_select(0, entry))
        )
        return entry, ok, c, one


def _triangle_meets_box(
    v: np.ndarray, ex0: np.ndarray, ex1: np.ndarray, ey0: np.ndarray, ey1: np.ndarray
) -> np.ndarray:
    """Separating-axis test: triangles ``v (S, 3, 2)`` against boxes ``(C, P)`` -> ``(C, S, P)``.

    Axes: x, y (the boxes') and the three edge normals of each triangle.
    """
    vx, vy = v[..., 0], v[..., 1]  # (S, 3)
    b = (ex0[:, None], ex1[:, None], ey0[:, None], ey1[:, None])  # (C, 1, P)
    out = (vx.max(1)[None, :, None] >= b[0]) & (vx.min(1)[None, :, None] <= b[1])
    out &= (vy.max(1)[None, :, None] >= b[2]) & (vy.min(1)[None, :, None] <= b[3])
    cx, cy = 0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3])
    hx, hy = 0.5 * (b[1] - b[0]), 0.5 * (b[3] - b[2])
    for j in range(3):
        e = v[:, (j + 1) % 3] - v[:, j]  # (S, 2)
        n = np.stack([-e[:, 1], e[:, 0]], -1)  # (S, 2)
        proj = vx * n[:, None, 0] + vy * n[:, None, 1]  # (S, 3)
        pmin, pmax = proj.min(1)[None, :, None], proj.max(1)[None, :, None]
        nx, ny = n[None, :, None, 0], n[None, :, None, 1]
        centre = cx * nx + cy * ny
        radius = hx * np.abs(nx) + hy * np.abs(ny)
        out &= (centre + radius >= pmin) & (centre - radius <= pmax)
    return out
