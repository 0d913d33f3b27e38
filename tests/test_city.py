"""City sources (explicit, ITU-R P.1410 grid, GeoJSON) and the city tensors' point/segment tests."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import shapely
import torch
import yaml
from pydantic import ValidationError
from shapely.geometry import Point, Polygon, box
from shapely.ops import unary_union

from aeronet.city.explicit import ExplicitCity
from aeronet.city.geojson import GeoJsonCity, enu_scale, parse_length_m, parse_levels
from aeronet.city.geometry import CityGeometry, convex_pieces
from aeronet.city.itu_p1410 import ItuP1410City
from aeronet.interfaces import Building
from aeronet.testing import check_city

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "scenarios" / "data" / "city_block.geojson"


def scenario_with_area(x: float, y: float) -> SimpleNamespace:
    return SimpleNamespace(world=SimpleNamespace(area_m=(x, y)))


# ----------------------------------------------------------------------------------------
# ITU-R P.1410 grid
# ----------------------------------------------------------------------------------------
def test_p1410_paper_grid() -> None:
    city = ItuP1410City(ItuP1410City.Params(alpha=0.3, beta=500, gamma_m=15, seed=7))
    assert city.width_m == pytest.approx(1000 * math.sqrt(0.3 / 500))  # 24.49 m
    assert city.street_m == pytest.approx(1000 / math.sqrt(500) - city.width_m)  # 20.23 m
    bs = city.buildings((300.0, 300.0))
    assert len(bs) == 49  # 7 x 7: n = floor((L + S) / (W + S))
    x0, y0, x1, y1 = shapely.total_bounds([b.footprint for b in bs])
    assert x0 == pytest.approx(300 - x1) and y0 == pytest.approx(300 - y1)  # centred
    assert x0 >= 0 and x1 <= 300
    for b in bs:
        fx0, fy0, fx1, fy1 = b.footprint.bounds
        assert fx1 - fx0 == pytest.approx(city.width_m) and fy1 - fy0 == pytest.approx(city.width_m)
    # neighbours are one pitch apart, i.e. separated by a street of width S
    xs = sorted({round(b.footprint.bounds[0], 9) for b in bs})
    assert np.diff(xs) == pytest.approx(city.width_m + city.street_m)


def test_p1410_seeded_and_statistics() -> None:
    p = ItuP1410City.Params(alpha=0.3, beta=500, gamma_m=15, seed=3, min_height_m=0.0)
    area = (3000.0, 3000.0)
    a, b = ItuP1410City(p).buildings(area), ItuP1410City(p).buildings(area)
    assert [x.height_m for x in a] == [x.height_m for x in b]
    other = ItuP1410City(p.model_copy(update={"seed": 4})).buildings(area)
    assert [x.height_m for x in other] != [x.height_m for x in a]
    h = np.array([x.height_m for x in a])
    assert len(h) == 67 * 67
    assert h.mean() == pytest.approx(15 * math.sqrt(math.pi / 2), rel=0.03)  # Rayleigh mean
    assert (h**2).mean() == pytest.approx(2 * 15**2, rel=0.05)
    # density and built-up ratio of a large area approach beta and alpha
    assert len(a) / 9.0 == pytest.approx(500, rel=0.05)
    assert sum(x.footprint.area for x in a) / 9e6 == pytest.approx(0.3, rel=0.05)


def test_p1410_height_clip_and_errors() -> None:
    p = ItuP1410City.Params(seed=1, min_height_m=10.0, max_height_m=20.0)
    h = [b.height_m for b in ItuP1410City(p).buildings((300.0, 300.0))]
    assert min(h) >= 10.0 and max(h) <= 20.0
    with pytest.raises(ValidationError):
        ItuP1410City.Params(alpha=1.0)
    with pytest.raises(ValidationError):
        ItuP1410City.Params(min_height_m=10.0, max_height_m=5.0)
    with pytest.raises(ValueError, match="does not fit"):
        ItuP1410City.check_scenario(ItuP1410City.Params(), scenario_with_area(20.0, 300.0))
    check_city(ItuP1410City, {"seed": 7})


# ----------------------------------------------------------------------------------------
# Explicit
# ----------------------------------------------------------------------------------------
L_SHAPE = [[100, 100], [160, 100], [160, 120], [120, 120], [120, 160], [100, 160]]


def test_explicit_buildings() -> None:
    p = ExplicitCity.Params.model_validate(
        {
            "buildings": [
                {"rect": [20, 20, 60, 50], "height_m": 30},
                {"footprint": L_SHAPE, "height_m": 45},
                {"footprint": [*L_SHAPE[::-1], L_SHAPE[-1]], "height_m": 5},  # cw, closed
            ]
        }
    )
    bs = ExplicitCity(p).buildings((300.0, 300.0))
    assert [b.height_m for b in bs] == [30, 45, 5]
    assert bs[0].footprint.area == pytest.approx(1200)
    assert bs[1].footprint.area == pytest.approx(60 * 20 + 20 * 40)
    assert bs[2].footprint.equals(bs[1].footprint)
    check_city(ExplicitCity, p)


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (
            {"rect": [0, 0, 1, 1], "footprint": [[0, 0], [1, 0], [0, 1]], "height_m": 1},
            "exactly one",
        ),
        ({"height_m": 1}, "exactly one"),
        ({"rect": [5, 0, 1, 1], "height_m": 1}, "xmin < xmax"),
        ({"footprint": [[0, 0], [1, 0]], "height_m": 1}, ">= 3"),
        ({"footprint": [[0, 0], [1, 1], [2, 2]], "height_m": 1}, "collinear"),
        ({"footprint": [[0, 0], [3, 0], [3, 3], [1, -1]], "height_m": 1}, "not a simple polygon"),
        ({"rect": [0, 0, 1, 1], "height_m": 0}, "greater than 0"),
        ({"rect": [0, 0, 1, 1], "height_m": 1, "colour": "red"}, "Extra inputs"),
    ],
)
def test_explicit_validation(spec: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        ExplicitCity.Params.model_validate({"buildings": [spec]})


def test_explicit_outside_area_names_building_and_area() -> None:
    p = ExplicitCity.Params.model_validate(
        {
            "buildings": [
                {"rect": [0, 0, 10, 10], "height_m": 5},
                {"rect": [290, 0, 310, 10], "height_m": 5},
            ]
        }
    )
    with pytest.raises(
        ValueError, match=r"buildings\[1\].*not inside the area \[0, 300\] x \[0, 300\]"
    ):
        ExplicitCity.check_scenario(p, scenario_with_area(300.0, 300.0))
    ExplicitCity.check_scenario(p, scenario_with_area(310.0, 300.0))  # flush with the edge: fine
    with pytest.raises(ValueError, match=r"buildings\[1\]"):
        ExplicitCity(p).buildings((300.0, 300.0))


# ----------------------------------------------------------------------------------------
# GeoJSON
# ----------------------------------------------------------------------------------------
def write(tmp_path: Path, features: list[dict], **top: object) -> str:
    path = tmp_path / "city.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", **top, "features": features}))
    return str(path)


def feature(coords: list, props: dict | None = None, kind: str = "Polygon") -> dict:
    return {
        "type": "Feature",
        "properties": props or {},
        "geometry": {"type": kind, "coordinates": coords},
    }


def lonlat_rect(lon0: float, lat0: float, dlon: float, dlat: float) -> list:
    ring = [
        [lon0, lat0],
        [lon0 + dlon, lat0],
        [lon0 + dlon, lat0 + dlat],
        [lon0, lat0 + dlat],
        [lon0, lat0],
    ]
    return [ring]


@pytest.mark.parametrize(
    ("value", "metres"),
    [
        (12, 12.0),
        ("12", 12.0),
        ("12.5", 12.5),
        ("12 m", 12.0),
        ("12.5m", 12.5),
        (" 7 metres", 7.0),
        ("12,5", 12.5),
        ("40ft", 12.192),
        ("40 ft", 12.192),
        ("40'", 12.192),
        ("20'6\"", 6.2484),
        ("15;18", 15.0),
        ("abc", None),
        ("-5", None),
        ("0", None),
        (None, None),
        (True, None),
    ],
)
def test_parse_length(value: object, metres: float | None) -> None:
    got = parse_length_m(value)
    assert got == (None if metres is None else pytest.approx(metres))


def test_parse_levels() -> None:
    assert parse_levels("4") == 4 and parse_levels(4.5) == 4.5 and parse_levels("3;4") == 3
    assert parse_levels("many") is None and parse_levels("0") is None and parse_levels(None) is None


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """(longitude, latitude) metres per degree on WGS84 from the standard Fourier series
    (e.g. the NGA/"Length of a degree" tables; accurate to ~1 cm per degree), independent of
    the radii-of-curvature formulas the projection uses."""
    phi = math.radians(lat_deg)
    lat = 111_132.92 - 559.82 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    lat -= 0.0023 * math.cos(6 * phi)
    lon = 111_412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi) + 0.118 * math.cos(5 * phi)
    return lon, lat


@pytest.mark.parametrize(
    ("lat_deg", "published"),
    # Published WGS84 lengths of one degree (longitude, latitude) [m].
    [
        (0.0, (111_319.49, 110_574.27)),
        (45.0, (78_846.81, 111_131.75)),
        (60.0, (55_799.98, 111_412.24)),
    ],
)
def test_geojson_projection_scale_pinned(tmp_path: Path, lat_deg: float, published) -> None:
    """A 0.002 x 0.002 degree footprint at ``lat_deg`` projects to the WGS84 metres per degree
    within 1e-5 relative (swapped radii, a sphere or a wrong latitude would be 1e-3 off)."""
    lon_m, lat_m = metres_per_degree(lat_deg)
    assert lon_m == pytest.approx(published[0], rel=1e-6)
    assert lat_m == pytest.approx(published[1], rel=1e-6)
    path = write(tmp_path, [feature(lonlat_rect(7.0, lat_deg, 0.002, 0.002), {"height": 20})])
    city = GeoJsonCity(GeoJsonCity.Params(path=path, origin=(7.0, lat_deg)))
    (b,) = city.buildings((1000.0, 1000.0))
    x0, y0, x1, y1 = b.footprint.bounds
    assert (x0, y0) == (pytest.approx(0.0, abs=1e-6), pytest.approx(0.0, abs=1e-6))
    assert x1 - x0 == pytest.approx(0.002 * lon_m, rel=1e-5)
    assert y1 - y0 == pytest.approx(0.002 * lat_m, rel=1e-5)
    assert city.report["crs"] == "wgs84-lonlat"
    sx, sy = city.report["metres_per_degree"]
    assert sx == pytest.approx(lon_m, rel=1e-5) and sy == pytest.approx(lat_m, rel=1e-5)


def test_geojson_heights_multipolygon_concave_holes(tmp_path: Path) -> None:
    d = 0.0001  # ~7.9 m of longitude, ~11 m of latitude at 45 N
    lshape = [
        [
            [7.0, 45.0],
            [7 + 3 * d, 45.0],
            [7 + 3 * d, 45 + d],
            [7 + d, 45 + d],
            [7 + d, 45 + 3 * d],
            [7.0, 45 + 3 * d],
            [7.0, 45.0],
        ]
    ]
    courtyard = [[7.001 + d, 45 + d], [7.001 + d, 45 + 2 * d], [7.001 + 2 * d, 45 + 2 * d]]
    holed = [
        *lonlat_rect(7.001, 45.0, 3 * d, 3 * d),
        [*courtyard, [7.001 + 2 * d, 45 + d], courtyard[0]],
    ]
    multi = [lonlat_rect(7.0, 45.001, d, d), lonlat_rect(7.0005, 45.001, d, d)]
    feats = [
        feature(lshape, {"height": "12 m"}),
        feature(holed, {"building:levels": "4"}),
        feature(multi, {"height": "40 ft"}, kind="MultiPolygon"),
        feature(lonlat_rect(7.0015, 45.0005, d, d), {"height": "tall", "building:levels": 2}),
        feature(lonlat_rect(7.002, 45.001, d, d), {"building": "yes"}),
        {
            "type": "Feature",
            "properties": {"amenity": "cafe"},
            "geometry": {"type": "Point", "coordinates": [7.0, 45.0]},
        },
    ]
    city = GeoJsonCity(
        GeoJsonCity.Params(path=write(tmp_path, feats), default_height_m=7.0, storey_height_m=3.5)
    )
    bs = city.buildings((400.0, 400.0))
    assert [b.height_m for b in bs] == pytest.approx([12.0, 14.0, 12.192, 12.192, 7.0, 7.0])
    sx, sy = enu_scale(city.report["origin_lonlat"][1])
    cell = (d * sx) * (d * sy)
    assert bs[0].footprint.area == pytest.approx(5 * cell, rel=1e-6)  # concave L kept
    assert not bs[0].footprint.equals(bs[0].footprint.convex_hull)
    assert bs[1].footprint.area == pytest.approx(9 * cell, rel=1e-6)  # courtyard filled
    assert len(bs[1].footprint.interiors) == 0
    rep = city.report
    assert rep["features"] == 6 and rep["skipped_non_polygon"] == 1 and rep["parts"] == 6
    assert rep["height_from_tag"] == 2 and rep["height_from_levels"] == 2
    assert rep["height_default"] == 1 and rep["height_unparsable"] == 1
    assert rep["holes_dropped"] == 1 and rep["buildings"] == 6
    assert any("defaulted to 7.0 m" in line for line in rep["assumptions"])
    # auto origin: the footprints' bbox is centred in the area
    x0, y0, x1, y1 = shapely.total_bounds([b.footprint for b in bs])
    assert (x0 + x1) / 2 == pytest.approx(200.0) and (y0 + y1) / 2 == pytest.approx(200.0)


def test_geojson_metres_crop_repair(tmp_path: Path) -> None:
    feats = [
        feature(
            [[[-10, 10], [20, 10], [20, 30], [-10, 30], [-10, 10]]], {"height": 9}
        ),  # straddles x=0
        feature([[[50, 50], [70, 50], [70, 70], [50, 70], [50, 50]]], {"height": 9}),
        feature([[[80, 80], [100, 100], [100, 80], [80, 100], [80, 80]]], {"height": 9}),  # bowtie
        feature([[[500, 500], [510, 500], [510, 510], [500, 500]]], {"height": 9}),  # far outside
    ]
    path = write(tmp_path, feats, crs="local-metres")
    city = GeoJsonCity(GeoJsonCity.Params(path=path, origin=(0.0, 0.0)))
    bs = city.buildings((200.0, 200.0))
    assert city.report["crs"] == "local-metres"
    assert bs[0].footprint.bounds == pytest.approx((0.0, 10.0, 20.0, 30.0))  # cropped
    assert bs[1].footprint.bounds == pytest.approx((50.0, 50.0, 70.0, 70.0))  # as is
    assert len(bs) == 4  # the bowtie is repaired into two triangles
    assert city.report["cropped"] == 1 and city.report["repaired"] == 1
    assert city.report["dropped_outside"] == 1
    nocrop = GeoJsonCity(GeoJsonCity.Params(path=path, origin=(0.0, 0.0), crop=False))
    assert len(nocrop.buildings((200.0, 200.0))) == 3
    assert nocrop.report["dropped_outside"] == 2
    # coordinates outside the lon/lat range are metres even without a crs member
    path2 = write(
        tmp_path, [feature([[[300, 300], [320, 300], [320, 320], [300, 300]]], {"height": 5})]
    )
    c2 = GeoJsonCity(GeoJsonCity.Params(path=path2))
    (b,) = c2.buildings((100.0, 100.0))
    assert c2.report["crs"] == "local-metres" and b.footprint.area == pytest.approx(200.0)


def test_geojson_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not found"):
        GeoJsonCity.check_scenario(
            GeoJsonCity.Params(path=str(tmp_path / "nope.geojson")), scenario_with_area(1, 1)
        )
    bad = tmp_path / "bad.geojson"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        GeoJsonCity(GeoJsonCity.Params(path=str(bad))).buildings((1.0, 1.0))
    far = GeoJsonCity.Params(path=str(EXAMPLE), origin=(0.0, 0.0))  # puts the block in the ocean
    with pytest.raises(ValueError, match="no building footprint lies in the area"):
        GeoJsonCity.check_scenario(far, scenario_with_area(300.0, 300.0))


def test_geojson_example_and_scenario() -> None:
    raw = yaml.safe_load((ROOT / "scenarios" / "geojson_city.yaml").read_text())
    paper = yaml.safe_load((ROOT / "scenarios" / "paper.yaml").read_text())
    # the same world as paper.yaml but for the city (the paper's figure studies stay there)
    for key in (
        "seed",
        "device",
        "dtype",
        "world",
        "users",
        "uav",
        "channel",
        "allocation",
        "reward",
    ):
        assert raw[key] == paper[key], key
    assert raw["city"]["name"] == "geojson" and "studies" not in raw
    params = dict(
        raw["city"]["params"], path=str(ROOT / "scenarios" / raw["city"]["params"]["path"])
    )
    p = GeoJsonCity.Params.model_validate(params)
    city = GeoJsonCity(p)
    bs = city.buildings(tuple(raw["world"]["area_m"]))
    rep = city.report
    assert 15 <= len(bs) <= 30
    assert (
        rep["height_from_tag"] > 0 and rep["height_from_levels"] > 0 and rep["height_default"] > 0
    )
    assert rep["cropped"] > 0 and rep["holes_dropped"] == 1 and rep["skipped_non_polygon"] == 1
    geo = CityGeometry.from_buildings(bs)
    assert geo.num_pieces > len(bs)  # concave footprints are split
    check_city(GeoJsonCity, p)


def test_to_geojson_round_trip(tmp_path: Path) -> None:
    bs = ItuP1410City(ItuP1410City.Params(seed=2)).buildings((300.0, 300.0))
    path = tmp_path / "rt.geojson"
    path.write_text(json.dumps(CityGeometry.from_buildings(bs).to_geojson()))
    # the export carries height_m, which GeoJsonCity does not read: heights default
    back = GeoJsonCity(GeoJsonCity.Params(path=str(path), origin=(0.0, 0.0))).buildings(
        (300.0, 300.0)
    )
    assert len(back) == len(bs)
    assert all(a.footprint.equals(b.footprint) for a, b in zip(bs, back))


# ----------------------------------------------------------------------------------------
# Convex decomposition and the point / segment queries against shapely
# ----------------------------------------------------------------------------------------
SHAPES = {
    "L": Polygon(L_SHAPE),
    "U": Polygon([(0, 0), (9, 0), (9, 9), (6, 9), (6, 3), (3, 3), (3, 9), (0, 9)]),
    "plus": Polygon(
        [
            (3, 0),
            (6, 0),
            (6, 3),
            (9, 3),
            (9, 6),
            (6, 6),
            (6, 9),
            (3, 9),
            (3, 6),
            (0, 6),
            (0, 3),
            (3, 3),
        ]
    ),
    "arrow": Polygon([(0, 0), (10, 0), (5, 4), (10, 8), (0, 8)]),
    "star": Polygon([(0, 0), (2, 1), (4, 0), (3, 2), (4, 4), (2, 3), (0, 4), (1, 2)]),
    "rotated": Polygon([(0, 0), (4, 3), (1, 7), (-3, 4)]),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_convex_pieces_tile_the_polygon(name: str) -> None:
    poly = SHAPES[name]
    pieces = [Polygon(p) for p in convex_pieces(poly)]
    assert all(
        p.is_valid and p.area > 0 and p.convex_hull.area == pytest.approx(p.area) for p in pieces
    )
    assert sum(p.area for p in pieces) == pytest.approx(poly.area)  # no overlap
    assert unary_union(pieces).symmetric_difference(poly).area == pytest.approx(0.0, abs=1e-9)
    if name in ("L", "U", "plus"):  # rectilinear: axis-aligned rectangles only
        assert all(p.area == pytest.approx(box(*p.bounds).area) for p in pieces)


def mixed_city() -> list[Building]:
    return [
        Building(box(20, 20, 60, 50), 30.0),
        Building(Polygon(L_SHAPE), 45.0),
        Building(Polygon([(200, 20), (260, 40), (230, 90)]), 20.0),
        Building(Polygon([(180, 150), (280, 150), (230, 190), (280, 240), (180, 240)]), 60.0),
        Building(Polygon([(40, 200), (70, 180), (95, 215), (65, 235)]), 110.0),
    ]


def test_contains_and_segment_blocked_match_shapely() -> None:
    bs = mixed_city()
    geo = CityGeometry.from_buildings(bs, dtype=torch.float64)
    gen = np.random.default_rng(0)
    pts = gen.uniform(0, 300, (3, 700, 2))
    inside = np.array([[any(b.footprint.covers(Point(p)) for b in bs) for p in row] for row in pts])
    assert torch.equal(geo.contains(torch.as_tensor(pts)), torch.as_tensor(inside))
    a = gen.uniform(0, 300, (2, 600, 2))
    b = a + gen.normal(0, 40, a.shape)
    for min_h in (-math.inf, 40.0, 200.0):
        tall = [x.footprint for x in bs if x.height_m >= min_h]
        lines = shapely.linestrings(np.stack([a, b], axis=-2).reshape(-1, 2, 2))
        want = np.zeros(lines.shape, bool)
        for fp in tall:
            want |= shapely.intersects(lines, fp)
        got = geo.segment_blocked(torch.as_tensor(a), torch.as_tensor(b), min_h)
        assert torch.equal(got.reshape(-1), torch.as_tensor(want)), min_h
    # degenerate segments are points; float32 agrees away from the walls
    p = torch.tensor([[[40.0, 35.0], [5.0, 5.0]]])
    assert geo.segment_blocked(p, p).tolist() == [[True, False]]
    g32 = CityGeometry.from_buildings(bs)
    assert torch.equal(
        g32.contains(torch.as_tensor(pts, dtype=torch.float32)), torch.as_tensor(inside)
    )


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("city_name", ["mixed", "grid"])
@pytest.mark.parametrize("grow", [True, False])
def test_segment_index_equals_full_query(
    dtype: torch.dtype, city_name: str, grow: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Short segments (movers' steps) answered from the nearest-piece index
    (aeronet.city.segment_index) equal the full query: along walls, at corners, outside the
    index's grid, long ones that fall back, zero-length ones; and shapely agrees. Without
    ``grow`` the index keeps one column (the most segments fall back)."""
    import aeronet.city.segment_index as segment_index

    if not grow:
        monkeypatch.setattr(segment_index, "_GROW_ABOVE", 2.0)
        monkeypatch.setattr(segment_index, "_SHRINK_BELOW", 2.0)
    if city_name == "mixed":
        bs = mixed_city()
    else:
        bs = [
            Building(box(10 + 45 * i, 10 + 45 * j, 35 + 45 * i, 35 + 45 * j), 5.0 + i + j)
            for i in range(6)
            for j in range(6)
        ]
    geo = CityGeometry.from_buildings(bs, dtype=dtype)
    gen = np.random.default_rng(4)
    n = 6000
    a = gen.uniform(-60, 360, (n, 2))
    corners = np.array([[x, y] for b in bs for x, y in b.footprint.exterior.coords])
    a[:2000] = corners[gen.integers(0, len(corners), 2000)] + gen.normal(0, 1.5, (2000, 2))
    step = gen.normal(0, 1.5, (n, 2)) * gen.choice([1.0, 1.0, 1.0, 10.0, 0.0], (n, 1))
    b = a + step
    for min_h in (-math.inf, 9.0):
        ps = geo._pieces(min_h)
        if not grow:
            geo._segment_index(ps).columns = 1
        at, bt = torch.as_tensor(a, dtype=dtype), torch.as_tensor(b, dtype=dtype)
        want = geo._blocked(ps, at, bt, False)
        got = geo.segment_blocked(at[None], bt[None], min_h)[0]
        assert torch.equal(got, want), min_h
        assert 0.05 < float(want.double().mean()) < 0.95
        if dtype == torch.float64:
            tall = [x.footprint for x in bs if x.height_m >= min_h]
            lines = shapely.linestrings(np.stack([a, b], axis=1))
            ref = np.zeros(n, bool)
            for fp in tall:
                ref |= shapely.intersects(lines, fp)
            assert np.array_equal(got.numpy(), ref)
