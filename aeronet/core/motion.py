"""The motion rule shared by every mover: users, group reference points (RPs) and UAVs.

One slot of a mover with desired displacement ``s`` from ``x`` (SPEC section 2, paper II-A):

1. **velocity update** ``u = x + s``;
2. **reflection** at the area boundary, per axis (mirror at ``0`` and at ``x_max``). The
   unfolded coordinate is first clamped to ``[-L, 2L]``, so a step longer than the area is
   shortened to at most one reflection per axis instead of folding many times;
3. **rejection**: the move is rejected if its *actual path* meets a blocking footprint: the
   reflected polyline ``x -> wall -> (other wall) -> end`` is checked leg by leg (not the
   straight chord ``x -> end``, which could cut a corner the mover never visits), end point
   included (closed footprints: touching a wall counts as blocked). A building blocks iff its
   height is ``>= min_height_m`` (ground movers: every building; a UAV at altitude H passes
   ``min_height_m = H``, so only buildings at least H tall block it);
4. **retries**: a rejected mover tries ``retries`` new directions, retry ``r`` with step length
   ``|s| * shrink**r``, from the original position; the first retry that succeeds wins; if
   none does, the mover stays put (``blocked`` is then True).

Retry directions come from one uniform ``u`` per mover and slot (stream ``stream``, index 0,
or the caller's ``retry_uniform``) through the additive golden-ratio sequence
``theta_r = 2 pi frac(u + (r - 1) phi)``: each ``theta_r`` is uniform on ``[0, 2 pi)`` and
consecutive retries are ~222 degrees apart (a well-spread search, better than i.i.d. draws at
escaping a wall), at the cost of one draw per slot instead of one per retry (a draw of
``E*M = 25k`` uniforms costs ~0.35 ms on this CPU, the retries would cost more than the whole
move). Everything is a function of the mover's own environment key and index, so results do not
depend on the other environments.

Speed: a conservative clearance raster (a lower bound on the distance to the nearest blocking
building, per cell, computed once per city and ``min_height_m``) skips the exact test for
movers whose whole path stays farther from every building than its length; the rest are tested
exactly by :meth:`CityGeometry.segment_blocked` on compacted index sets. When few movers are
near a building, their first try and all retries go into one exact query (fewer calls); else
retries are tested for the rejected movers only. Both give the same result (the first free
try in order), and skipping is exact, so results are identical to testing everything. On the
CPU, for float32 movers in a city of rectangles, the same rule runs as one C loop per phase
(:mod:`aeronet.native.motion`), with the same answers; this module's torch code runs
elsewhere.
"""

from __future__ import annotations

import hashlib
import math
import weakref
from dataclasses import dataclass, field

import torch

from aeronet.city.geometry import CityGeometry
from aeronet.core.rng import BatchedRNG
from aeronet.native import motion as native_motion

#: Conjugate golden ratio: step of the retry-direction sequence.
_PHI = 0.6180339887498949
#: Raster cells along the longer side of the area.
_RASTER_CELLS = 256
#: Rows of raster centres evaluated at once while building it (memory bound).
_RASTER_CHUNK = 4096


