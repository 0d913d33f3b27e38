"""Geometric LoS against an independent shapely computation, hand-made cases, statistical LoS."""

from __future__ import annotations

import math
import os
import warnings

import numpy as np
import pytest
import shapely
import torch
from pydantic import ValidationError
from shapely.geometry import Polygon, box

from aeronet.channel.los_geometric import GeometricLoS
from aeronet.channel.los_statistical import AL_HOURANI_AB, AlHouraniLoS, AlwaysLoS, ItuP1410LoS
from aeronet.city.geometry import CityGeometry
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, Building, UserLayout, WorldSpec
from aeronet.testing import check_los

ARROW = [(200, 200), (300, 200), (250, 240), (300, 280), (200, 280)]  # concave, not rectilinear
L_SHAPE = [(100, 100), (160, 100), (160, 120), (120, 120), (120, 160), (100, 160)]


def mixed_city() -> list[Building]:
    """Rectangles, a rectilinear L, a concave arrow, a triangle, a rotated quad, a tall tower."""
    return [
        Building(box(20, 20, 60, 50), 30.0),
        Building(box(70, 60, 90, 75), 12.0),
        Building(Polygon(L_SHAPE), 45.0),
        Building(Polygon(ARROW), 50.0),
        Building(Polygon([(200, 20), (260, 40), (230, 90)]), 20.0),
        Building(Polygon([(40, 200), (70, 180), (95, 215), (65, 235)]), 25.0),
        Building(box(150, 250, 165, 265), 130.0),  # taller than every UAV
    ]


def shapely_blocked(
    w: np.ndarray, q: np.ndarray, footprints: list, heights: list[float]
) -> np.ndarray:
    """Reference NLoS of links ``w -> q`` ``(N, 3)``: for each footprint, the 2-D segment's
    intersection (shapely); its point closest to the user has the lowest height over the
    footprint; NLoS iff that height is <= the roof for some building."""
    lines = shapely.linestrings(np.stack([w[:, :2], q[:, :2]], axis=1))
    d = q[:, :2] - w[:, :2]
    dd = (d * d).sum(1)
    out = np.zeros(len(w), bool)
    for fp, h in zip(footprints, heights):
        inter = shapely.intersection(lines, fp)
        pts, idx = shapely.get_coordinates(inter, return_index=True)
        t = ((pts - w[idx, :2]) * d[idx]).sum(1) / dd[idx]
        t_min = np.full(len(w), np.inf)
        np.minimum.at(t_min, idx, t)
        hit = np.isfinite(t_min)
        z = w[:, 2] + np.clip(t_min, 0, 1) * (q[:, 2] - w[:, 2])
        out |= hit & (z <= h)
    return out


