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


# -- the rule by hand: an independent oracle of one mover's slot (closed-form reflection of
# -- the clamped unfolded segment, shapely for the buildings, the golden-ratio retries) ------

_GOLD = (math.sqrt(5.0) - 1.0) / 2.0


def _unfolded_path(a, s, area=AREA) -> LineString:
    """The mover's path: the straight segment ``a -> u`` (``u = a + s`` clamped to
    ``[-L, 2L]`` per axis) mirrored into the area, broken at each wall crossing."""
    u = [min(max(a[i] + s[i], -area[i]), 2.0 * area[i]) for i in range(2)]
    ts = []
    for i in range(2):
        if u[i] < 0:
            ts.append(a[i] / (a[i] - u[i]))
        elif u[i] > area[i]:
            ts.append((area[i] - a[i]) / (u[i] - a[i]))
    pts = [tuple(a)]
    for t in [*sorted(ts), 1.0]:
        raw = [a[i] + t * (u[i] - a[i]) if t < 1.0 else u[i] for i in range(2)]
        pts.append(tuple(_fold_1d(raw[i], area[i]) for i in range(2)))
    return LineString(pts)


def _oracle(a, s, u, retries, shrink, blocking, area=AREA):
    """``(end, blocked)`` of one mover by the rule, or None when a try it needs grazes a
    footprint (within 1 mm: float rounding decides)."""
    length = math.hypot(*s)
    tries = [tuple(s)]
    for r in range(1, retries + 1):
        theta = 2.0 * math.pi * ((u + (r - 1) * _GOLD) % 1.0)
        step = length * shrink**r
        tries.append((step * math.cos(theta), step * math.sin(theta)))
    for t in tries:
        path = _unfolded_path(a, t, area)
        hit = path.intersects(blocking)
        depth = path.intersection(blocking).length if hit else path.distance(blocking)
        if depth < 1e-3:
            return None
        if not hit:
            return path.coords[-1], False
    return tuple(a), True


def _movers_near(city_union, n, gen, reach=8.0, area=AREA) -> torch.Tensor:
    """``(n, 2)`` float64 starts outside every footprint, within ``reach`` of one."""
    out = []
    while len(out) < n:
        p = torch.rand((4 * n, 2), generator=gen, dtype=torch.float64) * torch.tensor(area)
        d = shapely.distance(shapely.points(p.numpy()), city_union)
        out.extend(p[torch.as_tensor((d > 1e-2) & (d < reach))].tolist())
    return torch.tensor(out[:n], dtype=torch.float64)


def _random_steps(n, gen, lo, hi) -> torch.Tensor:
    length = lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)
    angle = 2 * math.pi * torch.rand(n, generator=gen, dtype=torch.float64)
    return torch.stack((length * torch.cos(angle), length * torch.sin(angle)), -1)


def _check_against_oracle(xy, step, u, new, blocked, retries, shrink, union, area=AREA):
    """Every non-grazing mover ends where the rule says; returns (checked, first-try
    blocked and moved by a retry, stayed put)."""
    checked = retried = stayed = 0
    for k in range(xy.shape[0]):
        a, s = tuple(xy[k].double().tolist()), tuple(step[k].double().tolist())
        want = _oracle(a, s, float(u[k]), retries, shrink, union, area)
        if want is None:
            continue
        checked += 1
        end, stuck = want
        assert bool(blocked[k]) == stuck, (k, a, s)
        torch.testing.assert_close(new[k].double(), torch.tensor(end).double(), rtol=0, atol=1e-3)
        first = _unfolded_path(a, s, area).intersects(union)
        retried += first and not stuck
        stayed += stuck
    return checked, retried, stayed