@dataclass
class Obstacles:
    """The buildings of one city that block at one ``min_height_m``, with a clearance raster.

    Attributes:
        city: the city; exact queries go to :meth:`CityGeometry.segment_blocked`.
        min_height_m: buildings at least this tall block.
        clearance_m: ``(ny * nx,)`` per cell, a lower bound of the distance [m] from any point
            of the cell to the nearest blocking footprint (<= 0 in or next to a building).
        cell_m: raster cell side [m]; ``nx``, ``ny``: raster size.
        margin_m: slack [m] for float rounding in the skip test.
        index_max: ``(2,)`` int64 ``(nx - 1, ny - 1)``.
        native: the C rule's view of these obstacles (:mod:`aeronet.native.motion`).
    """

    city: CityGeometry
    min_height_m: float
    clearance_m: torch.Tensor
    cell_m: float
    nx: int
    ny: int
    margin_m: float
    index_max: torch.Tensor
    native: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def inv_cell(self) -> float:
        return 1.0 / self.cell_m

    @classmethod
    def build(
        cls,
        city: CityGeometry,
        min_height_m: float,
        area_m: tuple[float, float],
        dtype: torch.dtype,
    ) -> Obstacles | None:
        """Precompute (once) the raster of the buildings as tall as ``min_height_m``; None if
        there are none (nothing blocks)."""
        keep = city.height_m >= min_height_m
        if city.num_pieces == 0 or not bool(keep.any()):
            return None
        n64, c64 = city.normal[keep].double(), city.offset_m[keep].double()
        cell = max(area_m) / _RASTER_CELLS
        nx, ny = max(1, math.ceil(area_m[0] / cell)), max(1, math.ceil(area_m[1] / cell))
        margin = 1e-3 + 1e-6 * max(area_m)
        index_max = torch.tensor([nx - 1, ny - 1], dtype=torch.int64, device=city.device)
        clearance = _clearance_raster(n64, c64, cell, nx, ny, dtype)
        return cls(city, float(min_height_m), clearance, cell, nx, ny, margin, index_max)

    def clearance_at(self, xy_m: torch.Tensor) -> torch.Tensor:
        """``xy_m (N, 2)`` inside the area -> ``(N,)`` clearance lower bound [m]."""
        cell = (xy_m * self.inv_cell).long()
        if self.nx == self.ny:  # a scalar bound is ~3x faster than the (2,) tensor
            cell.clamp_(0, self.nx - 1)
        else:
            cell = torch.minimum(cell.clamp_(min=0), self.index_max)
        return self.clearance_m.index_select(0, cell[:, 1] * self.nx + cell[:, 0])

    def hits(self, a_m: torch.Tensor, b_m: torch.Tensor) -> torch.Tensor:
        """Exact: segment ``a -> b`` ``(N, 2)`` meets a blocking footprint -> ``(N,)`` bool."""
        if a_m.shape[0] == 0:
            return torch.zeros(0, dtype=torch.bool, device=a_m.device)
        return self.city.segment_blocked(a_m[None], b_m[None], self.min_height_m)[0]


#: Clearance rasters by content (the blocking pieces' edges, the grid, dtype, device): each
#: simulator builds its own city object, but a sweep's cells share one city, and the raster
#: was ~40 ms of a cell's start. Nothing writes to a raster, so sharing one is safe.
_RASTERS: dict[tuple, torch.Tensor] = {}


def _clearance_raster(
    n64: torch.Tensor, c64: torch.Tensor, cell: float, nx: int, ny: int, dtype: torch.dtype
) -> torch.Tensor:
    """``(ny * nx,)`` clearance lower bounds [m] of the convex pieces with float64 edge normals
    ``n64 (P, V, 2)`` and offsets ``c64 (P, V)``, on ``nx x ny`` cells of ``cell`` [m]
    (:meth:`Obstacles.build`); computed once per content."""
    edges = torch.cat((n64.reshape(-1), c64.reshape(-1))).cpu().numpy()
    digest = hashlib.sha256(edges.tobytes()).hexdigest()
    key = (digest, tuple(n64.shape), cell, nx, ny, dtype, str(n64.device))
    hit = _RASTERS.get(key)
    if hit is not None:
        return hit
    # max_j (n_j . p - c_j) over a convex piece's edges is <= the Euclidean distance from an
    # outside point p to the piece (each edge line is a supporting line), and <= 0 inside:
    # a lower bound. Over a cell of centre q, n_j . p >= n_j . q - |n_j|_1 cell / 2, so
    # subtracting that per edge makes it hold for every point of the cell (for the
    # axis-aligned edges of rectangles that is half a cell, not half a diagonal).
    # (Padded edges have n = 0, c = 0: f = 0, which only lowers the bound inside.)
    slack = n64.abs().sum(-1) * (0.5 * cell)  # (P, V)
    iy, ix = torch.meshgrid(
        torch.arange(ny, dtype=torch.float64, device=n64.device),
        torch.arange(nx, dtype=torch.float64, device=n64.device),
        indexing="ij",
    )
    centres = torch.stack(((ix + 0.5) * cell, (iy + 0.5) * cell), -1).reshape(-1, 2)
    parts = []
    for s in range(0, centres.shape[0], _RASTER_CHUNK):
        p = centres[s : s + _RASTER_CHUNK]
        f = p[:, None, None, 0] * n64[..., 0] + p[:, None, None, 1] * n64[..., 1]
        parts.append((f - c64 - slack).amax(-1).amin(-1))
    clearance = torch.cat(parts).to(dtype)
    if len(_RASTERS) >= 32:
        _RASTERS.clear()
    _RASTERS[key] = clearance
    return clearance


