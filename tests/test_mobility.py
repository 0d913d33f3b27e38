"""Hybrid RPGM mobility: long batched runs against the rules of SPEC section 2.

Some checks re-draw the model's own random stream (``mobility.step``) to recompute the
members' proposed offsets: the RNG is counter-based, so drawing again gives the same values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import shapely
import torch
from shapely.geometry import Polygon, box

from aeronet.city.geometry import CityGeometry
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, Building, MobilityState, UserLayout, WorldSpec
from aeronet.mobility.hybrid import HybridRpgm, at_group, polar
from aeronet.mobility.static import StaticUsers
from aeronet.testing.mobility import check_mobility

AREA = (150.0, 120.0)
LAYOUT = UserLayout(num_groups=3, group_size=4, num_individuals=10)
V_DT = 2.0  # speed_max_mps * dt_s
D_G = 20.0
TOL = 1e-4


def _buildings() -> list[Building]:
    out = [Building(box(x, y, x + 18, y + 14), 10.0 + x / 10) for x in (20, 60) for y in (15, 50)]
    out.append(
        Building(Polygon([(100, 20), (135, 20), (135, 35), (115, 35), (115, 60), (100, 60)]), 40)
    )
    out.append(Building(Polygon([(30, 85), (60, 90), (40, 110)]), 25.0))  # triangle
    out.append(Building(box(95, 80, 130, 100), 30.0))
    return out


CITY = CityGeometry.from_buildings(_buildings())
UNION = shapely.union_all([b.footprint for b in CITY.buildings])


def _ctx(area=AREA, city=CITY, layout=LAYOUT) -> BuildContext:
    world = WorldSpec(area_m=area, dt_s=1.0, horizon_slots=500, altitude_m=100.0, num_uavs=1,
                      layout=layout)  # fmt: skip
    return BuildContext(world=world, city=city)


def _model(ctx=None, **params) -> HybridRpgm:
    return HybridRpgm(HybridRpgm.Params.model_validate(params), ctx or _ctx())


def _rng(seeds) -> BatchedRNG:
    rng = BatchedRNG(len(seeds))
    rng.reseed(torch.tensor(list(seeds), dtype=torch.int64))
    return rng


@dataclass
class Slot:
    before: MobilityState
    after: MobilityState
    beyond: torch.Tensor  # (E, K) members whose proposed offset exceeded d_g


def _run(model: HybridRpgm, seeds, slots: int, proposals: bool = False) -> list[Slot]:
    rng = _rng(seeds)
    state = model.reset(len(seeds), rng)
    rng.advance()
    out = []
    k = state.user_xy_m.shape[1]
    for _ in range(slots):
        beyond = torch.zeros(0)
        if proposals:  # the random_walk proposal, as HybridRpgm.step computes it
            g = state.rp_xy_m.shape[1]
            u = rng.uniform("mobility.step", (g + k, 3))[:, g:]
            walk = polar(model.step_max_m * u[..., 0], 2 * math.pi * u[..., 1])
            offset = (state.user_xy_m - at_group(state.rp_xy_m, state.user_group)) + walk
            dist2 = offset[..., 0] * offset[..., 0] + offset[..., 1] * offset[..., 1]
            beyond = (state.user_group >= 0) & (dist2 > D_G * D_G)
        new = model.step(state, rng)
        out.append(Slot(state, new, beyond))
        state = new
        rng.advance()
    return out


def _norm(v: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


P_JOIN, P_LEAVE = 0.3, 0.6
MEMBERSHIP = {"name": "distance_probabilistic",
              "params": {"radius_m": D_G, "p_join": P_JOIN, "p_leave": P_LEAVE}}  # fmt: skip


@pytest.fixture(scope="module")
def long_run() -> list[Slot]:
    model = _model(membership=MEMBERSHIP)
    return _run(model, range(100, 164), 500, proposals=True)


def _inside_area(xy: torch.Tensor, area=AREA) -> bool:
    return bool(((xy >= 0) & (xy <= torch.tensor(area))).all())


def test_nobody_leaves_the_area_or_enters_a_building(long_run) -> None:
    for t, s in enumerate(long_run):
        for xy in (s.after.user_xy_m, s.after.rp_xy_m):
            assert _inside_area(xy), t
            assert not bool(CITY.contains(xy).any()), t
        if t % 50 == 0:  # independently, with shapely
            pts = shapely.points(s.after.user_xy_m.reshape(-1, 2).double().numpy())
            assert not shapely.intersects(pts, UNION).any(), t


def test_speed_bounds(long_run) -> None:
    for s in long_run:
        step = _norm(s.after.user_xy_m - s.before.user_xy_m)
        walker = (s.before.user_group < 0) | s.after.extra["left"]
        assert bool((step[walker] <= V_DT + TOL).all())  # individuals: eq. (3)
        assert bool((step[~walker] <= 2 * V_DT + TOL).all())  # members: RP step + deviation step
        assert bool((_norm(s.after.rp_xy_m - s.before.rp_xy_m) <= V_DT + TOL).all())


def test_joins_only_individuals_within_dg_to_nearest_group(long_run) -> None:
    joins = eligible_total = 0
    for s in long_run:
        before, after = s.before.user_group, s.after.user_group
        joined, left = s.after.extra["joined"], s.after.extra["left"]
        assert torch.equal(before != after, joined | left)  # groups change by events only
        assert not bool((joined & left).any())
        dist = _norm(s.after.user_xy_m[:, :, None, :] - s.after.rp_xy_m[:, None, :, :])
        nearest_d, nearest = dist.min(-1)
        assert bool((before[joined] == -1).all())
        assert torch.equal(after[joined], nearest[joined])
        assert bool((nearest_d[joined] <= D_G + TOL).all())
        eligible = (before == -1) & (nearest_d <= D_G - TOL)
        joins += int((joined & eligible).sum())
        eligible_total += int(eligible.sum())
    assert eligible_total > 2000
    sd = math.sqrt(eligible_total * P_JOIN * (1 - P_JOIN))
    assert abs(joins - P_JOIN * eligible_total) < 4.5 * sd + 1


def test_leaves_only_beyond_dg_else_pulled_back(long_run) -> None:
    leaves = beyond_total = pulled_on_circle = pulled_total = 0
    for s in long_run:
        left = s.after.extra["left"]
        assert bool((s.before.user_group[left] >= 0).all())
        assert bool((s.after.user_group[left] == -1).all())
        assert not bool((left & ~s.beyond).any())
        leaves += int(left.sum())
        beyond_total += int(s.beyond.sum())
        pulled = s.beyond & ~left
        dev = _norm(s.after.extra["deviation_m"])
        pulled_on_circle += int((dev[pulled] - D_G).abs().lt(1e-3).sum())
        pulled_total += int(pulled.sum())
    assert beyond_total > 1000
    sd = math.sqrt(beyond_total * P_LEAVE * (1 - P_LEAVE))
    assert abs(leaves - P_LEAVE * beyond_total) < 4.5 * sd + 1
    # Pulled members land on the circle unless a building or a wall held them back.
    assert pulled_on_circle >= 0.8 * pulled_total


def test_deviation_is_the_offset_from_the_rp(long_run) -> None:
    for s in long_run[::25]:
        a = s.after
        member = a.user_group >= 0
        want = a.user_xy_m - at_group(a.rp_xy_m, a.user_group)
        assert torch.equal(a.extra["deviation_m"][member], want[member])
        assert not bool(a.extra["deviation_m"][~member].any())


def test_without_buildings_members_stay_within_dg() -> None:
    """Away from the walls nothing holds a member back: offsets never exceed d_g."""
    area = (1000.0, 1000.0)
    model = _model(_ctx(area=area, city=None), membership=MEMBERSHIP)
    run = _run(model, range(32), 200, proposals=True)
    checked = 0
    for s in run:
        a, b = s.after, s.before
        stay = (b.user_group >= 0) & (a.user_group >= 0)
        rp = at_group(a.rp_xy_m, a.user_group)
        far = ((rp > D_G + 10) & (rp < 1000 - D_G - 10)).all(-1)
        was_in = _norm(b.extra["deviation_m"]) <= D_G + 1e-3
        dev = _norm(a.extra["deviation_m"])
        ok = stay & far & was_in
        assert bool((dev[ok] <= D_G + 1e-3).all())
        pulled = ok & s.beyond
        torch.testing.assert_close(
            dev[pulled], torch.full_like(dev[pulled], D_G), atol=1e-3, rtol=0
        )
        checked += int(ok.sum())
    assert checked > 5000


def test_batching_is_bitwise_independent() -> None:
    model = _model()
    small = _run(model, [11, 12, 13], 200)
    big = _run(model, [5, 11, 6, 12, 7, 13, 8], 200)
    rows = [1, 3, 5]
    for s, b in zip(small, big):
        assert torch.equal(s.after.user_xy_m, b.after.user_xy_m[rows])
        assert torch.equal(s.after.user_group, b.after.user_group[rows])
        assert torch.equal(s.after.rp_xy_m, b.after.rp_xy_m[rows])
        for key, v in s.after.extra.items():
            assert torch.equal(v, b.after.extra[key][rows]), key


def test_same_seed_same_trajectory() -> None:
    a = _run(_model(), [7, 8, 9, 10], 100)
    b = _run(_model(), [7, 8, 9, 10], 100)
    for sa, sb in zip(a, b):
        assert torch.equal(sa.after.user_xy_m, sb.after.user_xy_m)
        assert torch.equal(sa.after.user_group, sb.after.user_group)
    c = _run(_model(), [7, 8, 9, 11], 100)
    assert not torch.equal(a[-1].after.user_xy_m[3], c[-1].after.user_xy_m[3])
    assert torch.equal(a[-1].after.user_xy_m[:3], c[-1].after.user_xy_m[:3])


def test_reset_layout() -> None:
    model = _model(deviation_max_m=12.0)
    s = model.reset(64, _rng(range(64)))
    want = torch.tensor([0] * 4 + [1] * 4 + [2] * 4 + [-1] * 10).expand(64, -1)
    assert torch.equal(s.user_group, want)
    for xy in (s.user_xy_m, s.rp_xy_m):
        assert _inside_area(xy) and not bool(CITY.contains(xy).any())
    assert bool((_norm(s.extra["deviation_m"][:, :12]) <= 12.0 + TOL).all())
    assert s.rp_xy_m.shape == (64, 3, 2)
    assert not s.extra["joined"].any() and not s.extra["left"].any()


def test_resample_variant() -> None:
    model = _model(deviation="resample", deviation_max_m=15.0)
    run = _run(model, range(32), 200)
    jumps = []
    for s in run:
        a, b = s.after, s.before
        assert _inside_area(a.user_xy_m) and not bool(CITY.contains(a.user_xy_m).any())
        assert not a.extra["left"].any()  # a fresh offset within 15 m < d_g never leaves
        stay = (b.user_group >= 0) & (a.user_group >= 0)
        step = _norm(a.user_xy_m - b.user_xy_m)
        assert bool((step[stay] <= V_DT + 2 * 15.0 + TOL).all())
        dev_change = _norm(a.extra["deviation_m"] - b.extra["deviation_m"])
        jumps.append(dev_change[stay])
    assert float(torch.cat(jumps).mean()) > 5.0  # redrawn each slot, not a slow walk
    wide = _run(_model(deviation="resample", deviation_max_m=40.0), range(8), 50)
    assert sum(int(s.after.extra["left"].sum()) for s in wide) > 0


def test_fixed_membership_never_changes_groups() -> None:
    run = _run(_model(membership={"name": "fixed", "params": {"radius_m": 15.0}}), range(16), 200)
    for s in run:
        assert torch.equal(s.after.user_group, s.before.user_group)


def test_no_groups_and_static_users() -> None:
    ctx = _ctx(layout=UserLayout(num_groups=0, group_size=1, num_individuals=7))
    run = _run(_model(ctx), range(8), 50)
    last = run[-1].after
    assert last.rp_xy_m.shape == (8, 0, 2) and bool((last.user_group == -1).all())
    assert _inside_area(last.user_xy_m) and not bool(CITY.contains(last.user_xy_m).any())
    static = StaticUsers(StaticUsers.Params(), _ctx())
    rng = _rng(range(8))
    s0 = static.reset(8, rng)
    s1 = static.step(s0, rng)
    assert torch.equal(s0.user_xy_m, s1.user_xy_m) and torch.equal(s0.user_group, s1.user_group)
    assert not bool(CITY.contains(s0.user_xy_m).any())


def test_a_city_without_room_is_an_error() -> None:
    ctx = _ctx(city=CityGeometry.from_buildings([Building(box(0, 0, 150, 120), 10.0)]))
    with pytest.raises(RuntimeError, match="cover"):
        _model(ctx).reset(2, _rng([1, 2]))


@pytest.mark.parametrize(
    ("name", "params"),
    [
        ("hybrid_rpgm", None),
        ("hybrid_rpgm", {"deviation": "resample", "deviation_max_m": 25.0}),
        ("hybrid_rpgm", {"membership": {"name": "fixed", "params": {}}}),
        ("static", None),
    ],
)
def test_contract(name, params) -> None:
    check_mobility(name, params, num_slots=40)
