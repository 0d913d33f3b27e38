"""Bad input fails with one line (exit 2) or a counted notice in run.log and report.md (issue 12).

Each case writes a small scenario (defaults everywhere but the city) and runs the real CLI or
the pipeline with training, evaluation and studies off, so nothing here trains.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from aeronet.city.explicit import ExplicitCity
from aeronet.city.free_ground import MIN_FREE_SHARE, check_free_ground, free_ground_m2
from aeronet.city.geojson import GeoJsonCity
from aeronet.city.itu_p1410 import ItuP1410City
from aeronet.config import load_scenario
from aeronet.errors import ConfigError
from aeronet.experiments.pipeline import RunOptions, run
from aeronet.interfaces import Building
from aeronet.run import main

AREA = 100.0


def square(x0: float, y0: float, side: float) -> list:
    return [[[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side], [x0, y0]]]


def feature(coords: list, props: dict | None = None) -> dict:
    return {
        "type": "Feature",
        "properties": props or {},
        "geometry": {"type": "Polygon", "coordinates": coords},
    }


def city_scenario(
    tmp_path: Path, features: list[dict], crs_member: str | None = None, **params
) -> Path:
    """A scenario YAML over a GeoJSON city of ``features`` (``params``: the plugin's)."""
    data: dict = {"type": "FeatureCollection", "features": features}
    if crs_member:
        data["crs"] = crs_member
    (tmp_path / "city.geojson").write_text(json.dumps(data))
    scenario = {
        "name": "bad_input",
        "world": {"area_m": [AREA, AREA], "horizon_slots": 4},
        "city": {"name": "geojson", "params": {"path": "city.geojson", **params}},
    }
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(scenario))
    return path