_CACHE: dict[tuple, tuple[weakref.ref, Obstacles | None]] = {}


def obstacles(
    city: CityGeometry | None, min_height_m: float, area_m: tuple[float, float], dtype: torch.dtype
) -> Obstacles | None:
    """The cached :class:`Obstacles` of ``city`` (None: nothing blocks)."""
    if city is None or city.num_pieces == 0:
        return None
    key = (id(city), float(min_height_m), tuple(map(float, area_m)), dtype, str(city.device))
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is city:
        return hit[1]
    for k in [k for k, (ref, _) in _CACHE.items() if ref() is None]:
        del _CACHE[k]  # cities that are gone (their id may be reused)
    obs = Obstacles.build(city, float(min_height_m), area_m, dtype)
    _CACHE[key] = (weakref.ref(city), obs)
    return obs


def points_blocked(
    xy_m: torch.Tensor,
    area_m: tuple[float, float],
    city: CityGeometry | None,
    min_height_m: float = -math.inf,
) -> torch.Tensor:
    """``xy_m (E, M, 2)`` -> ``(E, M)`` bool: the point is in (or on) a blocking footprint."""
    obs = obstacles(city, min_height_m, area_m, xy_m.dtype)
    flat = xy_m.reshape(-1, 2)
    out = torch.zeros(flat.shape[0], dtype=torch.bool, device=xy_m.device)
    if obs is not None:
        idx = (~(obs.clearance_at(flat) > obs.margin_m)).nonzero().squeeze(1)
        if idx.numel() and min_height_m == -math.inf:
            out[idx] = obs.city.contains(flat[idx][None])[0]
        elif idx.numel():
            out[idx] = obs.hits(flat[idx], flat[idx])
    return out.reshape(xy_m.shape[:-1])


class _Box:
    """The area ``[0, x_max] x [0, y_max]`` as the motion rule's elementwise steps use it.

    A square area (every bundled scenario) takes scalar bounds: on the CPU an ``(N, 2)`` op
    against a broadcast ``(2,)`` bound tensor is ~10x slower than against a scalar, and the
    bits are the same (a Python float operand is rounded to the tensor's dtype first, and
    ``2 L`` rounds like ``2 * round(L)``). Other areas use the ``(2,)`` tensor.
    """

    def __init__(self, area_m: tuple[float, float], dtype: torch.dtype, device: torch.device):
        self.t = torch.tensor(area_m, dtype=dtype, device=device)
        self.side = float(area_m[0]) if float(area_m[0]) == float(area_m[1]) else None

    def unfold(self, x: torch.Tensor) -> torch.Tensor:
        """``x (N, 2)`` clamped to ``[-L, 2L]`` per axis (at most one reflection), in place."""
        if self.side is not None:
            return x.clamp_(-self.side, 2.0 * self.side)
        return torch.clamp(x, -self.t, 2 * self.t, out=x)

    def fold(self, u: torch.Tensor) -> torch.Tensor:
        """Mirror ``u (N, 2)`` in ``[-L, 2L]`` into ``[0, L]`` (one reflection per axis).

        Exact in IEEE arithmetic: ``|u|`` and ``2L - u`` for ``u`` in ``(L, 2L]`` (Sterbenz)
        stay in ``[0, L]`` without a final clamp.
        """
        u = u.abs()
        if self.side is not None:
            return torch.where(u > self.side, 2.0 * self.side - u, u)
        return torch.where(u > self.t, 2 * self.t - u, u)

    def outside(self, u: torch.Tensor) -> torch.Tensor:
        """``u (N, 2)`` -> ``(N, 2)`` bool: the coordinate lies outside ``[0, L]``."""
        return (u < 0) | (u > (self.t if self.side is None else self.side))


_BOXES: dict[tuple, _Box] = {}


def _box(area_m: tuple[float, float], dtype: torch.dtype, device: torch.device) -> _Box:
    """The cached :class:`_Box` of an area (one small tensor per area, dtype and device)."""
    key = (float(area_m[0]), float(area_m[1]), dtype, str(device))
    if key not in _BOXES:
        if len(_BOXES) > 64:
            _BOXES.clear()
        _BOXES[key] = _Box(area_m, dtype, device)
    return _BOXES[key]