def test_retries_match_the_rule_by_hand() -> None:
    """A batch of movers near the buildings (steps of 1-25 m, and 100-400 m ones whose retries
    are longer than the area and get clamped): each ends where the hand-computed rule says
    (first free of the step and the golden-ratio retries of length ``|s| shrink^r``, else it
    stays put and is blocked)."""
    gen = torch.Generator().manual_seed(6)
    n = 240
    xy = _movers_near(_UNION, n, gen)
    step = torch.cat((_random_steps(160, gen, 1.0, 25.0), _random_steps(80, gen, 100.0, 400.0)))
    u = torch.rand(n, generator=gen, dtype=torch.float64).clamp(1e-6, 1 - 1e-6).float()
    new, blocked = move(xy.float()[None], step.float()[None], AREA, _CITY, _rng([0]), "t",
                        retries=3, shrink=0.6, retry_uniform=u[None])  # fmt: skip
    assert bool(((new >= 0) & (new <= torch.tensor(AREA))).all())
    checked, retried, stayed = _check_against_oracle(
        xy.float(), step.float(), u, new[0], blocked[0], 3, 0.6, _UNION
    )
    assert checked > 200 and retried > 20 and stayed > 5, (checked, retried, stayed)
    assert not bool(_CITY.contains(new)[~blocked].any())


def test_large_batches_take_the_other_path_with_the_same_result() -> None:
    """Over ``_SPECULATE`` candidate paths, the first try and the retries are tested in two
    rounds: the result equals the per-environment (one-round) result bitwise and the rule."""
    gen = torch.Generator().manual_seed(7)
    num_envs, num_movers = 60, 40
    xy = _movers_near(_UNION, num_envs * num_movers, gen).float().view(num_envs, num_movers, 2)
    step = _random_steps(num_envs * num_movers, gen, 2.0, 30.0).float().view_as(xy)
    seeds = list(range(100, 100 + num_envs))
    new, blocked = move(xy, step, AREA, _CITY, _rng(seeds), "t")
    for e in range(num_envs):
        one, one_blocked = move(xy[e : e + 1], step[e : e + 1], AREA, _CITY, _rng([seeds[e]]), "t")
        assert torch.equal(one[0], new[e]) and torch.equal(one_blocked[0], blocked[e]), e
    u = _rng(seeds[:6]).uniform("t", (num_movers,))
    flat = slice(0, 6)
    checked, retried, stayed = _check_against_oracle(
        xy[flat].reshape(-1, 2), step[flat].reshape(-1, 2), u.reshape(-1),
        new[flat].reshape(-1, 2), blocked[flat].reshape(-1), 8, 0.5, _UNION,
    )  # fmt: skip
    assert checked > 200 and retried > 20, (checked, retried, stayed)


def test_many_movers_whose_short_retries_are_clear() -> None:
    """1100 movers with one retry (the two-round path) 3 m west of the block step 10 m into it:
    the first try is rejected and the retry (2.5 m at ``2 pi u``) cannot reach the block: every
    mover ends exactly there."""
    n = 1100
    gen = torch.Generator().manual_seed(8)
    u = torch.rand((1, n), generator=gen).clamp(1e-6, 1 - 1e-6)
    xy = torch.tensor([37.0, 40.0]).expand(1, n, 2)
    step = torch.tensor([10.0, 0.0]).expand(1, n, 2)
    new, blocked = move(
        xy, step, AREA, _CITY, _rng([0]), "t", retries=1, shrink=0.25, retry_uniform=u
    )
    assert not blocked.any()
    theta = 2 * math.pi * u[0].double()
    want = torch.stack((37.0 + 2.5 * torch.cos(theta), 40.0 + 2.5 * torch.sin(theta)), -1)
    torch.testing.assert_close(new[0].double(), want, rtol=0, atol=1e-5)


def _ring() -> CityGeometry:
    """Walls 3-4 m around (20, 20), with a 0.6 m gap due east."""
    walls = [box(16, 16, 17, 24), box(16, 23, 24, 24), box(16, 16, 24, 17),
             box(23, 20.3, 24, 24), box(23, 16, 24, 19.7)]  # fmt: skip
    return CityGeometry.from_buildings([Building(w, 10.0) for w in walls])


def test_default_is_eight_retries_then_stay_put() -> None:
    """In a ring with one narrow gap, retries 1-8 of the golden sequence hit a wall and retry 9
    (at 1 degree) goes through the gap: with the default 8 retries the mover stays put."""
    ring = _ring()
    u = 1.0 - (8 * _GOLD) % 1.0 + 1.0 / 360.0  # theta_9 = 1 degree; theta_1..8 >= 20 deg away
    xy, step = torch.tensor([[[20.0, 20.0]]]), torch.tensor([[[0.0, 10.0]]])
    kw = {"shrink": 1.0, "retry_uniform": torch.tensor([[u]])}
    new, blocked = move(xy, step, AREA, ring, _rng([1]), "t", **kw)
    assert blocked.all() and torch.equal(new, xy)
    new, blocked = move(xy, step, AREA, ring, _rng([1]), "t", retries=9, **kw)
    assert not blocked.any()
    want = [20 + 10 * math.cos(math.radians(1)), 20 + 10 * math.sin(math.radians(1))]
    torch.testing.assert_close(new[0, 0], torch.tensor(want), rtol=0, atol=1e-4)


