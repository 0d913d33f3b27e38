"""The city as tensors: buildings decomposed into convex pieces, and batched segment queries.

Every simple polygon (concave ones too) is split into convex pieces whose union is the polygon
exactly: a convex footprint is one piece; a rectilinear one is cut into axis-aligned rectangles
(vertical strips at its vertices, merged where they line up); any other is triangulated
(shapely's constrained Delaunay) and the triangles merged greedily while the union stays convex
(Hertel-Mehlhorn). A point or segment meets the footprint iff it meets one of its pieces.

Queries run in two stages, both exact up to float rounding (~1e-5 m):

1. **Slab stage**, on every piece's bounding box: for ``A + t D`` the box is crossed for
   ``t`` in ``[max(tx_in, ty_in), min(tx_out, ty_out)]`` with ``tx = (x_box - A_x) / D_x``; for
   the LoS link the interval is also cut at ``t_top = (h - z_A) / (z_B - z_A)`` (above the roof
   the link cannot be blocked) and to ``[0, 1]``. About 15 vectorised ops over a ``(P, n)``
   block per chunk of ``n`` links; links sit on the fast (inner) axis. For pieces that are
   axis-aligned rectangles (every grid city) this is the exact answer.
2. **Cyrus-Beck stage**, only for the (link, piece) pairs of non-rectangular pieces that passed
   stage 1, compacted with ``nonzero``: the general half-plane clipping.

Reciprocals of direction components are clamped to ``+-1e20`` (a zero component is treated
as ``+-1e-20`` m), so no NaN or inf arises; this only matters for exactly grazing links.

Shape letters: ``E`` environments, ``M`` query segments or points per environment, ``P``
convex pieces, ``V`` vertices per piece. City tensors are shared by all environments.
"""

from __future__ import annotations

import itertools
import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
import torch
from shapely.geometry import Polygon, box
from shapely.geometry.polygon import orient

from aeronet.city.los_index import LinkIndex
from aeronet.city.segment_index import SegmentIndex
from aeronet.interfaces import Building
from aeronet.native import city as native_city

#: (piece x link) elements per slab-stage chunk: 5 float buffers of this size stay in cache.
_SLAB_ELEMENTS = 1 << 18
#: Test the later candidate columns on the links that need them only while they are at most
#: this share of the links (above it, one pass over all columns is cheaper; same answers).
_WIDE_SHARE = 0.5
#: ... and only in queries of at least this many links (below it the split's own operations
#: cost about what it saves: measured at 6,400 and 22,528 links).
_SPLIT_MIN_LINKS = 1 << 15
#: Replaces an exactly zero direction component (a perturbation far below any length here).
_TINY = 1e-20
#: Link queries at least this large use the candidate index (smaller ones: the full query).
_INDEX_MIN_LINKS = 4096
#: The same for segment queries (movers' steps).
_INDEX_MIN_SEGMENTS = 256


# ----------------------------------------------------------------------------------------
# Convex decomposition (host side, once per city)
# ----------------------------------------------------------------------------------------
def _ccw(poly: Polygon) -> np.ndarray:
    return np.asarray(orient(poly, sign=1.0).exterior.coords, dtype=np.float64)[:-1]


def _is_convex(poly: Polygon, tol: float) -> bool:
    return poly.convex_hull.area - poly.area <= tol * max(poly.area, 1.0)


def _rectangles(poly: Polygon) -> list[np.ndarray] | None:
    """Axis-aligned rectangles tiling a rectilinear polygon (None if it is not rectilinear)."""
    xy = np.asarray(poly.exterior.coords)
    edge = np.diff(xy, axis=0)
    if not np.all((edge[:, 0] == 0) | (edge[:, 1] == 0)):
        return None
    _, y0, _, y1 = poly.bounds
    xs = np.unique(xy[:, 0])
    open_: dict[tuple[float, float], list[float]] = {}  # (ymin, ymax) -> [xmin, xmax]
    done: list[list[float]] = []
    for xa, xb in itertools.pairwise(xs):
        strip = poly.intersection(box(xa, y0 - 1.0, xb, y1 + 1.0))
        parts = getattr(strip, "geoms", [strip])
        spans = set()
        for g in parts:
            if not isinstance(g, Polygon) or g.area <= 0:
                continue
            gx0, gy0, gx1, gy1 = g.bounds
            if abs(g.area - (gx1 - gx0) * (gy1 - gy0)) > 1e-9 * max(g.area, 1.0):
                return None  # not a rectangle: fall back to triangles
            spans.add((gy0, gy1))
        for key in list(open_):
            if key not in spans:  # the rectangle ends at xa
                x_start, x_end = open_.pop(key)
                done.append([x_start, key[0], x_end, key[1]])
        for key in spans:
            if key in open_:
                open_[key][1] = xb
            else:
                open_[key] = [xa, xb]
    done += [[v[0], k[0], v[1], k[1]] for k, v in open_.items()]
    return [_ccw(box(*r)) for r in done]


