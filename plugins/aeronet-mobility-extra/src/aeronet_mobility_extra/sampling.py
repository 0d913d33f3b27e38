"""Batched draws of free spots: uniform points outside every building, optionally reachable.

Shared by both models (initial positions) and by the random waypoint model (destinations).
Points are checked with :func:`aeronet.core.motion.points_blocked` (every building blocks a
ground user) and paths with :meth:`CityGeometry.segment_blocked`; both only on the rows that
need a draw, so a slot in which nobody picks a destination costs only the RNG draws.
"""

from __future__ import annotations

import math

import torch

from aeronet.city.geometry import CityGeometry
from aeronet.core.motion import points_blocked

#: Cells along the longer side of the fallback raster of free cell centres.
_GRID_CELLS = 64


def free_grid(
    area_m: tuple[float, float], city: CityGeometry | None, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """``(N, 2)`` free cell centres of a ``64``-cell raster: the last-resort spots.

    Raises:
        ValueError: every cell centre lies in a building.
    """
    cell = max(area_m) / _GRID_CELLS
    nx, ny = max(1, math.ceil(area_m[0] / cell)), max(1, math.ceil(area_m[1] / cell))
    xs = (torch.arange(nx, dtype=torch.float64) + 0.5) * (area_m[0] / nx)
    ys = (torch.arange(ny, dtype=torch.float64) + 0.5) * (area_m[1] / ny)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    pts = torch.stack((gx, gy), -1).reshape(1, -1, 2).to(device, dtype)
    free = pts[0][~points_blocked(pts, area_m, city)[0]]
    if free.shape[0] == 0:
        raise ValueError(
            f"no free spot in a {nx} x {ny} raster: the buildings cover the area {area_m} m"
        )
    return free


def pick_free(
    candidates: torch.Tensor,
    fallback_u: torch.Tensor,
    need: torch.Tensor,
    grid: torch.Tensor,
    area_m: tuple[float, float],
    city: CityGeometry | None,
    origin: torch.Tensor | None = None,
) -> torch.Tensor:
    """The first acceptable candidate of every entity in ``need``.

    Args:
        candidates: ``(E, M, C, 2)`` uniform candidates inside the area [m].
        fallback_u: ``(E, M)`` uniform in (0, 1): picks a ``grid`` spot if no candidate is free.
        need: ``(E, M)`` bool, entities that draw (the others get ``origin`` or candidate 0).
        grid: ``(N, 2)`` free spots (:func:`free_grid`).
        area_m: ``(x_max, y_max)`` [m].
        city: the buildings (None: none).
        origin: ``(E, M, 2)`` current positions, or None. With an origin a candidate whose
            straight path from the origin is free of buildings is preferred to one that is only
            a free spot (then the mover's obstacle rule takes over on the way).

    Returns:
        ``(E, M, 2)``: the chosen spots where ``need``, ``origin`` (or candidate 0) elsewhere.
    """
    out = (origin if origin is not None else candidates[:, :, 0]).clone()
    idx = need.nonzero(as_tuple=True)
    n = idx[0].numel()
    if n == 0:
        return out
    cand = candidates[idx]  # (n, C, 2)
    c = cand.shape[1]
    free = ~points_blocked(cand, area_m, city)  # (n, C)
    score = free.to(torch.uint8)
    if origin is not None and city is not None and city.num_pieces:
        start = origin[idx][:, None, :].expand(-1, c, -1)
        clear = ~city.segment_blocked(start, cand)  # (n, C); chunked over n by the city
        score = score + 2 * (free & clear).to(torch.uint8)
    first = score.argmax(-1)  # the first candidate of the best class
    pick = cand[torch.arange(n, device=cand.device), first]
    slot = (fallback_u[idx] * grid.shape[0]).long().clamp_(0, grid.shape[0] - 1)
    pick = torch.where(free.any(-1, keepdim=True), pick, grid[slot])
    out[idx] = pick
    return out