def random_links(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    gen = np.random.default_rng(seed)
    w = np.concatenate([gen.uniform(0, 300, (n, 2)), gen.choice([0.0, 1.5], (n, 1))], 1)
    q = np.concatenate([gen.uniform(0, 300, (n, 2)), gen.uniform(60, 120, (n, 1))], 1)
    return w, q


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_geometric_los_matches_shapely(dtype: torch.dtype) -> None:
    bs = mixed_city()
    geo = CityGeometry.from_buildings(bs, dtype=dtype)
    w, q = random_links(6000, seed=1)
    # Grazing links (a footprint or roof within eps of the link) are measure-zero ties that
    # rounding may break either way: decide them with footprints and roofs moved by -+eps and
    # keep only the links where both agree.
    eps = 1e-6 if dtype == torch.float64 else 1e-3
    grow = [b.footprint.buffer(eps, join_style="mitre") for b in bs]
    shrink = [b.footprint.buffer(-eps, join_style="mitre") for b in bs]
    hi = shapely_blocked(w, q, grow, [b.height_m + eps for b in bs])
    lo = shapely_blocked(w, q, shrink, [b.height_m - eps for b in bs])
    sure = hi == lo
    assert sure.mean() > 0.99
    got = geo.link_blocked(
        torch.as_tensor(w, dtype=dtype)[None], torch.as_tensor(q, dtype=dtype)[None]
    )
    got = got[0].numpy()
    assert 0.2 < lo.mean() < 0.8  # both outcomes well represented
    bad = np.flatnonzero(sure & (got != lo))
    assert bad.size == 0, f"{bad.size} links differ, e.g. w={w[bad[:3]]}, q={q[bad[:3]]}"


def one_building(footprint: object, height: float) -> CityGeometry:
    return CityGeometry.from_buildings([Building(footprint, height)], dtype=torch.float64)


def nlos(city: CityGeometry, user: tuple, uav: tuple) -> bool:
    w = torch.tensor([[user]], dtype=torch.float64)
    q = torch.tensor([[uav]], dtype=torch.float64)
    return bool(city.link_blocked(w, q)[0, 0])


B = box(100, 100, 120, 120)


def test_building_in_front_blocks_if_tall_enough() -> None:
    # user at x=90, UAV at x=200, 100 m: over the building the link is at z >= 100*10/110 = 9.1 m
    assert nlos(one_building(B, 30.0), (90, 110, 0), (200, 110, 100))
    assert not nlos(one_building(B, 9.0), (90, 110, 0), (200, 110, 100))
    assert nlos(one_building(B, 9.2), (90, 110, 0), (200, 110, 100))


def test_building_behind_the_user_never_blocks() -> None:
    # the building lies beyond the user, away from the UAV (the segment ends at the user)
    assert not nlos(one_building(B, 500.0), (130, 110, 0), (200, 110, 100))
    assert not nlos(one_building(B, 500.0), (125, 125, 1.5), (250, 250, 100))


def test_building_taller_than_the_uav() -> None:
    assert nlos(one_building(B, 150.0), (90, 110, 0), (200, 110, 100))
    # beyond the UAV (the segment ends at the UAV): no block
    assert not nlos(one_building(B, 150.0), (0, 110, 0), (90, 110, 100))


def test_user_right_beside_a_wall() -> None:
    city = one_building(B, 30.0)
    assert not nlos(city, (120.01, 110, 0), (200, 110, 100))  # UAV away from the wall
    assert nlos(city, (120.01, 110, 0), (0, 110, 100))  # the link rises over the building
    assert not nlos(city, (120.01, 110, 0), (120.01, 300, 100))  # parallel to the wall


def test_uav_directly_above_the_user() -> None:
    city = one_building(B, 500.0)
    assert not nlos(city, (121, 110, 0), (121, 110, 100))
    assert not nlos(city, (120.0 + 1e-9, 110, 0), (120.0 + 1e-9, 110, 100))
    assert nlos(city, (110, 110, 0), (110, 110, 100))  # (a user inside a building is NLoS)


def test_concave_notch_is_open_sky() -> None:
    city = one_building(Polygon(ARROW), 50.0)
    # inside the arrow's notch (within its convex hull but outside the footprint)
    assert not nlos(city, (290, 240, 0), (295, 240, 100))
    assert not nlos(city, (290, 230, 0), (299, 210, 100))
    assert nlos(city, (290, 240, 0), (200, 240, 100))  # enters at x=250, z = 44.4 m <= 50


def test_geometric_plugin_shape_and_layout() -> None:
    geo = CityGeometry.from_buildings(mixed_city())
    world = WorldSpec((300.0, 300.0), 1.0, 10, 100.0, 2, UserLayout(0, 1, 5))
    model = GeometricLoS(GeometricLoS.Params(), BuildContext(world=world, city=geo))
    gen = torch.Generator().manual_seed(0)
    uav = torch.cat([torch.rand(4, 2, 2, generator=gen) * 300, torch.full((4, 2, 1), 100.0)], -1)
    user = torch.cat([torch.rand(4, 5, 2, generator=gen) * 300, torch.zeros(4, 5, 1)], -1)
    out = model.los(uav, user, BatchedRNG(4))
    assert out.shape == (4, 2, 5) and out.dtype == torch.bool
    for u in range(2):
        want = ~geo.link_blocked(user, uav[:, u : u + 1].expand(4, 5, 3))
        assert torch.equal(out[:, u], want)
    with pytest.raises(ValueError, match="needs the city"):
        GeometricLoS(GeometricLoS.Params(), BuildContext(world=world))


@pytest.mark.parametrize("name", ["geometric", "al_hourani", "itu_p1410", "always"])
def test_los_contracts(name: str) -> None:
    check_los(name)


# ----------------------------------------------------------------------------------------
# Statistical models
# ----------------------------------------------------------------------------------------
def ring_of_users(num_envs: int, num_users: int, radius_m: float) -> tuple[torch.Tensor, ...]:
    """One UAV at 100 m per env, users on a circle of ``radius_m`` around its ground point."""
    phi = torch.linspace(0, 2 * math.pi, num_users + 1, dtype=torch.float64)[:-1]
    user = torch.stack([150 + radius_m * phi.cos(), 150 + radius_m * phi.sin(), 0 * phi], -1)
    uav = torch.tensor([[[150.0, 150.0, 100.0]]], dtype=torch.float64)
    return uav.expand(num_envs, 1, 3), user.expand(num_envs, num_users, 3)


def empirical_los(model: object, uav: torch.Tensor, user: torch.Tensor, slots: int) -> float:
    rng = BatchedRNG(uav.shape[0])
    rng.reseed(torch.arange(uav.shape[0]))
    hits = 0.0
    for _ in range(slots):
        rng.advance()
        hits += float(model.los(uav, user, rng).double().mean())
    return hits / slots


@pytest.mark.parametrize("theta_deg", [8.0, 20.0, 45.0, 75.0])
def test_al_hourani_frequency(theta_deg: float) -> None:
    model = AlHouraniLoS(AlHouraniLoS.Params(environment="dense_urban"))
    uav, user = ring_of_users(8, 500, 100.0 / math.tan(math.radians(theta_deg)))
    a, b = AL_HOURANI_AB["dense_urban"]
    p = 1.0 / (1.0 + a * math.exp(-b * (theta_deg - a)))
    assert float(model.probability(uav, user).mean()) == pytest.approx(p, rel=1e-9)
    assert empirical_los(model, uav, user, slots=5) == pytest.approx(p, abs=0.015)  # n = 20000


def test_al_hourani_formula_and_params() -> None:
    assert AL_HOURANI_AB == {
        "suburban": (4.88, 0.43),
        "urban": (9.61, 0.16),
        "dense_urban": (12.08, 0.11),
        "highrise": (27.23, 0.08),
    }
    model = AlHouraniLoS(AlHouraniLoS.Params(a=10.0, b=0.2))
    # at theta = a the sigmoid is 1 / (1 + a); straight above the user theta = 90 deg
    uav, user = ring_of_users(1, 4, 100.0 / math.tan(math.radians(10.0)))
    assert float(model.probability(uav, user)[0, 0, 0]) == pytest.approx(1 / 11)
    p90 = model.probability(uav, uav.clone().expand(1, 1, 3) * torch.tensor([1.0, 1.0, 0.0]))
    assert float(p90) == pytest.approx(1 / (1 + 10 * math.exp(-0.2 * 80)))
    with pytest.raises(ValidationError, match="both"):
        AlHouraniLoS.Params(a=10.0)


def itu_p_los(r_m: float, h_tx: float, h_rx: float, alpha=0.3, beta=500.0, gamma=15.0) -> float:
    m = math.floor(r_m / 1000 * math.sqrt(alpha * beta))
    p = 1.0
    for j in range(m):
        h = h_tx - (j + 0.5) * (h_tx - h_rx) / m
        p *= 1 - math.exp(-(h * h) / (2 * gamma * gamma))
    return p


@pytest.mark.parametrize("r_m", [50.0, 81.7, 100.0, 300.0, 700.0])
def test_itu_p1410_probability_and_frequency(r_m: float) -> None:
    model = ItuP1410LoS(ItuP1410LoS.Params())
    uav, user = ring_of_users(8, 500, r_m)
    p = itu_p_los(r_m, 100.0, 0.0)
    assert float(model.probability(uav, user).mean()) == pytest.approx(p, rel=1e-9)
    assert empirical_los(model, uav, user, slots=5) == pytest.approx(p, abs=0.015)
    if r_m == 50.0:
        assert p == 1.0  # fewer than one building crossed
    if r_m == 81.7:  # just past the first building (81.65 m): one building, P < 1
        assert p < 1.0
    if r_m == 300.0:  # m = 3: heights 83.3, 50, 16.7 m above the ground at the three buildings
        want = (1 - math.exp(-((250 / 3) ** 2) / 450)) * (1 - math.exp(-2500 / 450))
        assert p == pytest.approx(want * (1 - math.exp(-((50 / 3) ** 2) / 450)))


def test_always_los() -> None:
    uav, user = ring_of_users(3, 7, 50.0)
    out = AlwaysLoS(AlwaysLoS.Params()).los(uav, user, BatchedRNG(3))
    assert out.shape == (3, 1, 7) and bool(out.all())


@pytest.mark.slow
@pytest.mark.skipif(
    os.environ.get("AERONET_COMPILE") != "1",
    reason="compiling takes ~15 s cold; run with AERONET_COMPILE=1 (then every query test "
    "in this file and test_city.py also runs compiled)",
)
def test_compiled_slab_stage_matches_eager() -> None:
    """The opt-in torch.compile path (AERONET_COMPILE=1) gives the eager answers."""
    import aeronet.city.geometry as geometry

    geo = CityGeometry.from_buildings(mixed_city())
    w, q = (torch.as_tensor(x, dtype=torch.float32)[None] for x in random_links(3000, seed=2))
    enabled = geometry._FUSED["enabled"]
    try:
        geometry.set_compiled(False)
        eager = geo.link_blocked(w, q)
        geometry.set_compiled(True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's own deprecation notes while compiling
            fused = geo.link_blocked(w, q)  # one graph only: compiling takes seconds
        if not geometry._FUSED["enabled"]:  # compiling failed, the queries fell back to eager
            pytest.skip("torch.compile is not available here")
    finally:
        geometry.set_compiled(enabled)
    # float rounding may differ in the last bit: only exactly grazing links could flip
    assert int((fused != eager).sum()) <= 1


def index_test_city(name: str) -> list[Building]:
    """``mixed``: :func:`mixed_city` (general pieces); ``grid``: 36 seeded rectangles."""
    if name == "mixed":
        return mixed_city()
    gen = np.random.default_rng(3)
    return [
        Building(box(10 + 45 * i, 10 + 45 * j, 35 + 45 * i, 35 + 45 * j), gen.uniform(3, 60))
        for i in range(6)
        for j in range(6)
    ]


def force_split(monkeypatch: pytest.MonkeyPatch, split: bool) -> None:
    """With ``split``, every indexed query tests column 0 on all links and the later columns
    on the links that need them (``_slab_hits`` twice); without it, one pass over all."""
    import aeronet.city.geometry as geometry

    monkeypatch.setattr(geometry, "_SPLIT_MIN_LINKS", 1 if split else 10**12)
    monkeypatch.setattr(geometry, "_WIDE_SHARE", 1.0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("city_name", ["mixed", "grid"])
@pytest.mark.parametrize("grow", [True, False])
@pytest.mark.parametrize("split", [True, False])
def test_candidate_index_equals_full_query(
    dtype: torch.dtype, city_name: str, grow: bool, split: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The LoS candidate index (aeronet.city.los_index) gives the full query's answer on every
    link: inside and outside its grid, low and high UAVs (many links fall back, the column
    count adapts), ends swapped, UAVs right above users. Without ``grow`` it keeps one
    column (the most links fall back, the thresholds decide). With ``split`` the links that
    the first candidate answers skip the later columns."""
    import aeronet.city.geometry as geometry
    import aeronet.city.los_index as los_index

    monkeypatch.setattr(geometry, "_INDEX_MIN_LINKS", 1)
    force_split(monkeypatch, split)
    if not grow:
        monkeypatch.setattr(los_index, "_GROW_ABOVE", 2.0)
        monkeypatch.setattr(los_index, "_SHRINK_BELOW", 2.0)
    bs = index_test_city(city_name)
    geo = CityGeometry.from_buildings(bs, dtype=dtype)
    ps = geo._pieces(-math.inf)
    if not grow:
        geo._link_index(ps).columns = 1
    gen = np.random.default_rng(7)
    for uav_m in (150.0, 100.0, 40.0, 15.0, 100.0, 100.0):
        n = 4000
        w = np.concatenate([gen.uniform(-40, 340, (n, 2)), gen.choice([0.0, 1.5], (n, 1))], 1)
        q = np.concatenate([gen.uniform(-40, 340, (n, 2)), np.full((n, 1), uav_m)], 1)
        q[:50, :2] = w[:50, :2]  # straight above
        wt, qt = torch.as_tensor(w, dtype=dtype), torch.as_tensor(q, dtype=dtype)
        want = geo._blocked(ps, wt, qt, True)
        assert torch.equal(geo.link_blocked(wt[None], qt[None])[0], want)
        assert torch.equal(geo.link_blocked(qt[None], wt[None])[0], want)  # ends swapped
    if city_name == "mixed":  # and the oracle, through the index
        w, q = random_links(3000, seed=5)
        eps = 1e-6 if dtype == torch.float64 else 1e-3
        hi = shapely_blocked(w, q, [b.footprint.buffer(eps, join_style="mitre") for b in bs],
                             [b.height_m + eps for b in bs])  # fmt: skip
        lo = shapely_blocked(w, q, [b.footprint.buffer(-eps, join_style="mitre") for b in bs],
                             [b.height_m - eps for b in bs])  # fmt: skip
        got = geo.link_blocked(torch.as_tensor(w, dtype=dtype)[None],
                               torch.as_tensor(q, dtype=dtype)[None])[0].numpy()  # fmt: skip
        assert not np.any((hi == lo) & (got != lo))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("city_name", ["mixed", "grid"])
@pytest.mark.parametrize("min_links", [1, 10**9])  # the indexed query, the full query
@pytest.mark.parametrize("split", [True, False])
def test_pairwise_query_equals_the_expanded_links(
    dtype: torch.dtype,
    city_name: str,
    min_links: int,
    split: bool,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``links_blocked`` (every UAV-user pair, component-major rows written from the
    broadcast coordinates, a user's grid cell computed once for all UAVs) answers exactly as
    ``link_blocked`` on the expanded links: with general pieces (the Cyrus-Beck hits, found
    in either pass of a ``split`` query), links the index cannot answer (low UAVs), UAVs right
    above users, and UAVs below users (the swapped ends take the link-major path)."""
    import aeronet.city.geometry as geometry

    monkeypatch.setattr(geometry, "_INDEX_MIN_LINKS", min_links)
    force_split(monkeypatch, split)
    bs = index_test_city(city_name)
    geo = CityGeometry.from_buildings(bs, dtype=dtype)
    gen = torch.Generator().manual_seed(11)
    e, u, k = 6, 5, 40
    for uav_m in (150.0, 100.0, 15.0, 1.0):
        users = torch.rand(e, k, 3, generator=gen, dtype=torch.float64) * 380 - 40
        users[..., 2] = torch.where(torch.rand(e, k, generator=gen) < 0.5, 0.0, 1.5)
        uavs = torch.rand(e, u, 3, generator=gen, dtype=torch.float64) * 380 - 40
        uavs[..., 2] = uav_m
        uavs[0, 0, :2] = users[0, 3, :2]  # straight above a user
        users, uavs = users.to(dtype), uavs.to(dtype)
        want = geo.link_blocked(
            users[:, None].expand(e, u, k, 3).reshape(e, u * k, 3),
            uavs[:, :, None].expand(e, u, k, 3).reshape(e, u * k, 3),
        ).reshape(e, u, k)
        got = geo.links_blocked(users, uavs)
        assert got.shape == (e, u, k)
        assert torch.equal(got, want)
        assert 0 < int(want.sum()) < want.numel()


def test_statistical_models_use_both_heights_per_uav() -> None:
    """Two UAVs at different heights, users with a 1.5 m antenna: each link's P_LoS is the
    formula at its own UAV height minus the user's (elevation; ITU ray heights)."""
    phi = torch.linspace(0, 2 * math.pi, 9, dtype=torch.float64)[:-1]
    r_m = 300.0
    user = torch.stack([150 + r_m * phi.cos(), 150 + r_m * phi.sin(), 1.5 + 0 * phi], -1)[None]
    uav = torch.tensor([[[150.0, 150.0, 60.0], [150.0, 150.0, 200.0]]], dtype=torch.float64)
    itu = ItuP1410LoS(ItuP1410LoS.Params()).probability(uav, user)
    assert itu.shape == (1, 2, 8)
    for u, h in enumerate((60.0, 200.0)):
        assert itu[0, u].tolist() == pytest.approx([itu_p_los(r_m, h, 1.5)] * 8, rel=1e-9)
    assert float(itu[0, 0, 0]) < float(itu[0, 1, 0])  # higher UAV, more LoS
    a, b = AL_HOURANI_AB["urban"]
    hou = AlHouraniLoS(AlHouraniLoS.Params()).probability(uav, user)
    for u, h in enumerate((60.0, 200.0)):
        theta = math.degrees(math.atan2(h - 1.5, r_m))
        want = 1.0 / (1.0 + a * math.exp(-b * (theta - a)))
        assert hou[0, u].tolist() == pytest.approx([want] * 8, rel=1e-9)


def test_itu_p1410_with_no_users_is_empty() -> None:
    model = ItuP1410LoS(ItuP1410LoS.Params())
    uav = torch.zeros(2, 1, 3)
    user = torch.zeros(2, 0, 3)
    assert model.probability(uav, user).shape == (2, 1, 0)
    assert model.los(uav, user, BatchedRNG(2)).shape == (2, 1, 0)


def test_geometric_los_without_a_city_says_so() -> None:
    from aeronet.channel.los_geometric import GeometricLoS
    from aeronet.interfaces import BuildContext

    with pytest.raises(
        ValueError, match=r"^geometric LoS needs the city: build it with ctx\.city set$"
    ):
        GeometricLoS(GeometricLoS.Params(), BuildContext(world=None))