def _merged_triangles(poly: Polygon, tol: float) -> list[np.ndarray]:
    """Constrained Delaunay triangles, merged across each interior diagonal in turn when the
    union stays convex (Hertel-Mehlhorn: at most 4x the fewest convex pieces)."""
    tris = [t for t in shapely.constrained_delaunay_triangles(poly).geoms if t.area > tol]
    owner = list(range(len(tris)))  # union-find over triangles
    pieces = dict(enumerate(tris))
    first: dict[frozenset, int] = {}

    def root(i: int) -> int:
        while owner[i] != i:
            i = owner[i]
        return i

    for i, t in enumerate(tris):
        ring = list(t.exterior.coords)[:-1]
        for e in (frozenset((ring[k], ring[k - 1])) for k in range(3)):
            j = first.setdefault(e, i)  # the triangle on the other side of a diagonal
            a, b = root(i), root(j)
            if a == b:
                continue
            union = pieces[a].union(pieces[b])
            if isinstance(union, Polygon) and _is_convex(union, tol):
                pieces[a], owner[b] = union.convex_hull, a
                del pieces[b]
    return [_ccw(p) for p in pieces.values()]


def convex_pieces(footprint: Polygon, tol: float = 1e-10) -> list[np.ndarray]:
    """Convex pieces of a simple polygon, each a ``(V, 2)`` counter-clockwise vertex array."""
    if not footprint.is_valid or footprint.is_empty:
        raise ValueError(f"building footprint is not a valid simple polygon: {footprint.wkt[:80]}")
    poly = orient(shapely.Polygon(footprint.exterior), sign=1.0)
    if _is_convex(poly, tol):
        return [_ccw(shapely.Polygon(poly.convex_hull.exterior))]
    rects = _rectangles(poly)
    return rects if rects is not None else _merged_triangles(poly, tol)


# ----------------------------------------------------------------------------------------
# Query-ready piece sets
# ----------------------------------------------------------------------------------------
@dataclass
class _PieceSet:
    """Pieces of one query kind, rectangles first, as column tensors for broadcasting.

    ``x_lo, x_hi, y_lo, y_hi, h``: ``(P, 1)`` bounding boxes and heights; rows ``[0, num_rect)``
    are axis-aligned rectangles (exact in the slab stage), the others general convex pieces
    with ``normal (P - num_rect, V, 2)`` / ``offset (P - num_rect, V)`` whose padded edges
    repeat a real edge (so they constrain nothing new and need no special case).
    """

    x_lo: torch.Tensor
    x_hi: torch.Tensor
    y_lo: torch.Tensor
    y_hi: torch.Tensor
    h: torch.Tensor
    num_rect: int
    normal: torch.Tensor
    offset: torch.Tensor

    @property
    def size(self) -> int:
        return self.x_lo.shape[0]


def _piece_set(city: CityGeometry, keep: torch.Tensor) -> _PieceSet | None:
    """The pieces of ``city`` selected by ``keep (P,)`` bool, or None if there are none."""
    idx = keep.nonzero().squeeze(1)
    if idx.numel() == 0:
        return None
    verts = city.vertices_m.detach().double().cpu()[idx.cpu()]  # (P, V, 2)
    nxt = verts.roll(-1, dims=1)
    area = 0.5 * (verts[..., 0] * nxt[..., 1] - nxt[..., 0] * verts[..., 1]).sum(-1)
    lo, hi = verts.amin(1), verts.amax(1)
    box_area = (hi - lo).prod(-1)
    is_rect = (box_area - area).abs() <= 1e-9 * box_area.clamp(min=1.0)
    order = torch.cat([idx[is_rect.to(idx.device)], idx[~is_rect.to(idx.device)]])
    num_rect = int(is_rect.sum())
    bb = city.bbox_m[order]
    col = [bb[:, i : i + 1].contiguous() for i in range(4)]
    gen = order[num_rect:]
    normal, offset = city.normal[gen].clone(), city.offset_m[gen].clone()
    if gen.numel():
        # Padded edges (zero normal) copy edge 0: a duplicate half-plane changes nothing.
        pad = (normal == 0).all(-1)  # (Pg, V)
        normal = torch.where(pad[..., None], normal[:, :1].expand_as(normal), normal)
        offset = torch.where(pad, offset[:, :1].expand_as(offset), offset)
    h = city.height_m[order][:, None].contiguous()
    return _PieceSet(col[0], col[2], col[1], col[3], h, num_rect, normal, offset)


def _safe_inverse(d: torch.Tensor) -> torch.Tensor:
    """``1 / d`` with ``|d| < _TINY`` (zero included) treated as ``+-_TINY``: finite, no NaN."""
    return torch.reciprocal(d).clamp_(-1.0 / _TINY, 1.0 / _TINY)