def _blocked_paths(
    obs: Obstacles, a: torch.Tensor, u: torch.Tensor, end: torch.Tensor, box: _Box
) -> torch.Tensor:
    """Exact test of the paths ``a -> end`` (unfolded end ``u``), all ``(N, 2)`` -> ``(N,)``."""
    refl = box.outside(u).any(-1).nonzero().squeeze(1)
    if refl.numel() == 0:
        return obs.hits(a, end)
    # Reflected movers: the path is a -> b -> c -> end with b, c the wall hits (t1 <= t2, t = 1
    # for an axis without reflection); the fold is affine between them, so each leg is straight.
    ar, ur, area = a[refl], u[refl], box.t
    dr = ur - ar
    denom = torch.where(dr == 0, torch.ones_like(dr), dr)
    wall = torch.where(ur < 0, torch.zeros_like(ur), area.expand_as(ur))
    t = torch.where(box.outside(ur), (wall - ar) / denom, torch.ones_like(dr))
    b = box.fold(ar + t.amin(-1, keepdim=True) * dr)
    c = box.fold(ar + t.amax(-1, keepdim=True) * dr)
    first_end = end.index_copy(0, refl, b)
    hit = obs.hits(torch.cat((a, b, c)), torch.cat((first_end, c, end[refl])))
    n, r = a.shape[0], refl.numel()
    later_legs = torch.zeros_like(hit[:n]).index_put_((refl,), hit[n : n + r] | hit[n + r :])
    return hit[:n] | later_legs


def reflect(xy_m: torch.Tensor, step_m: torch.Tensor, area_m: tuple[float, float]) -> torch.Tensor:
    """Velocity update and boundary reflection only (no buildings), as :func:`move` does it.

    ``xy_m, step_m (..., 2)`` [m] -> ``(..., 2)`` inside the area; bitwise equal to the result
    of :func:`move` for a mover that no building stops.
    """
    box = _box(area_m, xy_m.dtype, xy_m.device)
    return box.fold(box.unfold(xy_m + step_m))


#: Below this many candidate paths, a move's first try and all its retries are tested in one
#: exact query (fewer, larger calls); above it, retries are tested for the rejected only.
_SPECULATE = 2048


