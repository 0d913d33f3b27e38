"""The baseline planners and the UAV start do what their docstrings say (own oracles).

- The k-means start (``uav.init: kmeans``) is the centroid of the users for one UAV, and for
  several UAVs a fixed point of Lloyd's algorithm (each centre is the mean of the users nearest
  to it), with no empty cluster.
- ``centroid`` flies at full speed ``v_max dt`` toward the users' centroid, and lands on it
  when it is within reach; with several UAVs each chases the k-means centre nearest to it.
- ``greedy`` picks the best candidate of a hand-built case (users far east: the full step
  east) and never a candidate whose path crosses a building taller than H.
- ``kmeans_hover`` never moves.

A city-free world (``city: explicit`` with no buildings) keeps the start off the
"start inside a tall building" rule and every link LoS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import LineString, box

from aeronet.core.simulator import Simulator
from aeronet.planners.base import make_planner

ROOT = Path(__file__).resolve().parents[1]
PAPER, MULTI = ROOT / "scenarios" / "paper.yaml", ROOT / "scenarios" / "multi_uav.yaml"
FREE = ["city={name: explicit}", "world.horizon_slots=30"]
V_MAX_DT_M = 16.0  # paper.yaml: v_max = 16 m/s, dt = 1 s


def sim_of(path: Path, num_envs: int = 4, extra: tuple[str, ...] = ()) -> Simulator:
    return Simulator.from_scenario(path, num_envs, [*FREE, *extra])


def test_kmeans_start_of_one_uav_is_the_users_centroid() -> None:
    sim = sim_of(PAPER)
    want = sim.mob.user_xy_m.double().mean(1)  # (E, 2)
    torch.testing.assert_close(sim.uav_xy_m[:, 0].double(), want, rtol=0, atol=1e-3)


def test_kmeans_start_of_several_uavs_is_a_good_kmeans_solution() -> None:
    sim = sim_of(MULTI, num_envs=3)
    for e in range(sim.num_envs):
        users = sim.mob.user_xy_m[e].double().numpy()
        start = sim.uav_xy_m[e].double().numpy()  # (3, 2)
        lab = ((users[:, None] - start[None]) ** 2).sum(-1).argmin(1)
        assert sorted(set(lab.tolist())) == [0, 1, 2]  # no empty cluster
        means = np.stack([users[lab == j].mean(0) for j in range(3)])
        np.testing.assert_allclose(start, means, atol=0.05)  # a Lloyd fixed point
        # Far better than one centre for all (the clusters are real).
        one = ((users - users.mean(0)) ** 2).sum()
        assert ((users - start[lab]) ** 2).sum() < 0.5 * one


def test_centroid_flies_at_full_speed_toward_the_users_centroid() -> None:
    sim = sim_of(PAPER)
    planner = make_planner("centroid", sim)
    sim.uav_xy_m[:] = torch.tensor([5.0, 290.0])  # far from the users' centroid
    centroid = sim.mob.user_xy_m.double().mean(1)
    a = planner.act().double()[:, 0]  # (E, 2)
    torch.testing.assert_close(a.norm(dim=-1), torch.full((4,), V_MAX_DT_M, dtype=torch.float64))
    direction = centroid - sim.uav_xy_m[:, 0].double()
    cos = (a * direction).sum(-1) / (a.norm(dim=-1) * direction.norm(dim=-1))
    assert bool((cos > 1 - 1e-6).all()), cos
    before = (sim.uav_xy_m[:, 0].double() - centroid).norm(dim=-1)
    sim.step(a)
    after = (sim.uav_xy_m[:, 0].double() - centroid).norm(dim=-1)
    # It got about v_max dt closer (the users' own moves shift the centroid by < 2 m).
    assert bool((before - after > V_MAX_DT_M - 2.5).all()), before - after
    # Within reach it lands on the centroid: the displacement is the difference itself.
    offset = torch.tensor([6.0, -8.0], dtype=torch.float64)  # 10 m < v_max dt
    sim.uav_xy_m[:] = (sim.mob.user_xy_m.double().mean(1) + offset)[:, None].to(sim.dtype)
    torch.testing.assert_close(
        planner.act().double()[:, 0], -offset.expand(4, 2), atol=1e-3, rtol=0
    )
    half = make_planner("centroid", sim, speed_fraction=0.5)
    sim.uav_xy_m[:] = torch.tensor([5.0, 290.0])
    torch.testing.assert_close(
        half.act().double()[:, 0].norm(dim=-1), torch.full((4,), 8.0, dtype=torch.float64)
    )


def test_centroid_with_several_uavs_chases_the_nearest_centre() -> None:
    """At the start the UAVs sit on the k-means centres: each UAV's nearest centre is its own,
    so nobody moves; moved 10 m off, each UAV flies straight back to its own centre."""
    sim = sim_of(MULTI, num_envs=2)
    planner = make_planner("centroid", sim)
    torch.testing.assert_close(planner.act(), torch.zeros_like(sim.uav_xy_m), atol=0.05, rtol=0)
    start = sim.uav_xy_m.clone()
    shift = torch.tensor([[8.0, 6.0], [-6.0, 8.0], [0.0, -10.0]])
    sim.uav_xy_m.copy_(start + shift)
    torch.testing.assert_close(planner.act(), -shift.expand(2, 3, 2), atol=0.05, rtol=0)


def greedy_case(buildings: str = "[]", users_at: tuple[float, float] = (260.0, 150.0)) -> Simulator:
    """One UAV at (150, 150); every user within 5 m of ``users_at`` (default far east)."""
    sim = Simulator.from_scenario(
        PAPER,
        1,
        ["world.horizon_slots=30", f"city={{name: explicit, params: {{buildings: {buildings}}}}}"],
    )
    sim.uav_xy_m[:] = torch.tensor([150.0, 150.0])
    g = torch.Generator().manual_seed(0)
    k = sim.num_users
    sim.mob.user_xy_m[:] = torch.tensor(users_at) + (torch.rand(1, k, 2, generator=g) - 0.5) * 10
    return sim


def test_greedy_picks_the_full_step_toward_the_users() -> None:
    sim = greedy_case()
    a = make_planner("greedy", sim).act()
    torch.testing.assert_close(a[0, 0], torch.tensor([V_MAX_DT_M, 0.0]), atol=1e-4, rtol=0)
    # With only half steps on offer it takes the half step east.
    a = make_planner("greedy", sim, step_fractions=[0.5]).act()
    torch.testing.assert_close(a[0, 0], torch.tensor([V_MAX_DT_M / 2, 0.0]), atol=1e-4, rtol=0)


@pytest.mark.parametrize(
    ("users_at", "heading"),
    [
        ((150.0, 260.0), (0.0, 1.0)),
        ((40.0, 40.0), (-(0.5**0.5), -(0.5**0.5))),
        ((150.0, 150.0), (0.0, 0.0)),  # right below the UAV: hovering is best
    ],
    ids=["north", "south-west", "below"],
)
def test_greedy_heads_for_the_users_whichever_way_they_are(users_at, heading) -> None:
    """The 8 headings are 45 degrees apart: users due north -> the full step north; users to
    the south-west -> the full step south-west."""
    sim = greedy_case(users_at=users_at)
    a = make_planner("greedy", sim).act()[0, 0]
    want = torch.tensor(heading) * V_MAX_DT_M
    torch.testing.assert_close(a, want.to(a.dtype), atol=1e-3, rtol=0)


def test_greedy_never_flies_through_a_tall_building() -> None:
    """A 150 m tower (taller than H = 100 m) just east of the UAV blocks the best moves: greedy
    takes another candidate whose path clears the tower, still not away from the users."""
    tower = (154.0, 140.0, 175.0, 160.0)
    sim = greedy_case(f"[{{rect: [{', '.join(map(str, tower))}], height_m: 150}}]")
    a = make_planner("greedy", sim).act()[0, 0].double()
    start = np.array([150.0, 150.0])
    path = LineString([start, start + a.numpy()])
    assert not shapely.intersects(path, box(*tower)), a
    assert float(a[0]) > -1e-4 and float(a.norm()) > 1.0, a  # it moves, and not away


@pytest.mark.parametrize("path", [PAPER, MULTI], ids=["paper", "multi_uav"])
def test_kmeans_hover_never_moves(path: Path) -> None:
    sim = sim_of(path, num_envs=2)
    planner = make_planner("kmeans_hover", sim)
    start = sim.uav_xy_m.clone()
    for _ in range(8):
        a = planner.act()
        assert torch.equal(a, torch.zeros_like(start))
        sim.step(a)
        assert torch.equal(sim.uav_xy_m, start)


def test_random_planner_is_uniform_in_the_speed_disc_and_seeded_per_episode() -> None:
    """Displacements uniform in the disc of radius v_max dt: (r / v_max dt)^2 ~ U[0, 1] and
    heading ~ U(-pi, pi] (Kolmogorov-Smirnov); the same episode seeds give the same draws."""
    from scipy import stats

    sim = sim_of(PAPER, num_envs=64)
    planner = make_planner("random", sim)
    draws = torch.stack([planner.act() for _ in range(40)]).double().reshape(-1, 2)
    r2 = ((draws**2).sum(-1) / V_MAX_DT_M**2).numpy()
    assert r2.max() <= 1.0 + 1e-6
    assert stats.kstest(r2, stats.uniform(0.0, 1.0).cdf).pvalue > 1e-3
    heading = torch.atan2(draws[:, 1], draws[:, 0]).numpy()
    assert stats.kstest(heading, stats.uniform(-np.pi, 2 * np.pi).cdf).pvalue > 1e-3
    # Reproducible per episode and independent across environments.
    again = make_planner("random", sim)
    first = again.act()
    assert torch.equal(first, draws.reshape(40, 64, 1, 2)[0].to(first.dtype))
    assert not torch.equal(first[0], first[1])
    # A new episode (new seeds) gives new draws; resetting the planner restarts its stream.
    sim.reset(seeds=torch.arange(64) + 1000)
    planner.reset(torch.ones(64, dtype=torch.bool))
    fresh = planner.act()
    assert not torch.equal(fresh, first)
    other = make_planner("random", sim)
    assert torch.equal(other.act(), fresh)


def test_random_planner_radius_and_heading_are_independent() -> None:
    """Uniform in the disc means the radius and the heading are independent: the share of
    draws with (r / v_max dt)^2 < 1/2 is the same (1/2) in each half of the circle."""
    sim = sim_of(PAPER, num_envs=64)
    planner = make_planner("random", sim)
    d = torch.stack([planner.act() for _ in range(40)]).double().reshape(-1, 2)  # 2560 draws
    inner = (d**2).sum(-1) / V_MAX_DT_M**2 < 0.5
    heading = torch.atan2(d[:, 1], d[:, 0])
    for half in (heading < 0, heading >= 0):  # binomial sd of each share: ~0.014
        assert abs(float(inner[half].double().mean()) - 0.5) < 0.06


def _kmeans_by_hand(pts: list, k: int, iterations: int) -> list:
    """The docstring's algorithm in plain Python: farthest-point traversal from the point
    nearest the centroid (ties to the lowest index), then Lloyd steps; an empty cluster keeps
    its centre."""

    def d2(p, q):
        return (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2

    mean = [sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts)]
    if k == 1:
        return [mean]
    cs = [min(pts, key=lambda p: d2(p, mean))]
    while len(cs) < k:
        far = max(range(len(pts)), key=lambda i: (min(d2(pts[i], c) for c in cs), -i))
        cs.append(pts[far])
    for _ in range(iterations):
        groups = [[] for _ in cs]
        for p in pts:
            groups[min(range(k), key=lambda j: (d2(p, cs[j]), j))].append(p)
        cs = [
            [sum(q[0] for q in g) / len(g), sum(q[1] for q in g) / len(g)] if g else c
            for g, c in zip(groups, cs)
        ]
    return cs


@pytest.mark.parametrize("iterations", [0, 1, 3, 20])
def test_kmeans_is_the_docstrings_algorithm(iterations: int) -> None:
    """Random layouts (batched), a far outlier (a one-user cluster) and repeated points (an
    empty cluster), against the plain-Python algorithm."""
    from aeronet.core.kmeans import kmeans

    g = torch.Generator().manual_seed(iterations)
    pts = torch.rand(5, 12, 2, generator=g, dtype=torch.float64) * 300.0
    pts[1, 0] = torch.tensor([5000.0, 5000.0], dtype=torch.float64)  # a singleton cluster
    pts[2, :] = pts[2, :1]  # all at one point but two: clusters may stay empty
    pts[2, 1] = pts[2, 0] + 50.0
    # found by search: a Lloyd step leaves a cluster with one user away from its centre
    lone = [[4, 2], [10, 7], [5, 7], [0, 5], [17, 5], [2, 13], [19, 3], [19, 20], [14, 4]]
    pts[3, :9] = torch.tensor(lone, dtype=torch.float64) * 10.0
    pts[3, 9:] = pts[3, :3]
    for k in (1, 3, 4, 6):
        got = kmeans(pts, k, iterations=iterations)
        for e in range(pts.shape[0]):
            want = _kmeans_by_hand(pts[e].tolist(), k, iterations)
            torch.testing.assert_close(got[e], torch.tensor(want, dtype=torch.float64))


def test_greedy_decides_each_environment_as_if_alone() -> None:
    """A batch of environments gives each the decision it gets on its own (no mixing of the
    candidate worlds across environments): users east in one, north in the other."""
    east, north = greedy_case(), greedy_case(users_at=(150.0, 260.0))
    both = Simulator.from_scenario(
        PAPER, 2, ["world.horizon_slots=30", "city={name: explicit, params: {buildings: []}}"]
    )
    both.uav_xy_m[:] = torch.tensor([150.0, 150.0])
    both.mob.user_xy_m[0] = east.mob.user_xy_m[0]
    both.mob.user_xy_m[1] = north.mob.user_xy_m[0]
    a = make_planner("greedy", both).act()
    torch.testing.assert_close(a[0], make_planner("greedy", east).act()[0], atol=1e-4, rtol=0)
    torch.testing.assert_close(a[1], make_planner("greedy", north).act()[0], atol=1e-4, rtol=0)
    assert float(a[0, 0, 0]) > 8.0 and float(a[1, 0, 1]) > 8.0  # east, north


def test_centroid_with_two_uavs_chases_each_uavs_nearest_centre() -> None:
    """Two UAVs (the several-UAV rule from U = 2 on), and UAVs that all sit near the *same*
    centre: each heads for the centre nearest to *it* (not for the UAV nearest each centre)."""
    from aeronet.core.kmeans import kmeans

    sim = sim_of(MULTI, num_envs=2, extra=("uav.count=2",))
    planner = make_planner("centroid", sim)
    torch.testing.assert_close(planner.act(), torch.zeros_like(sim.uav_xy_m), atol=0.05, rtol=0)
    sim.uav_xy_m.copy_(sim.uav_xy_m.flip(1).clone())  # swapped: each still sits on a centre
    torch.testing.assert_close(planner.act(), torch.zeros_like(sim.uav_xy_m), atol=0.05, rtol=0)
    sim3 = sim_of(MULTI, num_envs=2)
    centres = kmeans(sim3.mob.user_xy_m.double(), 3)
    near = centres[:, :1] + torch.tensor([[[3.0, 0.0], [0.0, 3.0], [-3.0, 0.0]]]).double()
    sim3.uav_xy_m.copy_(near.to(sim3.uav_xy_m.dtype))
    a = make_planner("centroid", sim3).act().double()
    torch.testing.assert_close(a, (centres[:, :1] - near), atol=0.05, rtol=0)


def test_random_planner_reset_restarts_only_the_masked_environments() -> None:
    sim = sim_of(PAPER, num_envs=2)
    planner = make_planner("random", sim)
    first, second = planner.act(), planner.act()
    planner.reset(torch.tensor([True, False]))
    again = planner.act()
    assert torch.equal(again[0], first[0])  # env 0 starts its stream again
    assert not torch.equal(again[1], first[1]) and not torch.equal(again[1], second[1])


def test_greedy_flies_over_a_building_lower_than_its_altitude() -> None:
    """Only buildings at least as tall as H block a UAV's chord: with a 60 m block (H = 100 m)
    east of a UAV off the diagonal, greedy still takes the full step east toward the users."""
    block = (170.0, 95.0, 190.0, 115.0)
    sim = greedy_case(f"[{{rect: [{', '.join(map(str, block))}], height_m: 60}}]")
    sim.uav_xy_m[:] = torch.tensor([170.0, 105.0])
    sim.mob.user_xy_m[:] = sim.mob.user_xy_m - torch.tensor([0.0, 45.0])  # users due east
    a = make_planner("greedy", sim).act()[0, 0]
    torch.testing.assert_close(a, torch.tensor([V_MAX_DT_M, 0.0]), atol=1e-3, rtol=0)
