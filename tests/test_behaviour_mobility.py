"""User mobility against the paper's laws, measured on a simulation with the test's constants.

The mobility model (``hybrid_rpgm``) runs alone, in a city-free world (no building rejects a
step and biases the laws); movers within ``v dt`` of a wall are left out (a reflection changes
the displacement). The constants are the paper's (``scenarios/paper.yaml``), written here and
passed to the model (not read from it): ``r_d^max = 2 m/s``, ``dt = 1 s``, ``d_g = 20 m``,
``p_join = p_leave = 0.5``, area 300 m, 3 groups of 4 and 10 individuals.

- Free movers (individuals, eq. 3): step length ~ U[0, v dt] (Kolmogorov-Smirnov), heading
  uniform (KS on the angle and the Rayleigh test of the mean resultant length).
- Group reference points (eq. 1): the same two laws.
- Members follow their RP: a member that stays in its group moves by its RP's displacement
  plus a deviation step of at most ``v dt``; the regression slope of the members' steps on
  their RP's is 1; members stay within ``d_g`` of their RP.
- ``deviation: resample`` (the literal eq. (2)): a member's new offset is a fresh point
  uniform in the disc of radius ``deviation_max_m``, independent of its last one.
- Join and leave: only individuals join, only members leave, nobody does both in one slot.

Each test runs its own short simulation (well under a second): a shared module fixture would
make mutmut credit the simulation to the first test only and run no other test on a mutant of
the model. The seeds are fixed, so each test gives the same verdict on every run; the
thresholds (p > 1e-3) reject a wrong law by orders of magnitude (a quarter speed gives p ~ 0).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import shapely
import torch
from scipy import stats
from shapely.geometry import box

from aeronet.city.geometry import CityGeometry
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, Building, MobilityState, UserLayout, WorldSpec
from aeronet.mobility.hybrid import _ROUNDS, HybridRpgm, _first_free

ROOT = Path(__file__).resolve().parents[1]
V_MPS, DT_S, D_G_M, AREA_M = 2.0, 1.0, 20.0, 300.0
STEP_M = V_MPS * DT_S
PAPER = {
    "speed_max_mps": V_MPS,
    "deviation": "random_walk",
    "deviation_max_m": D_G_M,
    "membership": {"name": "distance_probabilistic",
                   "params": {"radius_m": D_G_M, "p_join": 0.5, "p_leave": 0.5}},
}  # fmt: skip
LAYOUT = UserLayout(num_groups=3, group_size=4, num_individuals=10)
P_MIN = 1e-3
NUM_ENVS, SLOTS = 32, 40


def model(area=(AREA_M, AREA_M), layout=LAYOUT, city=None, dtype=torch.float32, dt=DT_S,
          **params):  # fmt: skip
    world = WorldSpec(area_m=area, dt_s=dt, horizon_slots=SLOTS + 5, altitude_m=100.0,
                      num_uavs=1, layout=layout, dtype=dtype)  # fmt: skip
    return HybridRpgm(HybridRpgm.Params.model_validate({**PAPER, **params}),
                      BuildContext(world=world, city=city))  # fmt: skip


def rng_for(num_envs: int, seed: int = 7) -> BatchedRNG:
    rng = BatchedRNG(num_envs)
    rng.reseed(torch.arange(num_envs, dtype=torch.int64) + 1000 * seed)
    return rng


def simulate(m: HybridRpgm, num_envs: int = NUM_ENVS, slots: int = SLOTS) -> list[dict]:
    """``slots`` steps of ``m`` as the simulator runs them (one RNG slot each): per slot the
    state before and after (float64 copies), and the step's ``extra``."""
    rng = rng_for(num_envs)
    state = m.reset(num_envs, rng)
    out = []
    for _ in range(slots):
        rng.advance()
        new = m.step(state, rng)
        out.append(
            {"xy0": state.user_xy_m.double(), "group0": state.user_group.clone(),
             "rp0": state.rp_xy_m.double(), "xy1": new.user_xy_m.double(),
             "group1": new.user_group.clone(), "rp1": new.rp_xy_m.double(),
             "joined": new.extra["joined"], "left": new.extra["left"]}
        )  # fmt: skip
        state = MobilityState(new.user_xy_m, new.user_group, new.rp_xy_m, new.extra)
    return out


