"""The city as tensors: buildings decomposed into convex pieces, and batched segment queries.

Every simple polygon (concave ones too) is split into convex pieces (a convex footprint is one
piece; a concave one is triangulated by shapely's constrained Delaunay triangulation). A point
or a segment meets the footprint iff it meets one of its pieces, so the exact tests reduce to
Cyrus-Beck clipping against convex pieces: for piece edges with outward normals ``n_j`` and
offsets ``c_j = n_j . v_j``, the segment ``A + t D`` (``t`` in [0, 1]) is inside the piece for
``t`` in ``[t_lo, t_hi]``, the intersection of the half-line conditions
``n_j . A - c_j + t n_j . D <= 0``. Pieces are padded to a common vertex count by repeating a
vertex; a padded edge has ``n = 0`` and constrains nothing.

Shape letters: ``E`` environments, ``M`` query segments or points per environment, ``P``
convex pieces, ``V`` vertices per piece. City tensors are shared by all environments.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
import torch
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from aeronet.interfaces import Building

#: Above this many (E*M*P*V) elements a query is evaluated in environment chunks to bound memory.
_CHUNK_ELEMENTS = 1 << 24


def convex_pieces(footprint: Polygon, tol: float = 1e-9) -> list[np.ndarray]:
    """Convex pieces of a simple polygon, each a ``(V, 2)`` counter-clockwise vertex array."""
    if not footprint.is_valid or footprint.is_empty:
        raise ValueError(f"building footprint is not a valid simple polygon: {footprint.wkt[:80]}")
    poly = orient(shapely.Polygon(footprint.exterior), sign=1.0)
    if poly.convex_hull.area - poly.area <= tol * max(poly.area, 1.0):
        hull = orient(poly.convex_hull, sign=1.0)
        return [np.asarray(hull.exterior.coords, dtype=np.float64)[:-1]]
    triangles = shapely.constrained_delaunay_triangles(poly)
    pieces = []
    for tri in triangles.geoms:
        tri = orient(tri, sign=1.0)
        if tri.area > tol:
            pieces.append(np.asarray(tri.exterior.coords, dtype=np.float64)[:-1])
    return pieces


@dataclass
class CityGeometry:
    """Buildings as padded convex pieces on a device.

    Attributes:
        buildings: the source buildings (shapely footprints, metres; host side).
        vertices_m: ``(P, V, 2)`` counter-clockwise vertices of each convex piece.
        normal: ``(P, V, 2)`` outward edge normals (unit length; zero on padded edges).
        offset_m: ``(P, V)`` ``n_j . v_j`` of each edge.
        height_m: ``(P,)`` roof height of the building the piece belongs to.
        building_index: ``(P,)`` int64 index into ``buildings``.
        bbox_m: ``(P, 4)`` piece bounding boxes ``(xmin, ymin, xmax, ymax)``.
    """

    buildings: list[Building]
    vertices_m: torch.Tensor
    normal: torch.Tensor
    offset_m: torch.Tensor
    height_m: torch.Tensor
    building_index: torch.Tensor
    bbox_m: torch.Tensor

    @classmethod
    def from_buildings(
        cls,
        buildings: Sequence[Building],
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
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
            vertices_m=t(verts),
            normal=t(normal),
            offset_m=t(offset),
            height_m=t(np.asarray(heights, dtype=np.float64)),
            building_index=t(np.asarray(owner, dtype=np.int64), torch.int64),
            bbox_m=t(bbox),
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

    def to(self, device: torch.device | str, dtype: torch.dtype | None = None) -> CityGeometry:
        dtype = dtype or self.vertices_m.dtype
        return CityGeometry.from_buildings(self.buildings, device=device, dtype=dtype)

    # -- queries -------------------------------------------------------------------------
    def contains(self, xy_m: torch.Tensor) -> torch.Tensor:
        """``xy_m (E, M, 2)`` -> ``(E, M)`` bool: the point is in (or on) some footprint."""
        if self.num_pieces == 0:
            return torch.zeros(xy_m.shape[:-1], dtype=torch.bool, device=xy_m.device)
        # (E, M, P, V): signed distance to each edge line, <= 0 inside.
        f = torch.einsum("emd,pvd->empv", xy_m, self.normal) - self.offset_m
        return (f <= 0).all(-1).any(-1)

    def clip(self, a_m: torch.Tensor, b_m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Parameter interval of each segment inside each piece.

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

    def _chunks(self, num_envs: int, per_env: int) -> int:
        per = max(1, per_env * max(self.num_pieces, 1) * self.vertices_m.shape[1])
        return max(1, _CHUNK_ELEMENTS // per)

    def segment_blocked(
        self, a_m: torch.Tensor, b_m: torch.Tensor, min_height_m: float = float("-inf")
    ) -> torch.Tensor:
        """``(E, M)`` bool: segment a->b crosses a footprint of a building taller than (or as tall
        as) ``min_height_m``. Ground users use the default (every building blocks); a UAV at
        altitude H passes ``H`` (only buildings with ``h >= H`` block it).
        """
        out_shape = a_m.shape[:-1]
        if self.num_pieces == 0:
            return torch.zeros(out_shape, dtype=torch.bool, device=a_m.device)
        relevant = self.height_m >= min_height_m  # (P,)
        step = self._chunks(a_m.shape[0], a_m.shape[1])
        parts = []
        for s in range(0, a_m.shape[0], step):
            lo, hi = self.clip(a_m[s : s + step], b_m[s : s + step])
            parts.append(((lo <= hi) & relevant).any(-1))
        return torch.cat(parts, 0)

    def link_blocked(
        self, user_xyz_m: torch.Tensor, uav_xyz_m: torch.Tensor
    ) -> torch.Tensor:
        """Exact geometric NLoS of Section II-C, ``(E, M)`` bool (True = blocked).

        Args:
            user_xyz_m, uav_xyz_m: ``(E, M, 3)`` end points of M links per environment.

        The link ``user + t (uav - user)`` has height ``z(t) = z_u + t (z_q - z_u)``, increasing
        in ``t``; inside piece p it spans ``[t_lo, t_hi]``, so its lowest point over the piece is
        at ``t_lo`` and the piece blocks iff ``z(t_lo) <= h_p`` (the paper's ``z_min <= h_i``).
        """
        if self.num_pieces == 0:
            return torch.zeros(user_xyz_m.shape[:-1], dtype=torch.bool, device=user_xyz_m.device)
        step = self._chunks(user_xyz_m.shape[0], user_xyz_m.shape[1])
        parts = []
        for s in range(0, user_xyz_m.shape[0], step):
            w, q = user_xyz_m[s : s + step], uav_xyz_m[s : s + step]
            lo, hi = self.clip(w[..., :2], q[..., :2])
            z_lo = w[..., 2:3] + lo * (q[..., 2:3] - w[..., 2:3])  # (E,M,P)
            parts.append(((lo <= hi) & (z_lo <= self.height_m)).any(-1))
        return torch.cat(parts, 0)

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
            "crs_note": "local metres, origin at the scenario area's lower-left corner",
            "features": features,
        }
