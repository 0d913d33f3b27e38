"""The shared motion rule ``aeronet.core.motion.move``: hand cases and properties."""

from __future__ import annotations

import math

import pytest
import shapely
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon, box

from aeronet.city.geometry import CityGeometry
from aeronet.core.motion import move, obstacles, points_blocked, reflect
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import Building

AREA = (100.0, 80.0)


def _rng(seeds: list[int]) -> BatchedRNG:
    rng = BatchedRNG(len(seeds))
    rng.reseed(torch.tensor(seeds, dtype=torch.int64))
    return rng


def _city() -> CityGeometry:
    return CityGeometry.from_buildings(
        [
            Building(box(40, 30, 60, 50), 10.0),  # short block
            Building(Polygon([(70, 10), (90, 10), (90, 30), (80, 30), (80, 20), (70, 20)]), 50.0),
            Building(Polygon([(10, 60), (30, 62), (18, 75)]), 30.0),  # triangle
            Building(box(0, 39, 1, 41), 5.0),  # a post flush with the west wall
        ]
    )


def _one(xy: list[list[float]], step: list[list[float]], city=None, seed=1, **kw):
    rng = _rng([seed])
    new, blocked = move(torch.tensor([xy]), torch.tensor([step]), AREA, city, rng, "t", **kw)
    return new[0], blocked[0]


@pytest.mark.parametrize(
    ("xy", "step", "want"),
    [
        ((1.0, 20.0), (-3.0, 0.0), (2.0, 20.0)),  # west wall
        ((99.0, 20.0), (3.0, 0.0), (98.0, 20.0)),  # east wall
        ((20.0, 1.0), (0.0, -3.0), (20.0, 2.0)),  # south wall
        ((20.0, 79.0), (0.0, 3.0), (20.0, 78.0)),  # north wall
        ((1.0, 1.0), (-3.0, -2.0), (2.0, 1.0)),  # corner: both axes
        ((5.0, 20.0), (-250.0, 0.0), (100.0, 20.0)),  # longer than the area: clamped
        ((95.0, 20.0), (250.0, 0.0), (0.0, 20.0)),  # clamped at 2 L, folded onto the west wall
        ((20.0, 5.0), (0.0, -250.0), (20.0, 80.0)),
        ((20.0, 75.0), (0.0, 250.0), (20.0, 0.0)),
    ],
)
def test_reflection_at_each_wall(xy, step, want) -> None:
    new, blocked = _one([list(xy)], [list(step)])
    assert not blocked.any() and blocked.shape == (1,) and new.shape == (1, 2)
    torch.testing.assert_close(new[0], torch.tensor(want), rtol=0, atol=1e-5)
    got = reflect(torch.tensor([[xy]]), torch.tensor([[step]]), AREA)
    torch.testing.assert_close(got[0, 0], torch.tensor(want), rtol=0, atol=1e-5)
    wide = reflect(torch.tensor([[xy]], dtype=torch.float64), torch.tensor([[step]]).double(), AREA)
    assert wide.dtype == torch.float64
    torch.testing.assert_close(wide[0, 0], torch.tensor(want).double(), rtol=0, atol=1e-9)


def test_free_move_is_exact_and_stays_in_area() -> None:
    new, blocked = _one([[20.0, 20.0], [0.0, 0.0], [100.0, 80.0]], [[1.5, -0.5], [0, 0], [0, 0]])
    assert not blocked.any()
    assert torch.equal(new, torch.tensor([[21.5, 19.5], [0.0, 0.0], [100.0, 80.0]]))


