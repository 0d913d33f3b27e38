"""Building footprints from a GeoJSON file (e.g. an OpenStreetMap export), read with shapely.

What is read and what is assumed (every assumption is counted in :attr:`GeoJsonCity.report`):

- **Coordinates.** RFC 7946 GeoJSON is WGS84 lon/lat. Such data is projected to local metres by
  a local east-north tangent plane on the WGS84 ellipsoid about a reference point ``(lon0,
  lat0)``: ``x = N(lat0) cos(lat0) (lon - lon0)``, ``y = M(lat0) (lat - lat0)`` (angles in
  radians, ``N`` and ``M`` the prime-vertical and meridional radii of curvature). Over a city
  block (a few km) the distortion is below ``~|lat - lat0| tan(lat0)`` relative, about 0.03 % or
  0.3 m per km at 60 deg latitude: far below building-footprint accuracy. Data already in metres
  is used as is: a top-level ``"crs": "local-metres"`` member (or a legacy named ``crs`` whose
  name is ``local-metres``), or any coordinate outside the lon/lat range. Metre data that
  happens to lie inside the lon/lat ranges cannot be told apart, so the ``crs`` parameter forces
  the reading (``wgs84`` or ``local-metres``; ``auto`` decides as above), and the report says
  which reading was taken and why (``crs_reason``).
- **Placement.** ``origin: auto`` centres the footprints' bounding box in the area;
  ``origin: [lon, lat]`` (``[x, y]`` for metre data) puts that point at the area's lower-left
  corner ``(0, 0)``.
- **Geometry.** Polygon and MultiPolygon features (each part of a MultiPolygon is a building of
  the feature's height); other geometry types are skipped. Holes are dropped, i.e. a courtyard
  is filled to the roof height: the prism model takes simple polygons, and a filled courtyard
  only blocks links that would have to pass steeply down into it (conservative). Invalid rings
  (self-intersections, e.g. a bow-tie) are repaired with ``shapely.make_valid`` and their
  polygon parts kept; the repaired features' indices are in the report (``repaired_features``).
  Vertices closer than ``simplify_m`` to the outline are dropped (fewer convex pieces).
- **Cropping.** ``crop: true`` clips every footprint to the area (a building cut in two becomes
  two); ``crop: false`` drops every footprint not entirely inside. Parts smaller than
  ``min_area_m2`` are dropped (slivers).
- **Heights.** ``height`` (else ``building:height``) with units stripped: ``12``, ``"12.5"``,
  ``"12 m"``, ``"40 ft"``, ``"40'"``, ``"20'6\\""``, a decimal comma, and the first of
  ``;``-separated values; else ``building:levels`` x ``storey_height_m``; else
  ``default_height_m``. An unparsable tag (``"tall"``) falls through to the next source and
  is listed with its feature index (``unparsable_heights``). ``min_height`` / ``roof:*`` are
  ignored: every prism stands on the ground.

Every assumption is also a line of ``report["assumptions"]``, which the pipeline writes into
``run.log`` and ``report.md``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely
from pydantic import Field
from shapely.geometry import MultiPolygon, Polygon, box, shape

from aeronet.city.free_ground import check_free_ground
from aeronet.interfaces import BuildContext, Building, PluginParams

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3
_FT_M = 0.3048
_METRE_CRS = {"local-metres", "local-meters", "local_metres", "local_meters"}
_LISTED = 5  # feature indices named per assumption line (the count is always complete)

_NUM = r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_RE_METRES = re.compile(rf"^{_NUM}\s*(m|meters?|metres?)?$")
_RE_FEET = re.compile(rf"^{_NUM}\s*(ft|feet|foot|')$")
_RE_FEET_INCHES = re.compile(rf"^{_NUM}\s*(?:'|ft)\s*{_NUM}\s*(?:\"|''|in)?$")


def parse_length_m(value: Any) -> float | None:
    """A positive length in metres from an OSM-style tag value, or None if unparsable."""
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        v = float(value)
    else:
        text = str(value).strip().lower().split(";")[0].strip().replace(",", ".")
        if m := _RE_METRES.match(text):
            v = float(m.group(1))
        elif m := _RE_FEET.match(text):
            v = float(m.group(1)) * _FT_M
        elif m := _RE_FEET_INCHES.match(text):
            v = float(m.group(1)) * _FT_M + float(m.group(2)) * _FT_M / 12.0
        else:
            return None
    return v if math.isfinite(v) and v > 0 else None


def parse_levels(value: Any) -> float | None:
    """A positive number of storeys from ``building:levels`` (``"4"``, ``4.5``, ``"3;4"``)."""
    if value is None or isinstance(value, bool):
        return None
    text = str(value).strip().split(";")[0].strip().replace(",", ".")
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) and v > 0 else None


def enu_scale(lat0_deg: float) -> tuple[float, float]:
    """Metres per degree of longitude and of latitude at ``lat0_deg`` (WGS84 ellipsoid)."""
    phi = math.radians(lat0_deg)
    w = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
    n = _WGS84_A / math.sqrt(w)  # prime vertical radius of curvature
    m = _WGS84_A * (1.0 - _WGS84_E2) / w**1.5  # meridional radius of curvature
    return n * math.cos(phi) * math.pi / 180.0, m * math.pi / 180.0


def _features(data: Any) -> list[tuple[dict | None, dict]]:
    """(geometry, properties) pairs of a FeatureCollection, a Feature or a bare geometry."""
    if not isinstance(data, dict):
        raise ValueError("the top level is not a GeoJSON object")
    kind = data.get("type")
    if kind == "FeatureCollection":
        feats = data.get("features") or []
        return [
            (f.get("geometry"), f.get("properties") or {}) for f in feats if isinstance(f, dict)
        ]
    if kind == "Feature":
        return [(data.get("geometry"), data.get("properties") or {})]
    if kind == "GeometryCollection":
        return [(g, {}) for g in data.get("geometries") or []]
    if kind in ("Polygon", "MultiPolygon", "Point", "LineString", "MultiPoint", "MultiLineString"):
        return [(data, {})]
    raise ValueError(f"unknown GeoJSON type {kind!r}")


def _declares_metres(data: dict) -> bool:
    crs = data.get("crs")
    if isinstance(crs, str):
        return crs.strip().lower() in _METRE_CRS
    if isinstance(crs, dict):
        name = (crs.get("properties") or {}).get("name", "")
        return str(name).strip().lower() in _METRE_CRS
    return False


def _parts(geom: Any) -> tuple[list[Polygon], int, bool]:
    """Exterior-ring polygons of a (Multi)Polygon, holes dropped, repaired if invalid."""
    polys = list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]
    holes = sum(len(p.interiors) for p in polys)
    out: list[Polygon] = []
    repaired = False
    for p in polys:
        outer = Polygon(p.exterior)
        if not outer.is_valid:
            repaired = True
            fixed = shapely.make_valid(outer)
            out += [Polygon(g.exterior) for g in _polygons_in(fixed)]
        elif not outer.is_empty:
            out.append(outer)
    return out, holes, repaired


def _polygons_in(geom: Any) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    if hasattr(geom, "geoms"):
        return [p for g in geom.geoms for p in _polygons_in(g)]
    return []


class GeoJsonCity:
    """Prisms from GeoJSON footprints, projected, placed and cropped to the area."""

    class Params(PluginParams):
        path: str = Field(description="GeoJSON file (relative paths: to the scenario YAML)")
        default_height_m: float = Field(
            10.0, gt=0, description="height of a building without height or levels tags [m]"
        )
        storey_height_m: float = Field(3.0, gt=0, description="metres per building:levels [m]")
        origin: Literal["auto"] | tuple[float, float] = Field(
            "auto", description="'auto' (centre the bbox) or the [lon, lat] put at (0, 0)"
        )
        crop: bool = Field(True, description="clip footprints to the area (else drop outside)")
        min_area_m2: float = Field(1.0, ge=0, description="drop footprint parts smaller [m^2]")
        simplify_m: float = Field(0.05, ge=0, description="outline simplification tolerance [m]")
        crs: Literal["auto", "wgs84", "local-metres"] = Field(
            "auto",
            description="coordinate reading: wgs84 (lon/lat), local-metres, or auto (the file's "
            "crs member, else lon/lat unless a coordinate lies outside the lon/lat range)",
        )

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params
        self.ctx = ctx
        #: What was read and assumed, filled by :meth:`buildings`.
        self.report: dict[str, Any] = {}

    @classmethod
    def check_scenario(cls, params: Params, scenario: Any) -> None:
        """The file must exist, parse, leave at least one building in the area and enough
        free ground for the users."""
        city = cls(params)
        area_m = tuple(scenario.world.area_m)
        found = city.buildings(area_m)
        if not found:
            raise ValueError(
                f"{params.path}: no building footprint lies in the area "
                f"{scenario.world.area_m} m ({city.report.get('features', 0)} features read, "
                f"coordinates read as {city.report.get('crs')}: "
                f"{city.report.get('crs_reason', '')}; check 'origin', 'crs' and the coordinates)"
            )
        try:
            check_free_ground(found, area_m)
        except ValueError as exc:
            rep = city.report
            raise ValueError(
                f"{params.path}: {exc} (coordinates read as {rep['crs']}: {rep['crs_reason']})"
            ) from None

    def _load(self) -> dict:
        path = Path(self.params.path)
        if not path.is_file():
            raise ValueError(f"GeoJSON file not found: {path}")
        try:
            return json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not valid JSON: {exc}") from None

    def buildings(self, area_m: tuple[float, float]) -> list[Building]:
        """The buildings in ``[0, x_max] x [0, y_max]`` (metres); fills :attr:`report`."""
        p = self.params
        data = self._load()
        pairs = _features(data)
        rep: dict[str, Any] = dict.fromkeys(
            (
                "features", "skipped_non_polygon", "parts", "holes_dropped", "repaired",
                "height_from_tag", "height_from_levels", "height_default", "height_unparsable",
                "cropped", "dropped_outside", "dropped_small", "buildings",
            ),
            0,
        )  # fmt: skip
        rep["path"] = str(p.path)
        rep["features"] = len(pairs)
        rep["repaired_features"] = []  # feature indices (0-based) repaired with make_valid
        rep["unparsable_heights"] = []  # [feature index, the tag's value]

        # Parse geometries and heights first (still in source coordinates).
        raw: list[tuple[Polygon, float]] = []
        for index, (geom_json, props) in enumerate(pairs):
            if not geom_json or geom_json.get("type") not in ("Polygon", "MultiPolygon"):
                rep["skipped_non_polygon"] += 1
                continue
            try:
                geom = shape(geom_json)
            except (ValueError, TypeError, AttributeError, shapely.errors.GEOSException):
                rep["skipped_non_polygon"] += 1
                continue
            polys, holes, repaired = _parts(geom)
            rep["holes_dropped"] += holes
            rep["repaired"] += int(repaired)
            if repaired:
                rep["repaired_features"].append(index)
            if not polys:
                rep["skipped_non_polygon"] += 1
                continue
            height = self._height(props, rep, index)
            raw += [(poly, height) for poly in polys]
        rep["parts"] = len(raw)

        metres, rep["crs_reason"] = self._reading(data, [poly for poly, _ in raw])
        rep["crs"] = "local-metres" if metres else "wgs84-lonlat"
        polys = [poly for poly, _ in raw]
        polys = self._place(polys, metres, area_m, rep)

        area = box(0.0, 0.0, float(area_m[0]), float(area_m[1]))
        out: list[Building] = []
        for poly, (_, height) in zip(polys, raw):
            if p.simplify_m > 0:
                poly = poly.simplify(p.simplify_m, preserve_topology=True)
            if not poly.intersects(area) or poly.intersection(area).area <= 0:
                rep["dropped_outside"] += 1
                continue
            if area.contains(poly):
                kept = [poly]
            elif p.crop:
                rep["cropped"] += 1
                kept = _polygons_in(poly.intersection(area))
            else:
                rep["dropped_outside"] += 1
                continue
            for part in kept:
                part = Polygon(part.exterior)
                if part.area < max(p.min_area_m2, 1e-9) or not part.is_valid:
                    rep["dropped_small"] += 1
                    continue
                out.append(Building(footprint=shapely.normalize(part), height_m=height))
        rep["buildings"] = len(out)
        rep["assumptions"] = self._assumptions(rep)
        self.report = rep
        return out

    # -- helpers -------------------------------------------------------------------------
    def _reading(self, data: dict, polys: list[Polygon]) -> tuple[bool, str]:
        """``(metres?, why)``: how the coordinates are read, and the reason said in run.log."""
        outside = next(
            (
                (x, y)
                for poly in polys
                for x, y in poly.exterior.coords
                if not (-180 <= x <= 180 and -90 <= y <= 90)
            ),
            None,
        )
        forced = self.params.crs
        if forced == "local-metres":
            return True, "forced by the crs parameter (local-metres)"
        if forced == "wgs84":
            if outside is not None:
                raise ValueError(
                    f"{self.params.path}: crs is wgs84 but the coordinate ({outside[0]:g}, "
                    f"{outside[1]:g}) is outside the lon/lat range; use crs: local-metres"
                )
            return False, "forced by the crs parameter (wgs84)"
        if _declares_metres(data):
            return True, "the file's crs member declares local metres"
        if outside is not None:
            return True, (
                f"the coordinate ({outside[0]:g}, {outside[1]:g}) is outside the lon/lat range"
            )
        return False, (
            "no crs member and every coordinate lies within the lon/lat range (RFC 7946 "
            "default); set city.params.crs: local-metres if they are metres"
        )

    def _height(self, props: dict, rep: dict[str, Any], index: int) -> float:
        p = self.params
        tagged = [props.get(k) for k in ("height", "building:height") if props.get(k) is not None]
        for value in tagged:
            h = parse_length_m(value)
            if h is not None:
                rep["height_from_tag"] += 1
                return h
        if tagged:
            rep["height_unparsable"] += 1
            rep["unparsable_heights"].append([index, tagged[0]])
        levels = parse_levels(props.get("building:levels"))
        if levels is not None:
            rep["height_from_levels"] += 1
            return levels * p.storey_height_m
        rep["height_default"] += 1
        return p.default_height_m

    def _place(
        self, polys: list[Polygon], metres: bool, area_m: tuple[float, float], rep: dict
    ) -> list[Polygon]:
        """Project (lon/lat only) and translate into the area's frame."""
        if not polys:
            return []
        x0, y0, x1, y1 = shapely.total_bounds(polys)
        if self.params.origin == "auto":
            ref = ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
        else:
            ref = (float(self.params.origin[0]), float(self.params.origin[1]))
        if metres:
            sx = sy = 1.0
        else:
            sx, sy = enu_scale(ref[1])
            rep["origin_lonlat"] = list(ref)
            rep["metres_per_degree"] = [sx, sy]

        def to_local(coords: Any) -> Any:
            out = coords.copy()
            out[:, 0] = (coords[:, 0] - ref[0]) * sx
            out[:, 1] = (coords[:, 1] - ref[1]) * sy
            return out

        local = [shapely.transform(poly, to_local) for poly in polys]
        if self.params.origin == "auto":
            # The reference is the bbox centre: move it to the area's centre.
            dx, dy = float(area_m[0]) / 2.0, float(area_m[1]) / 2.0
        else:
            dx = dy = 0.0
        shift = np.array([dx, dy])
        local = [shapely.transform(poly, lambda c: c + shift) for poly in local]
        bx0, by0, bx1, by1 = shapely.total_bounds(local)
        rep["extent_m"] = [float(bx1 - bx0), float(by1 - by0)]
        rep["translation_m"] = [dx, dy]
        return local

    def _assumptions(self, rep: dict[str, Any]) -> list[str]:
        p = self.params
        lines = [
            f"coordinates read as {rep['crs']}"
            + (
                " (local ENU tangent plane about origin_lonlat)"
                if rep["crs"] != "local-metres"
                else ""
            )
            + f": {rep['crs_reason']}",
            f"{rep['height_from_tag']} heights from tags, {rep['height_from_levels']} from "
            f"building:levels x {p.storey_height_m} m, {rep['height_default']} defaulted to "
            f"{p.default_height_m} m ({rep['height_unparsable']} tags unparsable)",
        ]
        if rep["unparsable_heights"]:
            listed = ", ".join(
                f"feature {i}: {v!r}" for i, v in rep["unparsable_heights"][:_LISTED]
            )
            more = len(rep["unparsable_heights"]) - _LISTED
            lines.append(
                f"{rep['height_unparsable']} unparsable height tags ({listed}"
                + (f", {more} more" if more > 0 else "")
                + ") fell back to building:levels or the default height"
            )
        if rep["holes_dropped"]:
            lines.append(f"{rep['holes_dropped']} holes (courtyards) filled")
        if rep["repaired"]:
            listed = ", ".join(str(i) for i in rep["repaired_features"][:_LISTED])
            more = len(rep["repaired_features"]) - _LISTED
            lines.append(
                f"{rep['repaired']} invalid (e.g. self-intersecting) footprints repaired with "
                f"make_valid (features {listed}" + (f", {more} more" if more > 0 else "") + ")"
            )
        if rep["cropped"] or rep["dropped_outside"]:
            lines.append(
                f"{rep['cropped']} footprints clipped to the area, {rep['dropped_outside']} "
                "outside it dropped"
            )
        if rep["dropped_small"]:
            lines.append(f"{rep['dropped_small']} parts under {p.min_area_m2} m^2 dropped")
        if rep["skipped_non_polygon"]:
            lines.append(f"{rep['skipped_non_polygon']} non-polygon features skipped")
        return lines