def _slab_margin(ps: _PieceSet, rows: torch.Tensor, bufs: list[torch.Tensor]) -> torch.Tensor:
    """Slab stage, eager: ``(P, n)`` ``hi - lo`` of each link's parameter interval in each
    piece's box, ``>= 0`` iff the box is met below its roof. ``rows``: ``cx, cy, [cz,] ix, iy,
    [iz]`` of ``n`` links; ``bufs``: five ``(P, n)`` work buffers (no allocation per chunk)."""
    b0, b1, b2, b3, b4 = bufs
    k = rows.shape[0] // 2
    cx, cy, ix, iy = rows[0], rows[1], rows[k], rows[k + 1]
    torch.addcmul(cx, ps.x_lo, ix, out=b0)  # the x-slab's two bounds
    torch.addcmul(cx, ps.x_hi, ix, out=b1)
    torch.minimum(b0, b1, out=b2)  # tx_in
    torch.maximum(b0, b1, out=b0)  # tx_out
    torch.addcmul(cy, ps.y_lo, iy, out=b1)
    torch.addcmul(cy, ps.y_hi, iy, out=b3)
    torch.minimum(b1, b3, out=b4)  # ty_in
    torch.maximum(b1, b3, out=b1)  # ty_out
    torch.maximum(b2, b4, out=b2).clamp_(min=0.0)  # lo = max(tx_in, ty_in, 0)
    torch.minimum(b0, b1, out=b0)
    if k == 3:
        torch.addcmul(rows[2], ps.h, rows[5], out=b3)  # t at the roof height
        torch.minimum(b0, b3, out=b0)
    return b0.clamp_(max=1.0).sub_(b2)


def _slab_fusable(
    rows: torch.Tensor, x_lo: torch.Tensor, x_hi: torch.Tensor, y_lo: torch.Tensor,
    y_hi: torch.Tensor, h: torch.Tensor, num_rect: int,
) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """The slab stage as one pure expression for ``torch.compile``: rectangles' hits ``(N,)``
    and the general pieces' margins ``(P - num_rect, N)``."""
    k = rows.shape[0] // 2
    cx, cy, ix, iy = rows[0], rows[1], rows[k], rows[k + 1]
    tx1, tx2, ty1, ty2 = cx + x_lo * ix, cx + x_hi * ix, cy + y_lo * iy, cy + y_hi * iy
    lo = torch.maximum(torch.minimum(tx1, tx2), torch.minimum(ty1, ty2)).clamp(min=0.0)
    hi = torch.minimum(torch.maximum(tx1, tx2), torch.maximum(ty1, ty2))
    if k == 3:
        hi = torch.minimum(hi, rows[2] + h * rows[5])
    m = hi.clamp(max=1.0) - lo
    rect = m[:num_rect].amax(0) >= 0 if num_rect else torch.zeros_like(rows[0], dtype=torch.bool)
    return rect, m[num_rect:]


_FUSED: dict[str, object] = {"fn": None, "enabled": os.environ.get("AERONET_COMPILE") == "1"}


def set_compiled(enabled: bool) -> None:
    """Opt in (or out) of the ``torch.compile``-d slab stage (or set ``AERONET_COMPILE=1``).

    Fused, it makes no ``(P, N)`` temporaries: ~2.5x faster on CPU (4.7 -> 1.9 ms for 22,528
    links x 49 pieces on 2 cores), after a one-off compile of a few seconds per process (cached
    on disk). The CPU kernel runs on one thread: inductor's C++ kernels use the system libgomp,
    torch its bundled one, and two spinning OpenMP pools on few cores stall each other for
    milliseconds. It needs a C++ compiler (CPU) or Triton (GPU); if compiling fails it warns
    and stays eager. Results equal the eager ones up to float rounding (grazing links only).
    """
    _FUSED["enabled"] = bool(enabled)


def _fused_slab(ps: _PieceSet, rows: torch.Tensor, out: torch.Tensor) -> list | None:
    """Run the compiled slab stage into ``out``; its general pairs, or None if not enabled."""
    if not _FUSED["enabled"]:
        return None
    if _FUSED["fn"] is None:
        _FUSED["fn"] = torch.compile(_slab_fusable, dynamic=True, options={"cpp.threads": 1})
    try:
        rect, m = _FUSED["fn"](rows, ps.x_lo, ps.x_hi, ps.y_lo, ps.y_hi, ps.h, ps.num_rect)
    except Exception as exc:  # no compiler, no Triton, ...: stay eager from now on
        warnings.warn(
            f"torch.compile of the city queries failed, running eager: {exc}", stacklevel=3
        )
        _FUSED["enabled"] = False
        return None
    out.copy_(rect)
    return [(m >= 0).nonzero(as_tuple=True)] if ps.num_rect < ps.size else []