def test_move_into_building_is_rejected_and_retried() -> None:
    city = _city()
    xy, step = [[35.0, 40.0]] * 4, [[10.0, 0.0]] * 4  # straight into the short block
    new, blocked = _one(xy, step, city, retries=8, shrink=0.5)
    assert not blocked.any()
    block = city.buildings[0].footprint
    for k in range(4):
        p = new[k].tolist()
        assert not block.contains(shapely.Point(p))
        assert not LineString([(35.0, 40.0), p]).intersects(block)
        length = math.hypot(p[0] - 35.0, p[1] - 40.0)
        # retry r tries |step| * shrink**r
        assert any(abs(length - 10.0 * 0.5**r) < 1e-4 for r in range(1, 9)), length
    assert len({tuple(p) for p in new.tolist()}) == 4  # each mover draws its own direction


def test_no_retry_or_all_failing_stays_put() -> None:
    city = _city()
    new, blocked = _one([[35.0, 40.0]], [[10.0, 0.0]], city, retries=0)
    assert blocked.all() and torch.equal(new, torch.tensor([[35.0, 40.0]]))
    # A mover inside a footprint: every try meets it (a UAV below a roof never escapes).
    new, blocked = _one([[50.0, 40.0]], [[1.0, 0.0]], city, retries=8)
    assert blocked.all() and torch.equal(new, torch.tensor([[50.0, 40.0]]))


def test_min_height_passes_short_buildings_only() -> None:
    city = _city()
    over_short = [[35.0, 40.0], [65.0, 40.0]]  # across the 10 m block; along a free street
    step = [[30.0, 0.0], [0.0, -30.0]]
    new, blocked = _one(over_short, step, city, retries=0, min_height_m=20.0)
    assert not blocked.any()
    torch.testing.assert_close(new, torch.tensor([[65.0, 40.0], [65.0, 10.0]]))
    into_tall = [[75.0, 5.0]]  # north into the 50 m L-block (70..90 x 10..20)
    _, blocked = _one(into_tall, [[0.0, 10.0]], city, retries=0, min_height_m=20.0)
    assert blocked.all()
    _, blocked = _one(into_tall, [[0.0, 10.0]], city, retries=0, min_height_m=60.0)
    assert not blocked.any()  # above every roof
    _, blocked = _one(over_short, step, city, retries=0)  # ground movers: all block
    assert blocked[0]


def test_reflected_path_is_checked_leg_by_leg() -> None:
    """The chord x=1.5 misses the post at the wall; the bounce at (0, 40) hits it."""
    city = _city()
    new, blocked = _one([[1.5, 35.0]], [[-3.0, 10.0]], city, retries=0)
    assert blocked.all()
    new, blocked = _one([[3.5, 35.0]], [[-3.0, 10.0]], city, retries=0)  # no bounce
    assert not blocked.any()
    torch.testing.assert_close(new, torch.tensor([[0.5, 45.0]]))


def test_active_mask_freezes_the_others() -> None:
    city = _city()
    rng = _rng([3, 4])
    xy = torch.tensor([[[35.0, 40.0], [20.0, 20.0]], [[35.0, 40.0], [20.0, 20.0]]])
    step = torch.tensor([[10.0, 0.0], [1.0, 1.0]]).expand(2, 2, 2)
    active = torch.tensor([[True, False], [False, True]])
    new, blocked = move(xy, step, AREA, city, rng, "t", active=active)
    assert torch.equal(new[0, 1], xy[0, 1]) and torch.equal(new[1, 0], xy[1, 0])
    assert not blocked[0, 1] and not blocked[1, 0]
    assert torch.equal(new[1, 1], torch.tensor([21.0, 21.0]))
    assert not torch.equal(new[0, 0], xy[0, 0])


def test_batch_independence_and_reproducibility() -> None:
    city = _city()
    gen = torch.Generator().manual_seed(0)
    xy = torch.rand((7, 40, 2), generator=gen) * torch.tensor(AREA)
    xy = torch.where(city.contains(xy)[..., None], torch.tensor([5.0, 5.0]), xy)
    step = (torch.rand((7, 40, 2), generator=gen) - 0.5) * 12
    seeds = [5, 11, 6, 12, 7, 13, 8]
    big, bb = move(xy, step, AREA, city, _rng(seeds), "t")
    rows = [1, 3, 5]
    small, sb = move(xy[rows], step[rows], AREA, city, _rng([11, 12, 13]), "t")
    assert torch.equal(big[rows], small) and torch.equal(bb[rows], sb)
    again, _ = move(xy, step, AREA, city, _rng(seeds), "t")
    assert torch.equal(big, again)


