"""User mobility against the paper's laws, measured on a simulation with the test's constants.

A city-free world (``city: explicit`` with no buildings) so that no building rejects a step
and biases the laws; movers within ``v dt`` of a wall are left out (a reflection changes the
displacement). The constants are the scenario's, written here (not read from the model):
``r_d^max = 2 m/s`` (``scenarios/paper.yaml``), ``dt = 1 s``, ``d_g = 20 m``, area 300 m.

- Free movers (individuals, eq. 3): step length ~ U[0, v dt] (Kolmogorov-Smirnov), heading
  uniform (KS on the angle and the Rayleigh test of the mean resultant length).
- Group reference points (eq. 1): the same two laws.
- Members follow their RP: a member that stays in its group moves by its RP's displacement
  plus a deviation step of at most ``v dt``; the regression slope of the members' steps on
  their RP's is 1; members stay within ``d_g`` of their RP.

The seeds are fixed, so each test gives the same verdict on every run; the thresholds
(p > 1e-3) reject a wrong law by orders of magnitude (a quarter speed gives p ~ 0).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from scipy import stats

from aeronet.core.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
V_MPS, DT_S, D_G_M, AREA_M = 2.0, 1.0, 20.0, 300.0
STEP_M = V_MPS * DT_S
P_MIN = 1e-3
NUM_ENVS, SLOTS = 32, 40


def free_world() -> Simulator:
    overrides = ["city={name: explicit}", f"world.horizon_slots={SLOTS + 5}"]
    return Simulator.from_scenario(ROOT / "scenarios" / "paper.yaml", NUM_ENVS, overrides)


@pytest.fixture(scope="module")
def slots() -> list[dict[str, torch.Tensor]]:
    sim = free_world()
    assert sim.scenario.world.dt_s == DT_S and sim.scenario.world.area_m[0] == AREA_M
    out = []
    for _ in range(SLOTS):
        before = {
            "xy": sim.mob.user_xy_m.double().clone(),
            "group": sim.mob.user_group.clone(),
            "rp": sim.mob.rp_xy_m.double().clone(),
        }
        sim.step(torch.zeros(NUM_ENVS, sim.num_uavs, 2))
        after = {
            "xy": sim.mob.user_xy_m.double().clone(),
            "group": sim.mob.user_group.clone(),
            "rp": sim.mob.rp_xy_m.double().clone(),
        }
        out.append(
            {**{f"{k}0": v for k, v in before.items()}, **{f"{k}1": v for k, v in after.items()}}
        )
    return out


def away_from_walls(xy: torch.Tensor) -> torch.Tensor:
    return ((xy > STEP_M) & (xy < AREA_M - STEP_M)).all(-1)


def check_step_law(d: torch.Tensor) -> None:
    """``d (N, 2)`` displacements: lengths ~ U[0, v dt], headings uniform on the circle."""
    assert d.shape[0] > 2000
    length = torch.sqrt((d**2).sum(-1))
    assert float(length.max()) <= STEP_M * (1 + 1e-5)
    ks = stats.kstest(length.numpy(), stats.uniform(0.0, STEP_M).cdf)
    assert ks.pvalue > P_MIN, ks
    heading = torch.atan2(d[:, 1], d[:, 0]).numpy()
    ks = stats.kstest(heading, stats.uniform(-math.pi, 2 * math.pi).cdf)
    assert ks.pvalue > P_MIN, ks
    # Rayleigh test: no preferred direction <=> small mean resultant length R; p ~ exp(-n R^2).
    n = len(heading)
    r = math.hypot(float(torch.cos(torch.from_numpy(heading)).mean()),
                   float(torch.sin(torch.from_numpy(heading)).mean()))  # fmt: skip
    assert math.exp(-n * r * r) > P_MIN, (n, r)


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
    idx = g0.clamp(min=0)[..., None].expand(-1, -1, 2)
    rp_step = torch.gather(s["rp1"] - s["rp0"], 1, idx)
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
        rp = torch.gather(s["rp1"], 1, s["group1"].clamp(min=0)[..., None].expand(-1, -1, 2))
        off = torch.sqrt(((s["xy1"] - rp) ** 2).sum(-1))[member]
        assert float(off.max()) <= D_G_M * (1 + 1e-4)


def test_the_groups_change_by_join_and_leave(slots) -> None:
    """With p_join = p_leave = 0.5 users do join and leave during the run (membership is live)."""
    joined = sum(int(((s["group0"] < 0) & (s["group1"] >= 0)).sum()) for s in slots)
    left = sum(int(((s["group0"] >= 0) & (s["group1"] < 0)).sum()) for s in slots)
    assert joined > 0 and left > 0, (joined, left)


def test_reset_places_everybody_in_the_streets_of_a_dense_city() -> None:
    """At reset (the paper's 49-building P.1410 city, 64 worlds): every user and RP inside the
    area and outside every footprint (checked with shapely), members within deviation_max_m =
    20 m of their RP, the first G*S users in groups of S, the rest individuals."""
    import shapely

    sim = Simulator.from_scenario(ROOT / "scenarios" / "paper.yaml", 64)
    union = shapely.union_all([b.footprint for b in sim.city.buildings])
    for xy in (sim.mob.user_xy_m, sim.mob.rp_xy_m):
        pts = xy.double().reshape(-1, 2)
        assert bool(((pts >= 0) & (pts <= AREA_M)).all())
        assert not shapely.intersects(shapely.points(pts.numpy()), union).any()
    group = sim.mob.user_group
    assert group[:, :12].tolist() == [[k // 4 for k in range(12)]] * 64
    assert bool((group[:, 12:] == -1).all())
    rp = torch.gather(sim.mob.rp_xy_m, 1, group[:, :12, None].expand(-1, -1, 2))
    off = torch.sqrt(((sim.mob.user_xy_m[:, :12] - rp) ** 2).sum(-1))
    assert float(off.max()) <= D_G_M + 1e-4
    # Placement is spread over the area (not stuck at the first candidate's corner).
    ind = sim.mob.user_xy_m[:, 12:].double().reshape(-1, 2) / AREA_M
    assert abs(float(ind.mean()) - 0.5) < 0.05 and float(ind.std()) > 0.25