def test_bounce_off_a_wall_into_a_building_is_blocked() -> None:
    """Paths that come back from a wall: the end is nearer the start than the path is long,
    and the building lies on the way back (or on a double bounce in the corner)."""
    posts = CityGeometry.from_buildings(
        [
            Building(box(1.0, 0.0, 1.5, 1.0), 5.0),
            Building(box(98.7, 79.9, 99.0, 80.0), 5.0),
            Building(box(0.72, 0.0, 0.9, 1.0), 5.0),
        ]
    )
    # the last mover bounces off the south wall 0.1-0.2 m west of a post and misses it
    xy = [[5.0, 0.1], [5.0, 3.0], [99.5, 79.5], [99.5, 75.0], [0.5, 5.0]]
    step = [[-9.0, 0.0], [-9.0, 0.0], [2.0, 0.6], [2.0, 0.6], [0.2, -9.0]]
    new, blocked = _one(xy, step, posts, retries=0)
    assert blocked.tolist() == [True, False, True, False, False]
    want = [[5.0, 0.1], [4.0, 3.0], [99.5, 79.5], [98.5, 75.6], [0.7, 4.0]]
    torch.testing.assert_close(new, torch.tensor(want), rtol=0, atol=1e-5)
    # with one retry (due west, 4.5 m: into the post as well) the first mover still stays put
    u = torch.tensor([[0.5] * 5])
    new, blocked = _one(xy, step, posts, retries=1, retry_uniform=u)
    assert blocked.tolist() == [True, False, False, False, False]
    want[2] = [99.5 - 0.5 * math.hypot(2.0, 0.6), 79.5]  # retry 1 clears the corner post
    torch.testing.assert_close(new, torch.tensor(want), rtol=0, atol=1e-5)


def test_a_step_just_into_a_building_is_rejected_from_anywhere() -> None:
    """Starts every 0.1 mm in front of the block, each step ending 0.5 mm inside it: every one
    is rejected (no start is skipped as 'clear'), without retries (4000 movers) and with one
    retry due west (1000 movers, one exact query), which then succeeds."""
    for n, retries in ((4000, 0), (1000, 1)):
        x = 37.45 + 1e-4 * torch.arange(n, dtype=torch.float64)
        xy = torch.stack((x, torch.full_like(x, 40.0)), -1)
        step = torch.stack((40.0005 - x, torch.zeros_like(x)), -1)
        end = shapely.points((xy + step).numpy())
        assert bool(shapely.contains(_CITY.buildings[0].footprint, end).all())
        u = torch.full((1, n), 0.5)
        new, blocked = move(xy.float()[None], step.float()[None], AREA, _CITY, _rng([0]), "t",
                            retries=retries, retry_uniform=u)  # fmt: skip
        if retries == 0:
            assert blocked.all() and torch.equal(new[0], xy.float())
        else:
            assert not blocked.any()
            want = torch.stack((x - 0.5 * (40.0005 - x), torch.full_like(x, 40.0)), -1)
            torch.testing.assert_close(new[0].double(), want, rtol=0, atol=1e-4)


def test_clearance_is_tight_in_front_of_a_wall() -> None:
    """In front of an axis-aligned wall the raster bound is within one cell of the distance
    (the per-edge slack is half a cell), and never above it."""
    one = CityGeometry.from_buildings([Building(box(40, 30, 60, 50), 10.0)])
    obs = obstacles(one, -math.inf, AREA, torch.float32)
    gen = torch.Generator().manual_seed(9)
    t = torch.rand((2, 3000), generator=gen, dtype=torch.float64)
    pts = torch.stack((60.0 + 10.0 * t[0], 31.0 + 18.0 * t[1]), -1)
    dist = pts[:, 0] - 60.0
    lower = obs.clearance_at(pts.float()).double()
    assert bool((lower <= dist + 1e-5).all())
    assert bool((lower >= dist - obs.cell_m - 1e-4).all()), float((dist - lower).max())