def test_obstacle_queries_match_shapely() -> None:
    city = _city()
    union = shapely.union_all([b.footprint for b in city.buildings])
    gen = torch.Generator().manual_seed(1)
    pts = torch.rand((20000, 2), generator=gen, dtype=torch.float64) * torch.tensor(AREA).double()
    obs = obstacles(city, -math.inf, AREA, torch.float32)
    dist = torch.as_tensor(shapely.distance(shapely.points(pts.numpy()), union))
    lower = obs.clearance_at(pts.float()).double()
    assert bool((lower <= dist + 1e-5).all())  # a lower bound everywhere ...
    assert float((dist - lower).mean()) < 3.0  # ... and not a useless one
    inside = torch.as_tensor(shapely.intersects(shapely.points(pts.numpy()), union))
    got = points_blocked(pts.float()[None], AREA, city)[0]
    # float32 rounding right at a wall (distance to the boundary: ``dist`` is 0 inside)
    border = torch.as_tensor(shapely.distance(shapely.points(pts.numpy()), union.boundary)) < 1e-4
    assert int(inside[~border].sum()) > 1000  # the comparison does cover points inside
    assert torch.equal(got[~border], inside[~border])
    tall = shapely.union_all([b.footprint for b in city.buildings if b.height_m >= 20.0])
    in_tall = torch.as_tensor(shapely.intersects(shapely.points(pts.numpy()), tall))
    got_tall = points_blocked(pts.float()[None], AREA, city, min_height_m=20.0)[0]
    assert int(in_tall[~border].sum()) > 500 and int((inside & ~in_tall)[~border].sum()) > 500
    assert torch.equal(got_tall[~border], in_tall[~border])
    a = pts[:5000].float()
    b = a + torch.randn((5000, 2), generator=gen) * 4
    b = b.clamp(min=torch.zeros(2), max=torch.tensor(AREA))
    assert torch.equal(obs.hits(a, b), city.segment_blocked(a[None], b[None])[0])


def test_no_city_and_no_tall_building() -> None:
    new, blocked = _one([[50.0, 40.0]], [[1.0, 0.0]], None)
    assert not blocked.any()
    assert obstacles(_city(), 1000.0, AREA, torch.float32) is None
    new, blocked = _one([[50.0, 40.0]], [[1.0, 0.0]], _city(), min_height_m=1000.0)
    assert not blocked.any() and torch.equal(new, torch.tensor([[51.0, 40.0]]))


_CITY = _city()
_UNION = shapely.union_all([b.footprint for b in _CITY.buildings])
_coord = st.tuples(st.floats(0.0, 100.0), st.floats(0.0, 80.0))
_step = st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_coord, _step), min_size=1, max_size=12), st.integers(0, 2**31))
def test_property_never_outside_or_inside(movers, seed) -> None:
    xy = torch.tensor([[list(p) for p, _ in movers]], dtype=torch.float32)
    step = torch.tensor([[list(s) for _, s in movers]], dtype=torch.float32)
    start_free = ~_CITY.contains(xy)
    new, blocked = move(xy, step, AREA, _CITY, _rng([seed]), "t", active=start_free)
    assert bool(((new >= 0) & (new <= torch.tensor(AREA))).all())
    moved = start_free & ~blocked
    assert not bool(_CITY.contains(new)[moved].any())
    for k in moved[0].nonzero().flatten().tolist():
        end = shapely.Point(new[0, k].tolist())
        assert _UNION.distance(end) > 0 or end.distance(shapely.Point(xy[0, k].tolist())) == 0
        assert math.dist(new[0, k].tolist(), xy[0, k].tolist()) <= math.hypot(*movers[k][1]) + 1e-3
    assert torch.equal(new[~moved], xy[~moved])