def _cyrus_beck(
    a: torch.Tensor, d: torch.Tensor, top: torch.Tensor, normal: torch.Tensor, offset: torch.Tensor
) -> torch.Tensor:
    """Pairs: segment ``a + t d`` ``(Q, 2)`` meets convex piece ``(Q, V, 2)`` for some ``t`` in
    ``[0, min(1, top)]`` -> ``(Q,)`` bool. Parallel edges: ``t = -na / tiny`` is ``-huge`` (the
    segment is outside, empty) or ``+huge`` (inside, no bound): no special case needed."""
    na = a[:, None, 0] * normal[..., 0] + a[:, None, 1] * normal[..., 1] - offset
    nd = d[:, None, 0] * normal[..., 0] + d[:, None, 1] * normal[..., 1]
    nd = torch.where(nd.abs() < _TINY, torch.full_like(nd, _TINY), nd)
    t = -na / nd
    enter = nd < 0
    lo = torch.where(enter, t, torch.full_like(t, -math.inf)).amax(-1).clamp_(min=0.0)
    hi = torch.where(enter, torch.full_like(t, math.inf), t).amin(-1)
    hi = torch.minimum(hi, top).clamp_(max=1.0)
    return lo <= hi


# ----------------------------------------------------------------------------------------
# The city
# ----------------------------------------------------------------------------------------
@dataclass
class CityGeometry:
    """Buildings as padded convex pieces on a device.

    Attributes:
        buildings: the source buildings (shapely footprints, metres; host side).
        vertices_m: ``(P, V, 2)`` counter-clockwise vertices of each convex piece.
        normal: ``(P, V, 2)`` outward edge normals (unit length; zero on padded edges).
        offset_m: ``(P, V)`` ``n_j . v_j`` of each edge (zero on padded edges).
        height_m: ``(P,)`` roof height of the building the piece belongs to.
        building_index: ``(P,)`` int64 index into ``buildings``.
        bbox_m: ``(P, 4)`` piece bounding boxes ``(xmin, ymin, xmax, ymax)``.
        report: what the city source read and assumed (its ``report``, e.g. GeoJSON's counts
            and ``assumptions`` lines; empty for sources that keep none). Host side.
    """

    buildings: list[Building]
    vertices_m: torch.Tensor
    normal: torch.Tensor
    offset_m: torch.Tensor
    height_m: torch.Tensor
    building_index: torch.Tensor
    bbox_m: torch.Tensor
    report: dict = field(default_factory=dict, repr=False, compare=False)
    _sets: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def from_buildings(
        cls,
        buildings: Sequence[Building],
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        report: dict | None = None,
    ) -> CityGeometry:
        pieces: list[np.ndarray] = []
        heights: list[float] = []
        owner: list[int] = []
        for i, b in enumerate(buildings):
            for piece in convex_pieces(b.footprint):
                pieces.append(piece)
                heights.append(float(b.height_m))
                owner.append(i)
        num_v = max((len(p) for p in pieces), default=3)
        verts = np.zeros((len(pieces), num_v, 2), dtype=np.float64)
        for j, p in enumerate(pieces):
            verts[j, : len(p)] = p
            verts[j, len(p) :] = p[0]  # padding repeats the first vertex: zero-length edges
        nxt = np.roll(verts, -1, axis=1)
        edge = nxt - verts
        normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)
        length = np.linalg.norm(normal, axis=-1, keepdims=True)
        normal = np.where(length > 0, normal / np.maximum(length, 1e-300), 0.0)
        offset = (normal * verts).sum(-1)
        bbox = (
            np.concatenate([verts.min(1), verts.max(1)], axis=-1)
            if len(pieces)
            else np.zeros((0, 4))
        )

        def t(a: np.ndarray, dt: torch.dtype = dtype) -> torch.Tensor:
            return torch.as_tensor(a, dtype=dt, device=device)

        return cls(
            buildings=list(buildings),
            vertices_m=t(verts.reshape(len(pieces), num_v, 2)),
            normal=t(normal.reshape(len(pieces), num_v, 2)),
            offset_m=t(offset.reshape(len(pieces), num_v)),
            height_m=t(np.asarray(heights, dtype=np.float64)),
            building_index=t(np.asarray(owner, dtype=np.int64), torch.int64),
            bbox_m=t(bbox),
            report=dict(report or {}),
        )

    # -- properties ----------------------------------------------------------------------
    @property
    def num_pieces(self) -> int:
        return self.vertices_m.shape[0]

    @property
    def num_buildings(self) -> int:
        return len(self.buildings)

    @property
    def device(self) -> torch.device:
        return self.vertices_m.device

    @property
    def dtype(self) -> torch.dtype:
        return self.vertices_m.dtype

    def to(self, device: torch.device | str, dtype: torch.dtype | None = None) -> CityGeometry:
        dtype = dtype or self.vertices_m.dtype
        return CityGeometry.from_buildings(
            self.buildings, device=device, dtype=dtype, report=self.report
        )

    def _pieces(self, min_height_m: float) -> _PieceSet | None:
        """The query-ready pieces at least ``min_height_m`` tall (cached per height)."""
        key = float(min_height_m)
        if key not in self._sets:
            keep = self.height_m >= key if self.num_pieces else self.height_m.bool()
            self._sets[key] = _piece_set(self, keep) if self.num_pieces else None
        return self._sets[key]

    # -- queries -------------------------------------------------------------------------
    def contains(self, xy_m: torch.Tensor) -> torch.Tensor:
        """``xy_m (E, M, 2)`` -> ``(E, M)`` bool: the point is in (or on) some footprint."""
        flat = xy_m.reshape(-1, 2).to(self.dtype)
        out = torch.zeros(flat.shape[0], dtype=torch.bool, device=xy_m.device)
        ps = self._pieces(-math.inf)
        if ps is None or flat.shape[0] == 0:
            return out.reshape(xy_m.shape[:-1])
        x, y = flat[:, 0].contiguous(), flat[:, 1].contiguous()
        chunk = max(64, _SLAB_ELEMENTS // ps.size)
        pairs = []
        for s in range(0, flat.shape[0], chunk):
            xs, ys = x[s : s + chunk], y[s : s + chunk]
            m = torch.sub(xs, ps.x_lo)  # (P, n) signed distances inside the box, min over 4
            torch.minimum(m, torch.sub(ps.x_hi, xs), out=m)
            torch.minimum(m, torch.sub(ys, ps.y_lo), out=m)
            torch.minimum(m, torch.sub(ps.y_hi, ys), out=m)
            if ps.num_rect:
                out[s : s + chunk] = m[: ps.num_rect].amax(0) >= 0
            if ps.num_rect < ps.size:
                piece, link = (m[ps.num_rect :] >= 0).nonzero(as_tuple=True)
                pairs.append((piece, link + s))
        if pairs:
            piece, link = (torch.cat(t) for t in zip(*pairs))
            p = flat[link]
            f = (p[:, None, :] * ps.normal[piece]).sum(-1) - ps.offset[piece]  # (Q, V)
            out[link[(f <= 0).all(-1)]] = True
        return out.reshape(xy_m.shape[:-1])

    def _blocked(
        self, ps: _PieceSet | None, a: torch.Tensor, b: torch.Tensor, with_top: bool
    ) -> torch.Tensor:
        """Core query: ``a, b (N, 2 or 3)`` -> ``(N,)`` bool, segment ``a -> b`` meets a piece
        of ``ps`` (with ``with_top``: below the piece's roof, ``a`` the lower end)."""
        n_links = a.shape[0]
        out = torch.zeros(n_links, dtype=torch.bool, device=a.device)
        if ps is None or n_links == 0:
            return out
        d = b - a
        k = 3 if with_top else 2
        # Component-major rows: strided columns would make every 1-D op below slow.
        inv = _safe_inverse(d.T[:k].contiguous())
        rows = torch.cat([torch.mul(a.T[:k], inv).neg_(), inv])  # t = x_box * inv + c
        pairs = _fused_slab(ps, rows, out)
        if pairs is None:  # eager: chunks of links, in place in five buffers
            chunk = max(64, _SLAB_ELEMENTS // ps.size)
            width = min(chunk, n_links)
            bufs = [torch.empty(ps.size, width, dtype=a.dtype, device=a.device) for _ in range(5)]
            pairs = []
            for s in range(0, n_links, chunk):
                n = min(chunk, n_links - s)
                m = _slab_margin(ps, rows[:, s : s + n], [x[:, :n] for x in bufs])
                if ps.num_rect:
                    torch.ge(m[: ps.num_rect].amax(0), 0, out=out[s : s + n])
                if ps.num_rect < ps.size:
                    piece, link = (m[ps.num_rect :] >= 0).nonzero(as_tuple=True)
                    pairs.append((piece, link + s))
        _mark_general_hits(ps, a.T, d.T, inv, pairs, with_top, out)
        return out

    def segment_blocked(
        self, a_m: torch.Tensor, b_m: torch.Tensor, min_height_m: float = float("-inf")
    ) -> torch.Tensor:
        """``(E, M)`` bool: segment a->b crosses a footprint of a building taller than (or as tall
        as) ``min_height_m``. Ground users use the default (every building blocks); a UAV at
        altitude H passes ``H`` (only buildings with ``h >= H`` block it).
        """
        a = a_m.reshape(-1, 2).to(self.dtype)
        b = b_m.reshape(-1, 2).to(self.dtype)
        ps = self._pieces(min_height_m)
        if ps is None or a.shape[0] < _INDEX_MIN_SEGMENTS:
            out = self._blocked(ps, a, b, False)
        else:
            out = self._blocked_indexed(ps, self._segment_index(ps), a, b, False)
        return out.reshape(a_m.shape[:-1])

    def link_blocked(self, user_xyz_m: torch.Tensor, uav_xyz_m: torch.Tensor) -> torch.Tensor:
        """Exact geometric NLoS of Section II-C, ``(E, M)`` bool (True = blocked).

        Args:
            user_xyz_m, uav_xyz_m: ``(E, M, 3)`` end points of M links per environment.

        The link ``w + t (q - w)`` from the lower end ``w`` has height ``z(t)`` increasing in
        ``t``; inside piece p it spans ``[t_lo, t_hi]``, so its lowest point over the piece is at
        ``t_lo`` (the paper's ``t_out`` counted from the UAV) and the piece blocks iff
        ``z(t_lo) <= h_p`` (the paper's ``z_min <= h_i``), i.e. iff ``t_lo <= t_top``.
        """
        w = user_xyz_m.reshape(-1, 3).to(self.dtype)
        q = uav_xyz_m.reshape(-1, 3).to(self.dtype)
        swap = q[:, 2] < w[:, 2]
        if bool(swap.any()):  # parametrise from the lower end (rare: UAVs fly above users)
            w, q = torch.where(swap[:, None], q, w), torch.where(swap[:, None], w, q)
        ps = self._pieces(-math.inf)
        if ps is None or w.shape[0] < _INDEX_MIN_LINKS:
            out = self._blocked(ps, w, q, True)
        else:
            out = self._blocked_indexed(ps, self._link_index(ps), w, q, True)
        return out.reshape(user_xyz_m.shape[:-1])

    def links_blocked(self, user_xyz_m: torch.Tensor, uav_xyz_m: torch.Tensor) -> torch.Tensor:
        """:meth:`link_blocked` of every UAV-user pair, ``(E, U, K)`` bool (True = blocked).

        Args:
            user_xyz_m: ``(E, K, 3)`` users; uav_xyz_m: ``(E, U, 3)`` UAVs [m].

        The same answers as :meth:`link_blocked` on the expanded pairs, without building the
        ``(E, U, K, 3)`` link-major ends: the indexed query's component-major rows are written
        straight from the broadcast coordinates (the copies were a fifth of a look-ahead's LoS).
        """
        e, u, k = uav_xyz_m.shape[0], uav_xyz_m.shape[1], user_xyz_m.shape[1]
        w = user_xyz_m.to(self.dtype)
        q = uav_xyz_m.to(self.dtype)
        ps = self._pieces(-math.inf)
        n_links = e * u * k
        if ps is not None and n_links >= _INDEX_MIN_LINKS:  # the rows made in C, where it runs
            native = native_city.blocked_pairs(ps, self._link_index(ps), w, q)
            if native is not None:
                return native
        if (
            ps is None
            or n_links < _INDEX_MIN_LINKS
            or bool((q[..., 2:3] < w[..., 2][:, None]).any())
        ):
            return self.link_blocked(
                w[:, None].expand(e, u, k, 3).reshape(e, u * k, 3),
                q[:, :, None].expand(e, u, k, 3).reshape(e, u * k, 3),
            ).reshape(e, u, k)
        at = torch.empty(3, e, u, k, dtype=self.dtype, device=w.device)
        dt = torch.empty_like(at)
        for c in range(3):  # three components, not a loop over links
            at[c].copy_(w[:, None, :, c].expand(e, u, k))
            torch.sub(q[:, :, None, c], w[:, None, :, c], out=dt[c])
        at, dt = at.view(3, n_links), dt.view(3, n_links)
        q_rows = q.reshape(e * u, 3)

        def ends(idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return at[:, idx].T, q_rows[idx // k]

        index = self._link_index(ps)
        cells = None
        if u > 1:  # a user's grid cell once, not once per UAV (the look-ahead's 33 candidates)

            def cells() -> tuple[torch.Tensor, torch.Tensor]:  # only if torch's query runs
                cell, base = index.cells(w.reshape(e * k, 3).T)
                return tuple(x.view(e, 1, k).expand(e, u, k).reshape(n_links) for x in (cell, base))

        out = self._blocked_indexed_cm(ps, index, at, dt, True, ends, cells)
        return out.view(e, u, k)

    def _link_index(self, ps: _PieceSet) -> LinkIndex:
        """The LoS candidate index of ``ps`` (built on first use, cached with the city)."""
        key = ("link_index", id(ps))
        if key not in self._sets:
            cols = [
                t[:, 0].detach().double().cpu().numpy()
                for t in (ps.x_lo, ps.x_hi, ps.y_lo, ps.y_hi, ps.h)
            ]
            self._sets[key] = LinkIndex.build(*cols, ps.num_rect, self.device, self.dtype)
        return self._sets[key]

    def _segment_index(self, ps: _PieceSet) -> SegmentIndex:
        """The short-segment candidate index of ``ps`` (built on first use, cached)."""
        key = ("segment_index", id(ps))
        if key not in self._sets:
            cols = [
                t[:, 0].detach().double().cpu().numpy()
                for t in (ps.x_lo, ps.x_hi, ps.y_lo, ps.y_hi)
            ]
            self._sets[key] = SegmentIndex.build(*cols, ps.num_rect, self.device, self.dtype)
        return self._sets[key]

    def _blocked_indexed(
        self,
        ps: _PieceSet,
        index: LinkIndex | SegmentIndex,
        a: torch.Tensor,
        b: torch.Tensor,
        with_top: bool,
    ) -> torch.Tensor:
        """:meth:`_blocked` answered from a candidate index where it is exact (links:
        :mod:`aeronet.city.los_index`, short segments: :mod:`aeronet.city.segment_index`), by
        the full query elsewhere. Same slab arithmetic on the gathered candidates, so the same
        answers. ``a, b (N, 3)`` with tops (``a`` the lower end), else ``(N, 2)``."""
        k = 3 if with_top else 2
        d = b - a
        # Component-major (k, N): strided columns would make every 1-D op below slow.
        at, dt = a.T[:k].contiguous(), d.T[:k].contiguous()
        return self._blocked_indexed_cm(ps, index, at, dt, with_top, lambda i: (a[i], b[i]))

    def _blocked_indexed_cm(
        self,
        ps: _PieceSet,
        index: LinkIndex | SegmentIndex,
        at: torch.Tensor,
        dt: torch.Tensor,
        with_top: bool,
        ends: Any,
        cells: Callable[[], tuple[torch.Tensor, torch.Tensor]] | None = None,
    ) -> torch.Tensor:
        """:meth:`_blocked_indexed` on component-major lower ends ``at`` and steps ``dt``
        ``(k, N)``; ``ends(idx)`` gives the link-major ``(a, b)`` of links ``idx`` for the few
        the index cannot answer; ``cells``: gives the links' :meth:`LinkIndex.cells`, if known
        (called only when torch's query runs).
        Rectangles only, on the CPU: the same answers from the C loop
        (:mod:`aeronet.native.city`) where it runs."""
        native = native_city.blocked_indexed(ps, index, at, dt, with_top)
        if native is not None:
            return native
        inv = _safe_inverse(dt)
        rows = torch.cat([torch.mul(at, inv).neg_(), inv])  # cx, cy, [cz,] ix, iy, [iz]
        n_links = at.shape[1]
        split = n_links >= _SPLIT_MIN_LINKS
        if cells is None:
            entry, ok, c, one = index.lookup(at, dt, want_one=split)
        else:  # a LinkIndex: the links' cells are known
            entry, ok, c, one = index.lookup(at, dt, cells(), want_one=split)
        pairs: list[tuple[torch.Tensor, torch.Tensor]] = []
        # Most links need only their entry's first candidate (``one``: every later one provably
        # misses them; ~70 % at H = 100 m over the paper city): all links test column 0, and
        # only the others the columns after it. The same answers with ~half the slab work.
        wide = None if one is None else (ok & ~one).nonzero().squeeze(1)
        if wide is not None and wide.numel() <= _WIDE_SHARE * n_links:
            out = self._slab_hits(ps, index, rows, entry, 0, 1, with_top, pairs, None)
            if wide.numel():
                hit = self._slab_hits(
                    ps, index, rows.index_select(1, wide), entry[wide], 1, c, with_top, pairs, wide
                )
                out.index_fill_(0, wide[hit], True)
        else:
            out = self._slab_hits(ps, index, rows, entry, 0, c, with_top, pairs, None)
        _mark_general_hits(ps, at, dt, inv, pairs, with_top, out)
        out &= ok
        rest = (~ok).nonzero().squeeze(1)
        if rest.numel():
            out[rest] = self._blocked(ps, *ends(rest), with_top)
        return out

    @staticmethod
    def _slab_hits(
        ps: _PieceSet,
        index: LinkIndex | SegmentIndex,
        rows: torch.Tensor,
        entry: torch.Tensor,
        lo: int,
        hi: int,
        with_top: bool,
        pairs: list[tuple[torch.Tensor, torch.Tensor]],
        link_ids: torch.Tensor | None,
    ) -> torch.Tensor:
        """``(n,)`` bool: one of the candidate columns ``lo .. hi - 1`` of its ``entry (n,)``
        blocks a link (a rectangle's slab test; a general piece the slab stage cannot rule out
        goes to ``pairs`` as (piece among the general ones, link), with the link's index among
        all links: ``link_ids[i]``, or ``i`` when None). ``rows (2k, n)``: the links'
        ``cx, cy, [cz,] ix, iy, [iz]``."""
        k = 3 if with_top else 2
        c = hi - lo
        n_links = entry.shape[0]
        out = torch.empty(n_links, dtype=torch.bool, device=rows.device)
        table = index.table(hi, lo)
        chunk = max(64, _SLAB_ELEMENTS // c)
        for s in range(0, n_links, chunk):
            e = entry[s : s + chunk]
            n = e.shape[0]
            r = rows[:, s : s + chunk]  # broadcast along the candidates (c, n)
            # One gather of every candidate column: (F c, n), links on the fast axis.
            f = table.index_select(1, e).view(-1, c, n)
            cx, cy, ix, iy = r[0], r[1], r[k], r[k + 1]
            # _slab_margin's operations, in its order, on the gathered candidates.
            b0 = torch.addcmul(cx, f[0], ix)
            b1 = torch.addcmul(cx, f[1], ix)
            b2 = torch.minimum(b0, b1)
            torch.maximum(b0, b1, out=b0)
            torch.addcmul(cy, f[2], iy, out=b1)
            b3 = torch.addcmul(cy, f[3], iy)
            b4 = torch.minimum(b1, b3)
            torch.maximum(b1, b3, out=b1)
            torch.maximum(b2, b4, out=b2).clamp_(min=0.0)
            torch.minimum(b0, b1, out=b0)
            if with_top:
                torch.addcmul(r[2], f[4], r[5], out=b3)
                torch.minimum(b0, b3, out=b0)
            m = b0.clamp_(max=1.0).sub_(b2)  # (c, n) margins
            if index.any_general:
                gen = index.general[lo:hi].index_select(1, e)  # (c, n)
                col, link = ((m >= 0) & gen).nonzero(as_tuple=True)
                pid = index.piece[lo:hi].index_select(1, e)[col, link]
                link = link + s
                pairs.append((pid - ps.num_rect, link if link_ids is None else link_ids[link]))
                m.masked_fill_(gen, -1.0)
            torch.ge(m.amax(0), 0, out=out[s : s + n])
        return out

    def clip(self, a_m: torch.Tensor, b_m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Parameter interval of each segment inside each piece (every pair, for analysis).

        Args:
            a_m, b_m: ``(E, M, 2)`` segment end points; the segment is ``a + t (b - a)``.

        Returns:
            ``t_lo, t_hi``: ``(E, M, P)``; the segment meets piece p iff ``t_lo <= t_hi``.
        """
        d = b_m - a_m
        na = torch.einsum("emd,pvd->empv", a_m, self.normal) - self.offset_m  # (E,M,P,V)
        nd = torch.einsum("emd,pvd->empv", d, self.normal)
        # Edges with n.d == 0 (parallel or padded) bound nothing, unless the segment lies
        # entirely on their outer side (na > 0), which empties the interval.
        parallel = nd == 0
        ratio = -na / torch.where(parallel, torch.ones_like(nd), nd)
        inf = torch.full_like(ratio, float("inf"))
        upper = torch.where(nd > 0, ratio, inf).amin(-1).clamp(max=1.0)
        lower = torch.where(nd < 0, ratio, -inf).amax(-1).clamp(min=0.0)
        outside = (parallel & (na > 0)).any(-1)
        lower = torch.where(outside, torch.full_like(lower, 2.0), lower)
        return lower, upper

    # -- export --------------------------------------------------------------------------
    def to_geojson(self) -> dict:
        """A GeoJSON FeatureCollection in local metres with a ``height_m`` property."""
        features = []
        for i, b in enumerate(self.buildings):
            features.append(
                {
                    "type": "Feature",
                    "properties": {"id": i, "height_m": float(b.height_m)},
                    "geometry": shapely.geometry.mapping(b.footprint),
                }
            )
        return {
            "type": "FeatureCollection",
            "crs": "local-metres",
            "crs_note": "local metres, origin at the scenario area's lower-left corner",
            "features": features,
        }


def _mark_general_hits(
    ps: Any,
    a: torch.Tensor,
    d: torch.Tensor,
    inv: Any,
    pairs: list[tuple[torch.Tensor, torch.Tensor]],
    with_top: bool,
    out: torch.Tensor,
) -> None:
    """Set ``out[link] = True`` where a general (non-rectangular) convex piece blocks a link.

    ``a, d``: component-major ``(k, N)`` lower ends and steps of the links. ``pairs``:
    ``(piece index among the general pieces, link index)`` candidates found by the
    slab stage; Cyrus-Beck clipping of each candidate link against its piece decides (with the
    roof as a top plane when ``with_top``). Links ``a + t d``, ``inv`` their reciprocal steps.
    """
    if not pairs:
        return
    piece, link = (torch.cat(t) for t in zip(*pairs))
    if with_top:
        top = (ps.h[ps.num_rect :, 0][piece] - a[2, link]) * inv[2][link]
    else:
        top = torch.full(link.shape, math.inf, dtype=a.dtype, device=a.device)
    hit = _cyrus_beck(a[:2, link].T, d[:2, link].T, top, ps.normal[piece], ps.offset[piece])
    out[link[hit]] = True