def test_raster_size_dtype_and_the_last_cell_of_a_square_area() -> None:
    """The raster covers the area (``ny * nx`` cells, in the caller's dtype); on a square area
    the walls ``x = L`` and ``y = L`` fall on the last cell's far edge and still see posts."""
    square = (80.0, 80.0)
    posts = [box(79.9, 30, 80, 32), box(30, 79.9, 32, 80)]
    city = CityGeometry.from_buildings([Building(p, 10.0) for p in posts])
    for dtype in (torch.float32, torch.float64):
        obs = obstacles(city, -math.inf, square, dtype)
        assert obs.clearance_m.dtype == dtype
        assert obs.nx * obs.ny == obs.clearance_m.numel() and (obs.nx, obs.ny) == (256, 256)
    obs = obstacles(_CITY, -math.inf, AREA, torch.float32)
    assert obs.nx * obs.ny == obs.clearance_m.numel() and obs.ny < obs.nx
    on_wall = torch.tensor([[[80.0, 31.0], [31.0, 80.0], [80.0, 33.0], [33.0, 80.0]]])
    assert points_blocked(on_wall, square, city).tolist() == [[True, True, False, False]]
    assert points_blocked(on_wall, square, city, 5.0).tolist() == [[True, True, False, False]]
    new, blocked = move(torch.tensor([[[78.0, 31.0]]]), torch.tensor([[[3.0, 0.0]]]), square, city,
                        _rng([0]), "t", retries=0)  # fmt: skip
    assert blocked.all() and new.tolist() == [[[78.0, 31.0]]]


def test_float64_movers_keep_float64_precision() -> None:
    """A float64 caller gets float64 arithmetic: walls of an area not representable in float32,
    float64 retry uniforms (from ``stream``) and the retry directions computed in float64."""
    area = (100.1, 80.3)
    xy = torch.tensor([[[99.0, 1.0], [50.0, 79.0]]], dtype=torch.float64)
    step = torch.tensor([[[3.0, -3.0], [0.5, 2.5]]], dtype=torch.float64)
    want = torch.tensor([[[2 * 100.1 - 102.0, 2.0], [50.5, 2 * 80.3 - 81.5]]], dtype=torch.float64)
    torch.testing.assert_close(reflect(xy, step, area), want, rtol=0, atol=1e-12)
    new, blocked = move(xy, step, area, None, _rng([0]), "t")
    assert new.dtype == torch.float64 and not blocked.any()
    torch.testing.assert_close(new, want, rtol=0, atol=1e-12)
    city = _city()
    xy = torch.tensor([[[35.0, 40.0], [37.0, 45.0]]], dtype=torch.float64)
    step = torch.tensor([[[10.0, 0.0], [8.0, 1.0]]], dtype=torch.float64)
    new, blocked = move(xy, step, area, city, _rng([3]), "t")
    u = _rng([3]).uniform("t", (2,), torch.float64)
    given, _ = move(xy, step, area, city, _rng([3]), "x", retry_uniform=u)
    assert new.dtype == torch.float64 and torch.equal(new, given) and not blocked.any()
    union = shapely.union_all([b.footprint for b in city.buildings])
    for k in range(2):
        a, s = tuple(xy[0, k].tolist()), tuple(step[0, k].tolist())
        end, stuck = _oracle(a, s, float(u[0, k]), 8, 0.5, union, area)
        assert not stuck
        torch.testing.assert_close(new[0, k], torch.tensor(end, dtype=torch.float64),
                                   rtol=0, atol=1e-9)  # fmt: skip
    # retry 9 of the ring (r = 8 in the sequence): the direction is float64 as well
    u9 = 1.0 - (8 * _GOLD) % 1.0 + 1.0 / 360.0
    theta = 2 * math.pi * ((u9 + 8 * _GOLD) % 1.0)
    new, blocked = move(torch.tensor([[[20.0, 20.0]]], dtype=torch.float64),
                        torch.tensor([[[0.0, 10.0]]], dtype=torch.float64), AREA, _ring(),
                        _rng([1]), "t", retries=9, shrink=1.0,
                        retry_uniform=torch.tensor([[u9]], dtype=torch.float64))  # fmt: skip
    assert not blocked.any()
    want = torch.tensor([20 + 10 * math.cos(theta), 20 + 10 * math.sin(theta)], dtype=torch.float64)
    torch.testing.assert_close(new[0, 0], want, rtol=0, atol=1e-9)