def test_reflect_and_retry_uniform_agree_with_move() -> None:
    city = _city()
    gen = torch.Generator().manual_seed(3)
    xy = torch.rand((4, 30, 2), generator=gen) * torch.tensor(AREA)
    xy = torch.where(city.contains(xy)[..., None], torch.tensor([5.0, 5.0]), xy)
    step = (torch.rand((4, 30, 2), generator=gen) - 0.5) * 8
    new, blocked = move(xy, step, AREA, city, _rng([1, 2, 3, 4]), "t")
    _, first_try_blocked = move(xy, step, AREA, city, _rng([1, 2, 3, 4]), "t", retries=0)
    free = ~first_try_blocked
    assert torch.equal(new[free], reflect(xy, step, AREA)[free])  # bitwise, unobstructed movers
    rng = _rng([1, 2, 3, 4])
    given, blocked2 = move(
        xy, step, AREA, city, rng, "other", retry_uniform=rng.uniform("t", (30,))
    )
    assert torch.equal(given, new) and torch.equal(blocked2, blocked)


def test_boundary_heights_and_a_single_building() -> None:
    """A building exactly ``min_height_m`` tall blocks ("at least H"); a city of one building
    blocks like any other."""
    city = _city()
    # a short step into the 10 m block (the raster must count the block, or it skips the test)
    _, blocked = _one([[37.0, 40.0]], [[4.0, 0.0]], city, retries=0, min_height_m=10.0)
    assert blocked.all()  # the 10 m block at min_height 10 m
    _, blocked = _one([[37.0, 40.0]], [[4.0, 0.0]], city, retries=0, min_height_m=10.001)
    assert not blocked.any()
    one = CityGeometry.from_buildings([Building(box(40, 30, 60, 50), 10.0)])
    new, blocked = _one([[35.0, 40.0], [35.0, 60.0]], [[10.0, 0.0], [10.0, 0.0]], one, retries=0)
    assert blocked.tolist() == [True, False]
    assert new.tolist() == [[35.0, 40.0], [45.0, 60.0]]
    assert points_blocked(torch.tensor([[[50.0, 40.0], [10.0, 10.0]]]), AREA, one).tolist() == [
        [True, False]
    ]


def test_clearance_is_a_lower_bound_along_every_wall() -> None:
    """Thin posts (thinner than a raster cell) flush with each wall: the clearance bound holds
    on the last raster row and column and on the walls themselves, and the points inside the
    posts are blocked."""
    posts = [box(0, 39, 0.15, 41), box(99.85, 39, 100, 41), box(50, 0, 52, 0.15),
             box(50, 79.85, 52, 80)]  # fmt: skip
    city = CityGeometry.from_buildings([Building(p, 10.0) for p in posts])
    union = shapely.union_all(posts)
    gen = torch.Generator().manual_seed(4)
    t = torch.rand((4, 3000), generator=gen, dtype=torch.float64)
    strips = [
        torch.stack((t[0] * 1.0, 37 + 6 * t[1]), -1),  # west strip
        torch.stack((100 - t[0] * 1.0, 37 + 6 * t[2]), -1),  # east strip, x = 100 included
        torch.stack((48 + 6 * t[1], t[3] * 1.0), -1),  # south
        torch.stack((48 + 6 * t[2], 80 - t[3] * 1.0), -1),  # north, y = 80 included
        torch.tensor([[100.0, 40.0], [0.0, 40.0], [51.0, 0.0], [51.0, 80.0]], dtype=torch.float64),
    ]
    pts = torch.cat(strips)
    obs = obstacles(city, -math.inf, AREA, torch.float32)
    dist = torch.as_tensor(shapely.distance(shapely.points(pts.numpy()), union))
    lower = obs.clearance_at(pts.float()).double()
    assert bool((lower <= dist + 1e-5).all()), float((lower - dist).max())
    inside = dist == 0
    assert int(inside.sum()) > 200
    assert bool(points_blocked(pts.float()[None], AREA, city)[0][inside].all())