def cli_error(args: list[str], tmp_path: Path, capsys) -> str:
    """Run the CLI, assert exit 2 with one ``aeronet: error:`` line, return that line."""
    out = tmp_path / "run"
    rc = main([*args, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("aeronet: error:") and "Traceback" not in err
    assert not (out / "run.json").exists()  # failed before anything that looks like a run
    return err


def city_only_run(scenario_path: Path, tmp_path: Path) -> tuple[str, str]:
    """The pipeline with no training, evaluation or studies: ``(run.log, report.md)``."""
    out = tmp_path / "run"
    run(
        load_scenario(scenario_path),
        RunOptions(out_dir=out, evaluate=False, studies=[], echo=False),
    )
    return (out / "run.log").read_text(), (out / "report.md").read_text()


# ----------------------------------------------------------------------------------------
# Buildings that cover the whole area
# ----------------------------------------------------------------------------------------
def test_city_covering_the_area_fails_before_training(tmp_path: Path, capsys) -> None:
    path = city_scenario(tmp_path, [feature(square(-10, -10, 120))], crs_member="local-metres")
    err = cli_error([str(path)], tmp_path, capsys)
    assert "only 0.0 m^2 (0.00%) of free ground is left" in err
    assert "city.params" in err and "100.0%" in err


def test_free_ground_floor_for_every_builtin_city() -> None:
    area = (AREA, AREA)
    scenario = SimpleNamespace(world=SimpleNamespace(area_m=area))
    # 96 x 100 m covered: 4 % free, under the floor; 94 x 100 m: 6 % free, enough
    tight = ExplicitCity.Params(buildings=[{"rect": [0, 0, 96, 100], "height_m": 5}])
    with pytest.raises(ValueError, match=r"only 400\.0 m\^2 \(4\.00%\) of free ground"):
        ExplicitCity.check_scenario(tight, scenario)
    ok = ExplicitCity.Params(buildings=[{"rect": [0, 0, 94, 100], "height_m": 5}])
    ExplicitCity.check_scenario(ok, scenario)
    with pytest.raises(ValueError, match=r"free ground.*alpha=0.99"):
        ItuP1410City.check_scenario(ItuP1410City.Params(alpha=0.99, beta=100), scenario)
    # overlapping footprints are counted once
    from shapely.geometry import box

    two = [Building(box(0, 0, 60, 100), 5.0), Building(box(30, 0, 90, 100), 5.0)]
    assert free_ground_m2(two, area) == pytest.approx(1000.0)
    check_free_ground(two, area)
    assert MIN_FREE_SHARE * AREA * AREA < 1000.0


# ----------------------------------------------------------------------------------------
# A self-intersecting (bow-tie) footprint: repaired, counted, named
# ----------------------------------------------------------------------------------------
def test_bowtie_is_repaired_and_reported(tmp_path: Path) -> None:
    bowtie = [[[20, 20], [40, 40], [40, 20], [20, 40], [20, 20]]]
    feats = [feature(square(60, 60, 10), {"height": 8}), feature(bowtie, {"height": 8})]
    path = city_scenario(tmp_path, feats, crs_member="local-metres", origin=[0.0, 0.0])
    city = GeoJsonCity(load_scenario(path).params_of(load_scenario(path).city, "city"))
    buildings = city.buildings((AREA, AREA))
    assert len(buildings) == 3  # the square and the bow-tie's two triangles
    assert city.report["repaired"] == 1 and city.report["repaired_features"] == [1]
    note = "1 invalid (e.g. self-intersecting) footprints repaired with make_valid (features 1)"
    log, report = city_only_run(path, tmp_path)
    assert f"city: {note}" in log
    assert f"- {note}" in report


# ----------------------------------------------------------------------------------------
# A non-numeric height: the default, said in run.log and report.md
# ----------------------------------------------------------------------------------------
def test_unparsable_height_is_defaulted_and_said(tmp_path: Path) -> None:
    feats = [feature(square(10, 10, 20), {"height": "tall"}), feature(square(50, 50, 20))]
    path = city_scenario(tmp_path, feats, crs_member="local-metres", origin=[0.0, 0.0])
    log, report = city_only_run(path, tmp_path)
    counts = "0 heights from tags, 0 from building:levels x 3.0 m, 2 defaulted to 10.0 m"
    named = "1 unparsable height tags (feature 0: 'tall') fell back"
    for text, prefix in ((log, "city: "), (report, "- ")):
        assert f"{prefix}{counts} (1 tags unparsable)" in text
        assert f"{prefix}{named}" in text


# ----------------------------------------------------------------------------------------
# An empty scenario file
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("text", ["", "\n# only a comment\n"])
def test_empty_scenario_is_an_error(text: str, tmp_path: Path, capsys) -> None:
    path = tmp_path / "empty.yaml"
    path.write_text(text)
    err = cli_error([str(path)], tmp_path, capsys)
    assert "empty scenario" in err and "{}" in err


def test_explicit_empty_mapping_means_every_default(tmp_path: Path) -> None:
    path = tmp_path / "defaults.yaml"
    path.write_text("{}\n")
    assert load_scenario(path).to_dict() == load_scenario({}).to_dict()
    path.write_text("")
    with pytest.raises(ConfigError, match="empty scenario"):
        load_scenario(path)


# ----------------------------------------------------------------------------------------
# Coordinates in degrees or metres: the reading is said, and the crs parameter forces it
# ----------------------------------------------------------------------------------------
def test_metres_inside_lonlat_ranges_need_crs(tmp_path: Path, capsys) -> None:
    feats = [feature(square(10, 10, 20), {"height": 12})]  # metres, but within lon/lat ranges
    auto = city_scenario(tmp_path, feats)  # no crs member: read as degrees, ~2000 km wide
    err = cli_error([str(auto)], tmp_path, capsys)
    assert "coordinates read as wgs84-lonlat" in err and "crs: local-metres" in err

    forced = city_scenario(tmp_path, feats, origin=[0.0, 0.0], crs="local-metres")
    log, _ = city_only_run(forced, tmp_path / "forced")
    assert "city: coordinates read as local-metres: forced by the crs parameter" in log
    assert "city: 1 buildings" in log


def test_lonlat_reading_is_said_and_can_be_forced(tmp_path: Path) -> None:
    d = 0.0002  # ~16 m x 22 m at 45 N
    ring = [[[7.0, 45.0], [7.0 + d, 45.0], [7.0 + d, 45.0 + d], [7.0, 45.0 + d], [7.0, 45.0]]]
    path = city_scenario(tmp_path, [feature(ring, {"height": 9})])
    log, _ = city_only_run(path, tmp_path)
    assert "city: coordinates read as wgs84-lonlat (local ENU" in log
    assert "every coordinate lies within the lon/lat range" in log
    # a file that declares metres is still read as lon/lat when the parameter says so
    city_scenario(tmp_path, [feature(ring, {"height": 9})], crs_member="local-metres")
    params = GeoJsonCity.Params(path=str(tmp_path / "city.geojson"), crs="wgs84")
    city = GeoJsonCity(params)
    assert len(city.buildings((AREA, AREA))) == 1
    assert city.report["crs"] == "wgs84-lonlat" and "forced" in city.report["crs_reason"]
    # and lon/lat forced on metres outside the range is a clear error
    (tmp_path / "m.geojson").write_text(
        json.dumps({"type": "FeatureCollection", "features": [feature(square(300, 300, 10))]})
    )
    with pytest.raises(ValueError, match=r"crs is wgs84 but the coordinate \(300, 300\)"):
        GeoJsonCity(GeoJsonCity.Params(path=str(tmp_path / "m.geojson"), crs="wgs84")).buildings(
            (AREA, AREA)
        )