def test_shapes_and_inactive_movers_in_a_building() -> None:
    """``(E, M)`` results with and without near movers, and an inactive mover that stands in a
    building (a UAV below a roof) stays put and is not blocked."""
    city = _city()
    far = torch.tensor([[20.0, 20.0], [60.0, 70.0]]).expand(3, 2, 2)
    step = torch.tensor([[1.0, 0.5], [-1.0, 0.0]]).expand(3, 2, 2)
    for c in (None, city):
        new, blocked = move(far, step, AREA, c, _rng([1, 2, 3]), "t")
        assert new.shape == (3, 2, 2) and blocked.shape == (3, 2) and not blocked.any()
        torch.testing.assert_close(new, far + step)
    xy = torch.tensor([[[50.0, 40.0], [35.0, 40.0]], [[20.0, 20.0], [50.0, 40.0]]])
    step = torch.tensor([[[1.0, 0.0], [10.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]]])
    active = torch.tensor([[False, True], [True, False]])
    new, blocked = move(xy, step, AREA, city, _rng([1, 2]), "t", retries=0, active=active)
    assert blocked.tolist() == [[False, True], [False, False]]
    assert torch.equal(new[0], xy[0]) and torch.equal(new[1, 1], xy[1, 1])
    assert new[1, 0].tolist() == [21.0, 20.0]


def test_min_height_points_next_to_a_taller_building() -> None:
    """``points_blocked`` with a height: a point in a short building that touches a tall one
    (so the tall one's raster sends it to the exact test) is not blocked; in the tall one it is."""
    pair = CityGeometry.from_buildings(
        [Building(box(40, 30, 50, 50), 30.0), Building(box(50, 30, 60, 50), 5.0)]
    )
    pts = torch.tensor([[[50.1, 40.0], [49.9, 40.0], [55.0, 40.0]]])
    assert points_blocked(pts, AREA, pair, 20.0).tolist() == [[False, True, False]]
    assert points_blocked(pts, AREA, pair).tolist() == [[True, True, True]]


@pytest.mark.xfail(
    strict=True,
    reason="known gap (session 4): an axis-parallel segment lying exactly on a footprint's "
    "edge is missed by the slab test (0 * 1/_TINY = 0 collapses the degenerate slab), while "
    "CityGeometry.contains counts the boundary as inside",
)
def test_a_segment_along_a_footprint_edge_that_ends_on_its_corner_is_blocked() -> None:
    """Measure zero for continuous draws, but Hypothesis found it: from (1, 0) straight north
    along the post's east edge x = 1 to its corner (1, 39)."""
    city = _city()
    a, b = torch.tensor([[[1.0, 0.0]]]), torch.tensor([[[1.0, 39.0]]])
    assert bool(city.contains(b)[0, 0])
    assert bool(city.segment_blocked(a, b)[0, 0])


def test_cities_of_the_same_buildings_share_one_raster_and_others_do_not() -> None:
    """Each simulator builds its own city object; the clearance raster is computed once per
    content (edges, grid, dtype) and is the raster a fresh build computes."""
    from aeronet.core import motion

    a, b = _city(), _city()
    taller = CityGeometry.from_buildings([Building(box(40, 30, 60, 50), 20.0)])
    oa, ob = (obstacles(c, -math.inf, AREA, torch.float32) for c in (a, b))
    assert oa is not ob and oa.city is a and ob.city is b  # exact queries go to each own city
    assert oa.clearance_m is ob.clearance_m
    assert obstacles(a, 20.0, AREA, torch.float32).clearance_m is not oa.clearance_m
    assert obstacles(taller, -math.inf, AREA, torch.float32).clearance_m is not oa.clearance_m
    assert obstacles(a, -math.inf, AREA, torch.float64).clearance_m.dtype == torch.float64
    motion._RASTERS.clear()
    fresh = motion.Obstacles.build(_city(), -math.inf, AREA, torch.float32)
    assert fresh.clearance_m is not oa.clearance_m
    assert torch.equal(fresh.clearance_m, oa.clearance_m)