@pytest.fixture
def slots() -> list[dict[str, torch.Tensor]]:
    return simulate(model())


def away_from_walls(xy: torch.Tensor, margin: float = STEP_M) -> torch.Tensor:
    return ((xy > margin) & (xy < AREA_M - margin)).all(-1)


def rp_of(rp: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
    return torch.gather(rp, 1, group.clamp(min=0)[..., None].expand(-1, -1, 2))


def check_uniform_heading(d: torch.Tensor) -> None:
    """``d (N, 2)``: headings uniform on the circle (KS and Rayleigh)."""
    heading = torch.atan2(d[:, 1], d[:, 0]).numpy()
    ks = stats.kstest(heading, stats.uniform(-math.pi, 2 * math.pi).cdf)
    assert ks.pvalue > P_MIN, ks
    # Rayleigh test: no preferred direction <=> small mean resultant length R; p ~ exp(-n R^2).
    n = len(heading)
    r = math.hypot(float(torch.cos(torch.from_numpy(heading)).mean()),
                   float(torch.sin(torch.from_numpy(heading)).mean()))  # fmt: skip
    assert math.exp(-n * r * r) > P_MIN, (n, r)


def check_independent(a: torch.Tensor, b: torch.Tensor, bins: int = 4) -> None:
    """``a, b (N,)`` in ``[0, 1)``: independent (chi-square on the ``bins x bins`` table of
    their quantile cells; a perfectly dependent pair fills the diagonal only)."""
    ia = (a * bins).long().clamp(0, bins - 1)
    ib = (b * bins).long().clamp(0, bins - 1)
    table = torch.bincount(ia * bins + ib, minlength=bins * bins).reshape(bins, bins)
    chi2 = stats.chi2_contingency(table.numpy())
    assert chi2.pvalue > P_MIN, (chi2, table)


def check_step_law(d: torch.Tensor) -> None:
    """``d (N, 2)`` displacements: lengths ~ U[0, v dt], headings uniform on the circle, the
    two independent."""
    assert d.shape[0] > 2000
    length = torch.sqrt((d**2).sum(-1))
    assert float(length.max()) <= STEP_M * (1 + 1e-5)
    ks = stats.kstest(length.numpy(), stats.uniform(0.0, STEP_M).cdf)
    assert ks.pvalue > P_MIN, ks
    check_uniform_heading(d)
    heading = torch.remainder(torch.atan2(d[:, 1], d[:, 0]), 2 * math.pi) / (2 * math.pi)
    check_independent(length / STEP_M, heading)


def check_uniform_in_disc(off: torch.Tensor, radius_m: float) -> None:
    """``off (N, 2)``: uniform in the disc of radius ``radius_m``: ``|off|^2 / R^2 ~ U[0, 1]``,
    the angle uniform, the two independent (equal-area cells of 4 rings x 4 sectors)."""
    r2 = (off**2).sum(-1) / radius_m**2
    assert float(r2.max()) <= 1 + 1e-3
    ks = stats.kstest(r2.numpy(), stats.uniform(0.0, 1.0).cdf)
    assert ks.pvalue > P_MIN, ks
    check_uniform_heading(off)
    angle = torch.remainder(torch.atan2(off[:, 1], off[:, 0]), 2 * math.pi) / (2 * math.pi)
    check_independent(r2, angle)


def test_free_movers_step_uniform_length_and_heading(slots) -> None:
    steps = []
    for s in slots:
        free = (s["group0"] < 0) & away_from_walls(s["xy0"])  # individuals when the slot began
        steps.append((s["xy1"] - s["xy0"])[free])
    check_step_law(torch.cat(steps))


def test_reference_points_step_as_eq1_says(slots) -> None:
    steps = []
    for s in slots:
        steps.append((s["rp1"] - s["rp0"])[away_from_walls(s["rp0"])])
    d = torch.cat(steps)
    assert float(torch.sqrt((d**2).sum(-1)).mean()) > 0.4 * STEP_M  # RPs are not frozen
    check_step_law(d)


def member_steps(s: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """(member step, its RP's step) ``(N, 2)`` of members that stayed in their group, away
    from the walls (member and RP)."""
    g0, g1 = s["group0"], s["group1"]
    rp_step = rp_of(s["rp1"] - s["rp0"], g0)
    rp_free = torch.gather(away_from_walls(s["rp0"]), 1, g0.clamp(min=0))
    keep = (g0 >= 0) & (g1 == g0) & away_from_walls(s["xy0"]) & rp_free
    return (s["xy1"] - s["xy0"])[keep], rp_step[keep]


def test_members_follow_their_reference_point(slots) -> None:
    pairs = [member_steps(s) for s in slots]
    m = torch.cat([p[0] for p in pairs])
    r = torch.cat([p[1] for p in pairs])
    assert m.shape[0] > 1000
    # RP step plus a deviation step of at most v dt (the projection onto d_g never lengthens it).
    dev = torch.sqrt(((m - r) ** 2).sum(-1))
    assert float(dev.max()) <= STEP_M * (1 + 1e-4)
    # Least-squares slope of the members' steps on their RP's steps (both axes): 1 if members
    # move with the RP, 0 if they ignore it.
    slope = float((m * r).sum() / (r * r).sum())
    assert 0.85 < slope < 1.15, slope
    for s in slots:
        member = s["group1"] >= 0
        off = torch.sqrt(((s["xy1"] - rp_of(s["rp1"], s["group1"])) ** 2).sum(-1))[member]
        assert float(off.max()) <= D_G_M * (1 + 1e-4)


def test_the_groups_change_by_join_and_leave(slots) -> None:
    """With p_join = p_leave = 0.5 users do join and leave during the run (membership is live);
    only individuals (since the slot began) join, only members leave, nobody does both in one
    slot, and the flags say exactly who changed. A leaver leaves because its proposed offset
    (its offset plus its walk step) is beyond d_g, and it takes that walk step: it ends the
    slot beyond d_g from where its RP was (away from the walls)."""
    joined = left = 0
    for s in slots:
        g0, g1 = s["group0"], s["group1"]
        assert torch.equal(s["joined"], (g0 < 0) & (g1 >= 0))
        assert torch.equal(s["left"], (g0 >= 0) & (g1 < 0))
        leaver = s["left"] & away_from_walls(s["xy0"])
        away = torch.sqrt(((s["xy1"] - rp_of(s["rp0"], g0)) ** 2).sum(-1))[leaver]
        assert bool((away > D_G_M * (1 - 1e-5)).all()), away
        assert torch.equal(g1[(g0 >= 0) & (g1 >= 0)], g0[(g0 >= 0) & (g1 >= 0)])  # no switch
        joined, left = joined + int(s["joined"].sum()), left + int(s["left"].sum())
    assert joined > 20 and left > 20, (joined, left)


R_RESAMPLE_M = 1.5  # below v dt: a member's step is RP step + (new - old offset), often > R


def test_resample_deviation_is_a_fresh_point_in_the_disc() -> None:
    """``deviation: resample`` (eq. 2): after each step a member sits at its RP plus a point
    uniform in the disc of radius R (|offset|^2 / R^2 ~ U[0, 1], uniform angle), drawn afresh
    (no correlation with the last offset). Nobody joins (``p_join = 0``): a joiner starts up
    to d_g away and catches up under the step cap, which is not the law checked here."""
    never_join = {"name": "distance_probabilistic", "params": {"radius_m": D_G_M, "p_join": 0.0}}
    m = model(deviation="resample", deviation_max_m=R_RESAMPLE_M, membership=never_join)
    sl = simulate(m)
    new_off, old_off = [], []
    for s in sl:
        g0, g1 = s["group0"], s["group1"]
        keep = (g0 >= 0) & (g1 == g0)
        keep &= torch.gather(away_from_walls(s["rp1"], R_RESAMPLE_M + STEP_M), 1, g0.clamp(min=0))
        new_off.append((s["xy1"] - rp_of(s["rp1"], g1))[keep])
        old_off.append((s["xy0"] - rp_of(s["rp0"], g0))[keep])
    new, old = torch.cat(new_off), torch.cat(old_off)
    assert new.shape[0] > 3000
    check_uniform_in_disc(new, R_RESAMPLE_M)
    corr = float((new * old).sum() / torch.sqrt((new**2).sum() * (old**2).sum()))
    assert abs(corr) < 0.1, corr  # a random walk of the offset gives ~ 1


def test_individuals_only_world() -> None:
    """No groups: every user is an individual moving by eq. (3); the state stays well formed."""
    m = model(layout=UserLayout(num_groups=0, group_size=4, num_individuals=60))
    sl = simulate(m, slots=20)
    steps = []
    for s in sl:
        assert s["rp1"].shape == (NUM_ENVS, 0, 2)
        assert bool((s["group1"] == -1).all())
        assert not s["joined"].any() and not s["left"].any()
        steps.append((s["xy1"] - s["xy0"])[away_from_walls(s["xy0"])])
    check_step_law(torch.cat(steps))
    rng = rng_for(2)
    state = m.reset(2, rng)
    rng.advance()
    new = m.step(state, rng)
    assert set(new.extra) == {"deviation_m", "joined", "left"}
    assert torch.equal(new.extra["deviation_m"], torch.zeros_like(new.user_xy_m))
    assert new.extra["joined"].dtype == torch.bool and new.extra["left"].dtype == torch.bool
    assert new.user_group is not state.user_group  # a copy, not the caller's tensor


def test_reset_in_a_rectangular_float64_world() -> None:
    """Reset uses both sides of a non-square area and the world's dtype."""
    area = (300.0, 60.0)
    m = model(area=area, dtype=torch.float64)
    state = m.reset(16, rng_for(16))
    assert state.user_xy_m.dtype == torch.float64 and state.rp_xy_m.dtype == torch.float64
    for xy in (state.user_xy_m, state.rp_xy_m):
        assert bool(((xy >= 0) & (xy <= torch.tensor(area, dtype=torch.float64))).all())
    ind = state.user_xy_m[:, 12:]
    assert float(ind[..., 0].max()) > 200.0  # x spans the long side
    assert abs(float(ind[..., 0].mean()) - 150.0) < 15 and abs(float(ind[..., 1].mean()) - 30) < 5


@pytest.mark.parametrize(
    "layout",
    [LAYOUT, UserLayout(num_groups=0, group_size=4, num_individuals=5),
     UserLayout(num_groups=2, group_size=3, num_individuals=0)],
    ids=["groups_and_individuals", "individuals_only", "groups_only"],
)  # fmt: skip
def test_reset_in_a_city_that_covers_the_area_fails_clearly(layout) -> None:
    """No free spot for an RP or an individual: an error that says how many candidates (16
    rounds of 16) were tried, also when there are no RPs or no individuals to place."""
    city = CityGeometry.from_buildings([Building(box(-1, -1, 301, 301), 10.0)])
    message = (r"^could not place users outside buildings after 256 uniform candidates: "
               r"the buildings cover \(almost\) the whole area$")  # fmt: skip
    with pytest.raises(RuntimeError, match=message):
        model(city=city, layout=layout).reset(2, rng_for(2))


def test_reset_checks_the_number_of_environments() -> None:
    with pytest.raises(ValueError, match=r"^num_envs = 3 but the rng has 2 envs$"):
        model().reset(3, rng_for(2))


def test_reset_places_everybody_in_the_streets_of_a_dense_city() -> None:
    """At reset (the paper's 49-building P.1410 city, 64 worlds): every user and RP inside the
    area and outside every footprint (checked with shapely), members within deviation_max_m =
    20 m of their RP, the first G*S users in groups of S, the rest individuals."""
    from aeronet.config import load_scenario
    from aeronet.core.simulator import build_city

    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml")
    city = build_city(scenario, torch.device("cpu"), torch.float32)
    mob = model(city=city).reset(64, rng_for(64))
    union = shapely.union_all([b.footprint for b in city.buildings])
    for xy in (mob.user_xy_m, mob.rp_xy_m):
        pts = xy.double().reshape(-1, 2)
        assert bool(((pts >= 0) & (pts <= AREA_M)).all())
        assert not shapely.intersects(shapely.points(pts.numpy()), union).any()
    group = mob.user_group
    assert group[:, :12].tolist() == [[k // 4 for k in range(12)]] * 64
    assert bool((group[:, 12:] == -1).all())
    off = torch.sqrt(((mob.user_xy_m[:, :12] - rp_of(mob.rp_xy_m, group[:, :12])) ** 2).sum(-1))
    assert float(off.max()) <= D_G_M + 1e-4
    # Placement is spread over the area (not stuck at the first candidate's corner).
    ind = mob.user_xy_m[:, 12:].double().reshape(-1, 2) / AREA_M
    assert abs(float(ind.mean()) - 0.5) < 0.05 and float(ind.std()) > 0.25


def test_nobody_walks_into_a_building_of_the_dense_city() -> None:
    """20 slots in the paper's city (16 worlds): every user and RP stays in the area and out of
    every footprint (shapely), individuals step at most v dt, members at most 2 v dt (their
    RP's step plus the deviation's); many moves start within a step of a wall (the rejection
    is exercised)."""
    from aeronet.config import load_scenario
    from aeronet.core.simulator import build_city

    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml")
    city = build_city(scenario, torch.device("cpu"), torch.float32)
    union = shapely.union_all([b.footprint for b in city.buildings])
    sl = simulate(model(city=city), num_envs=16, slots=20)
    near = 0
    for s in sl:
        for xy in (s["xy1"], s["rp1"]):
            pts = xy.reshape(-1, 2)
            assert bool(((pts >= 0) & (pts <= AREA_M)).all())
            assert not shapely.intersects(shapely.points(pts.numpy()), union).any()
        step = torch.sqrt(((s["xy1"] - s["xy0"]) ** 2).sum(-1))
        ind = s["group0"] < 0
        assert float(step[ind].max()) <= STEP_M * (1 + 1e-4)
        assert float(step[~ind].max()) <= 2 * STEP_M * (1 + 1e-4)
        dist = shapely.distance(shapely.points(s["xy0"].reshape(-1, 2).numpy()), union)
        near += int((dist < STEP_M).sum())
    assert near > 100, near


# ----------------------------------------------------------------------------------------
# Reset placement: the candidate search and the initial state
# ----------------------------------------------------------------------------------------
SIDE_M = 299.9  # not a float32 number (float32(299.9) < 299.9): the test runs in float64


def scripted(rounds: list[list[list[tuple[float, float]]]]):
    """A ``propose`` for :func:`_first_free` (one world) that returns hand-written candidates
    ``rounds[r][entity][candidate]`` (later rounds: all outside the area) and counts its calls."""
    calls = []
    outside = [[(-1.0, -1.0)] * len(rounds[0][0])] * len(rounds[0])

    def propose(r: int) -> torch.Tensor:
        calls.append(r)
        return torch.tensor([rounds[r] if r < len(rounds) else outside], dtype=torch.float64)

    return propose, calls


def test_first_free_takes_the_first_candidate_inside_the_area_round_by_round() -> None:
    """The area is closed ([0, side], both ends valid, in the candidates' own float64); a
    candidate's first valid pick is kept; an entity with no valid candidate in a round gets
    the first valid one of a later round; the search stops once every entity has one; an
    entity that never gets one is reported as not found."""
    area = (SIDE_M, SIDE_M)
    round0 = [[(-1.0, 1.0), (0.0, SIDE_M), (0.5, 0.5)],  # entity 0: the 2nd is on the edge
              [(-1e-9, 5.0), (5.0, SIDE_M + 1e-9), (SIDE_M * 2, 1.0)]]  # fmt: skip
    round1 = [[(0.5, 0.5), (1.0, 1.0), (2.0, 2.0)],
              [(SIDE_M + 1.0, 1.0), (0.5, 0.5), (3.0, 3.0)]]  # fmt: skip
    propose, calls = scripted([round0, round1])
    xy, found = _first_free(propose, area, None)
    assert xy.tolist() == [[[0.0, SIDE_M], [0.5, 0.5]]]
    assert found.tolist() == [[True, True]]
    assert calls == [0, 1]  # stops once every entity has a spot
    # A third entity that is never valid: the others as before, it is not found.
    never = [(-1.0, 1.0), (1.0, -1.0), (SIDE_M + 1.0, 1.0)]
    propose, calls = scripted([[*round0, never], [*round1, never]])
    xy, found = _first_free(propose, area, None)
    assert xy[0, :2].tolist() == [[0.0, SIDE_M], [0.5, 0.5]]
    assert found.tolist() == [[True, True, False]]
    assert len(calls) == _ROUNDS


def test_reset_state_members_uniform_in_the_disc_around_their_rp() -> None:
    """The initial state (free world, 256 worlds): users ``0 .. G*S-1`` in group ``k // S``
    (int64), the rest individuals; ``extra`` holds the members' actual offsets from their RP
    (zero for individuals) and all-False bool join/leave flags; members whose RP is at least
    ``deviation_max_m`` from the walls (no candidate of theirs falls outside) are uniform in
    the disc of that radius around it."""
    num_envs = 256
    state = model().reset(num_envs, rng_for(num_envs))
    g, s, k = LAYOUT.num_groups, LAYOUT.group_size, 22
    assert state.user_group.dtype == torch.int64
    assert state.user_group.tolist() == [[i // s for i in range(g * s)] + [-1] * 10] * num_envs
    assert set(state.extra) == {"deviation_m", "joined", "left"}
    for flag in ("joined", "left"):
        assert state.extra[flag].dtype == torch.bool and state.extra[flag].shape == (num_envs, k)
        assert not state.extra[flag].any()
    xy, rp = state.user_xy_m, state.rp_xy_m
    assert bool(((xy >= 0) & (xy <= AREA_M)).all() and ((rp >= 0) & (rp <= AREA_M)).all())
    off = xy[:, : g * s] - rp.repeat_interleave(s, 1)
    dev = state.extra["deviation_m"]
    assert torch.allclose(dev[:, : g * s], off, atol=1e-4)
    assert torch.equal(dev[:, g * s :], torch.zeros_like(dev[:, g * s :]))
    inner = away_from_walls(rp, D_G_M).repeat_interleave(s, 1)
    assert int(inner.sum()) > 2000
    check_uniform_in_disc(off[inner].double(), D_G_M)


def test_reset_finds_the_few_free_spots_of_a_nearly_covered_city() -> None:
    """One building covers all but a 15 m strip along the bottom (5 % of the area; a member's
    disc of 100 m is ~10 % free): everybody is still placed in the strip, members within the
    spread and never left on their RP for want of a candidate (the search goes on for up to
    16 rounds of fresh candidates: ~1e-11 of a member's 256 candidates all fail, 20 % of 16)."""
    city = CityGeometry.from_buildings([Building(box(-1, 15, 301, 301), 10.0)])
    spread = 100.0
    state = model(city=city, deviation_max_m=spread).reset(8, rng_for(8))
    for xy in (state.user_xy_m, state.rp_xy_m):
        assert bool(((xy >= 0) & (xy <= AREA_M)).all())
        assert bool((xy[..., 1] < 15).all())
    g, s = LAYOUT.num_groups, LAYOUT.group_size
    off = state.user_xy_m[:, : g * s] - rp_of(state.rp_xy_m, state.user_group[:, : g * s])
    dist = torch.sqrt((off**2).sum(-1))
    assert float(dist.max()) <= spread * (1 + 1e-5)
    assert float(dist.min()) > 0  # nobody fell back onto its RP


def test_a_float64_world_draws_in_float64() -> None:
    """A float64 world's reset and step draw at float64 resolution: an RP's or individual's
    coordinate over the side is not a float32 uniform (those are odd multiples of 2^-25), and
    members' offsets and individuals' steps are not float32 numbers."""
    m = model(dtype=torch.float64)
    rng = rng_for(16)
    state = m.reset(16, rng)
    g, s = LAYOUT.num_groups, LAYOUT.group_size
    for xy in (state.rp_xy_m, state.user_xy_m[:, g * s :]):
        q = (xy / AREA_M) * 2.0**24
        on_grid = (q - torch.floor(q) - 0.5).abs() < 1e-6
        assert float(on_grid.double().mean()) < 0.1
    dev = state.user_xy_m[:, : g * s] - rp_of(state.rp_xy_m, state.user_group[:, : g * s])
    assert float(((dev - dev.float().double()).abs() > 1e-11).double().mean()) > 0.9
    rng.advance()
    new = m.step(state, rng)
    free = (state.user_group < 0) & away_from_walls(state.user_xy_m)
    d = (new.user_xy_m - state.user_xy_m)[free]
    assert d.shape[0] > 100
    assert float(((d - d.float().double()).abs() > 1e-11).double().mean()) > 0.9


# ----------------------------------------------------------------------------------------
# One step, on hand-built states
# ----------------------------------------------------------------------------------------
def lagging_state(num_envs: int, lag_m: float, dtype=torch.float64) -> MobilityState:
    """One group of one member; world e's member is ``lag_m`` from its RP (at the centre), in
    direction ``2 pi e / num_envs``."""
    angle = torch.arange(num_envs, dtype=dtype) * (2 * math.pi / num_envs)
    rp = torch.full((num_envs, 1, 2), AREA_M / 2, dtype=dtype)
    xy = rp + lag_m * torch.stack((torch.cos(angle), torch.sin(angle)), -1)[:, None]
    group = torch.zeros((num_envs, 1), dtype=torch.int64)
    return MobilityState(xy, group, rp, {})


KEEP = {"name": "distance_probabilistic", "params": {"radius_m": D_G_M, "p_join": 0.0,
                                                       "p_leave": 0.0}}  # fmt: skip


@pytest.mark.parametrize(
    ("params", "speed", "dt", "lag", "cap"),
    [({"deviation": "random_walk"}, 2.0, 0.5, 60.0, 2 * 2.0 * 0.5),
     ({"deviation": "random_walk"}, 2.0, 1.0, 60.0, 2 * 2.0),
     ({"deviation": "random_walk"}, 0.1, 1.0, D_G_M + 0.6, 2 * 0.1),
     ({"deviation": "resample", "deviation_max_m": D_G_M}, 2.0, 1.0, 100.0, 2.0 + 2 * D_G_M)],
    ids=["random_walk_dt_half", "random_walk", "random_walk_sub_metre", "resample"],
)  # fmt: skip
def test_a_member_far_behind_its_rp_closes_in_at_the_step_cap(params, speed, dt, lag, cap):
    """A member that lags behind its RP (farther than d_g, e.g. after a building held it back)
    and does not leave moves toward it by exactly the step cap: ``2 v dt`` for the random walk
    (the RP's step plus the deviation's), ``v dt + 2 deviation_max_m`` for resample; in every
    direction (16 worlds), for a cap below a metre too."""
    m = model(layout=UserLayout(num_groups=1, group_size=1, num_individuals=0),
              dtype=torch.float64, dt=dt, speed_max_mps=speed, membership=KEEP, **params)  # fmt: skip
    state = lagging_state(16, lag)
    rng = rng_for(16)
    rng.advance()
    new = m.step(state, rng)
    assert torch.equal(new.user_group, state.user_group)
    step = (new.user_xy_m - state.user_xy_m)[:, 0]
    length = torch.sqrt((step**2).sum(-1))
    assert torch.allclose(length, torch.full_like(length, cap), rtol=1e-9), length
    toward = (state.rp_xy_m - state.user_xy_m)[:, 0]
    assert bool(((step * toward).sum(-1) > 0).all())  # closer to the RP


@pytest.mark.parametrize(("retries", "shrink", "stuck"), [(0, 0.5, 0.5), (1, 1.0, 0.25)])
def test_a_mover_against_a_wall_retries_as_configured(retries, shrink, stuck) -> None:
    """Individuals 1 mm above a long building's face (4096 of them): about half head into it
    and are blocked. With ``retries = 0`` they stay put (half of all movers); with one retry of
    the full length (``shrink = 1``) in a direction independent of the heading, half of those
    get away, so a quarter stay put and the movers that moved have steps ~ U[0, v dt]."""
    city = CityGeometry.from_buildings([Building(box(0, 0, AREA_M, 150), 10.0)])
    m = model(layout=UserLayout(num_groups=0, group_size=1, num_individuals=64), city=city,
              retries=retries, shrink=shrink)  # fmt: skip
    num_envs = 64
    x = torch.linspace(20.0, 280.0, 64)
    xy = torch.stack((x, torch.full_like(x, 150.001)), -1).expand(num_envs, -1, -1).clone()
    state = MobilityState(xy, torch.full((num_envs, 64), -1), torch.zeros(num_envs, 0, 2), {})
    rng = rng_for(num_envs)
    rng.advance()
    new = m.step(state, rng)
    d = (new.user_xy_m - xy).reshape(-1, 2)
    length = torch.sqrt((d**2).sum(-1))
    assert bool((new.user_xy_m[..., 1] > 150).all())
    assert abs(float((length == 0).double().mean()) - stuck) < 0.05
    moved = length[length > 0]
    ks = stats.kstest(moved.numpy(), stats.uniform(0.0, STEP_M).cdf)
    assert ks.pvalue > P_MIN, ks


def test_step_reports_each_members_actual_offset() -> None:
    """After every step (paper world, 10 slots): ``extra`` has exactly the deviation and the
    bool join/leave flags; ``deviation_m`` is each member's actual offset from its RP (group 0
    included) and zero for individuals. The membership rule gets the model's build context."""
    m = model()
    assert m.membership.ctx.world.layout == LAYOUT
    rng = rng_for(8)
    state = m.reset(8, rng)
    for _ in range(10):
        rng.advance()
        state = m.step(state, rng)
        assert set(state.extra) == {"deviation_m", "joined", "left"}
        assert state.extra["joined"].dtype == torch.bool and state.extra["left"].dtype == torch.bool
        member = state.user_group >= 0
        off = state.user_xy_m - rp_of(state.rp_xy_m, state.user_group)
        dev = state.extra["deviation_m"]
        assert torch.allclose(dev[member], off[member], atol=1e-4)
        assert torch.equal(dev[~member], torch.zeros_like(dev[~member]))
        assert bool((state.user_group == 0).any())