def test_retry_directions_follow_the_golden_ratio_sequence() -> None:
    """Retry r goes at ``theta_r = 2 pi frac(u + (r - 1) phi)`` with length ``|s| shrink^r``:
    the first try and the first retry run into the block, the second retry is free."""
    city = _city()
    u, phi = 0.01, (math.sqrt(5) - 1) / 2
    rng = _rng([1])
    new, blocked = move(torch.tensor([[[35.0, 40.0]]]), torch.tensor([[[20.0, 0.0]]]), AREA, city,
                        rng, "t", retries=2, shrink=0.5, retry_uniform=torch.tensor([[u]]))  # fmt: skip
    assert not blocked.any()
    first = (35 + 10 * math.cos(2 * math.pi * u), 40 + 10 * math.sin(2 * math.pi * u))
    assert city.buildings[0].footprint.contains(shapely.Point(first))  # retry 1 is blocked
    theta = 2 * math.pi * ((u + phi) % 1.0)
    want = torch.tensor([35 + 5 * math.cos(theta), 40 + 5 * math.sin(theta)])
    torch.testing.assert_close(new[0, 0], want, rtol=0, atol=1e-4)
    # one retry only: it fails, the mover stays put
    new, blocked = move(torch.tensor([[[35.0, 40.0]]]), torch.tensor([[[20.0, 0.0]]]), AREA, city,
                        rng, "t", retries=1, retry_uniform=torch.tensor([[u]]))  # fmt: skip
    assert blocked.all() and new.tolist() == [[[35.0, 40.0]]]


def _fold_1d(x: float, length: float) -> float:
    x = abs(x)
    return 2 * length - x if x > length else x


def _reflected_path(a: tuple[float, float], s: tuple[float, float]) -> LineString:
    """The test's own reflected polyline: break at each axis' wall crossing (one per axis)."""
    ts = []
    for i, length in enumerate(AREA):
        end = min(max(a[i] + s[i], -length), 2 * length)
        if end < 0:
            ts.append(-a[i] / s[i])
        elif end > length:
            ts.append((length - a[i]) / s[i])
    pts = [a]
    for t in [*sorted(ts), 1.0]:
        raw = [min(max(a[i] + t * s[i], -AREA[i]), 2 * AREA[i]) for i in range(2)]
        pts.append((_fold_1d(raw[0], AREA[0]), _fold_1d(raw[1], AREA[1])))
    return LineString(pts)


def test_reflected_paths_of_a_batch_match_shapely() -> None:
    """Many movers near the walls in one call (single and double reflections, different
    wall-hit times): ``blocked`` (no retry) is True iff the test's own reflected polyline meets
    a footprint (shapely); grazing paths are left out."""
    city = _city()
    gen = torch.Generator().manual_seed(5)
    n = 600
    xy = torch.rand((n, 2), generator=gen, dtype=torch.float64) * torch.tensor(AREA).double()
    step = (torch.rand((n, 2), generator=gen, dtype=torch.float64) - 0.5) * 60
    xy32, step32 = xy.float(), step.float()
    start_free = ~city.contains(xy32[None])[0]
    _, blocked = move(xy32[None], step32[None], AREA, city, _rng([2]), "t", retries=0)
    checked = reflected = 0
    for k in start_free.nonzero().flatten().tolist():
        a = tuple(xy32[k].double().tolist())
        s = tuple(step32[k].double().tolist())
        path = _reflected_path(a, s)
        hit = path.intersects(_UNION)
        depth = path.intersection(_UNION).length if hit else path.distance(_UNION)
        if depth < 1e-3:
            continue  # grazing: float32 rounding decides
        checked += 1
        reflected += len(path.coords) > 2
        assert bool(blocked[0, k]) == hit, (a, s)
    assert checked > 400 and reflected > 60