def move(
    xy_m: torch.Tensor,
    step_m: torch.Tensor,
    area_m: tuple[float, float],
    city: CityGeometry | None,
    rng: BatchedRNG,
    stream: str,
    min_height_m: float = -math.inf,
    retries: int = 8,
    shrink: float = 0.5,
    active: torch.Tensor | None = None,
    retry_uniform: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Move every mover one slot (see the module docstring for the rule).

    Args:
        xy_m: ``(E, M, 2)`` positions [m], inside the area (and outside blocking buildings).
        step_m: ``(E, M, 2)`` desired displacements [m].
        area_m: ``(x_max, y_max)`` [m].
        city: the buildings (None: no buildings).
        rng: the batched RNG; ``stream`` is drawn once (index 0) when some mover is near a
            building (its retry directions).
        stream: RNG stream name of the retry directions, unique to this caller.
        min_height_m: only buildings with ``height >= min_height_m`` block (UAVs pass H).
        retries: number of retries of a rejected move (0: a rejected mover stays put).
        shrink: step-length factor per retry (retry r tries ``|step| * shrink**r``).
        active: ``(E, M)`` bool, movers that move (None: all); the others stay put.
        retry_uniform: ``(E, M)`` uniforms in (0, 1) for the retry directions, drawn by the
            caller with its own draws (saves a draw); None: drawn from ``stream``.

    Returns:
        ``new_xy_m (E, M, 2)``, inside the area; ``blocked (E, M)`` bool, True where every try
        failed and the mover stayed put (False for inactive movers).
    """
    num_envs, num_movers, _ = xy_m.shape
    box = _box(area_m, xy_m.dtype, xy_m.device)
    a, s = xy_m.reshape(-1, 2), step_m.reshape(-1, 2)
    if active is not None:
        s = torch.where(active.reshape(-1, 1), s, torch.zeros_like(s))
    obs = obstacles(city, min_height_m, area_m, xy_m.dtype)

    def retry_steps(idx: torch.Tensor) -> torch.Tensor:
        """``(n, R, 2)`` retry displacements of movers ``idx`` (flat indices)."""
        if retry_uniform is None:
            draw = rng.uniform(stream, (num_movers,), xy_m.dtype).reshape(-1)[idx]
        else:
            draw = retry_uniform.reshape(-1)[idx]
        r = torch.arange(retries, dtype=xy_m.dtype, device=xy_m.device)
        theta = (2.0 * math.pi) * torch.frac(draw[:, None] + r * _PHI)
        sp = s[idx]
        length = torch.hypot(sp[:, 0], sp[:, 1])[:, None] * (shrink ** (r + 1))
        return torch.stack((length * torch.cos(theta), length * torch.sin(theta)), -1)

    if obs is not None:  # the same rule in C, where it runs (rectangle cities, float32, CPU)

        def retry_draws() -> torch.Tensor:  # (E, M): retry_steps' draws, not yet indexed
            if retry_uniform is not None:
                return retry_uniform
            return rng.uniform(stream, (num_movers,), xy_m.dtype)

        done = native_motion.move(
            obs, area_m, a, s, active, retries, retry_steps, retry_draws, shrink
        )
        if done is not None:
            return done[0].view(num_envs, num_movers, 2), done[1].view(num_envs, num_movers)
    u = box.unfold(a + s)  # the unfolded end: at most one reflection
    new = box.fold(u)
    blocked = torch.zeros(a.shape[0], dtype=torch.bool, device=a.device)
    if obs is None:
        return new.view(num_envs, num_movers, 2), blocked.view(num_envs, num_movers)
    d = u - a
    # The reflected path has the unfolded length and starts at a: it stays within `length`.
    near = obs.clearance_at(a) <= torch.hypot(d[:, 0], d[:, 1]) + obs.margin_m
    if active is not None:
        near &= active.reshape(-1)
    near = near.nonzero().squeeze(1)
    if near.numel() == 0:
        return new.view(num_envs, num_movers, 2), blocked.view(num_envs, num_movers)

    def first_free(
        idx: torch.Tensor, steps: torch.Tensor, cull: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Movers ``idx`` try ``steps (n, T, 2)`` in order: the first free end, and found.
        With ``cull``, tries that the clearance raster proves free skip the exact test."""
        n, tries = steps.shape[:2]
        start = a[idx][:, None, :].expand(-1, tries, -1).reshape(-1, 2)
        uu = box.unfold(start + steps.reshape(-1, 2))
        end = box.fold(uu)
        if cull:  # shorter retries often stay clear of the building that stopped the mover
            dd = uu - start
            reach = torch.hypot(dd[:, 0], dd[:, 1]).view(n, tries) + obs.margin_m
            test = (obs.clearance_at(a[idx])[:, None] <= reach).view(-1).nonzero().squeeze(1)
            fail = torch.zeros(n * tries, dtype=torch.bool, device=a.device)
            fail = fail.index_copy(
                0, test, _blocked_paths(obs, start[test], uu[test], end[test], box)
            ).view(n, tries)
        else:
            fail = _blocked_paths(obs, start, uu, end, box).view(n, tries)
        ok = ~fail
        pick = end.view(n, tries, 2)[torch.arange(n, device=a.device), ok.to(torch.uint8).argmax(1)]
        found = ok.any(1)
        return torch.where(found[:, None], pick, a[idx]), found

    if retries > 0 and near.numel() * (retries + 1) <= _SPECULATE:
        steps = torch.cat((s[near][:, None, :], retry_steps(near)), 1)
        pos, found = first_free(near, steps, cull=True)
    else:
        pos, found = first_free(near, s[near][:, None, :], cull=False)
        pend = (~found).nonzero().squeeze(1)
        if retries > 0 and pend.numel():
            again, found_again = first_free(near[pend], retry_steps(near[pend]), cull=True)
            pos = pos.index_copy(0, pend, again)
            found = found.index_copy(0, pend, found_again)
    new = new.index_copy(0, near, pos)
    blocked = blocked.index_copy(0, near, ~found)
    return new.view(num_envs, num_movers, 2), blocked.view(num_envs, num_movers)
