"""Tests of the random waypoint and Gauss-Markov plugins (contract + model behaviour)."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

pytest.importorskip(
    "aeronet_mobility_extra",
    reason="aeronet-mobility-extra is not installed: pip install -e plugins/aeronet-mobility-extra",
)

from aeronet_mobility_extra.gauss_markov import GaussMarkov, wrap_angle
from aeronet_mobility_extra.random_waypoint import RandomWaypoint

from aeronet.interfaces import BuildContext, UserLayout
from aeronet.testing import check_mobility
from aeronet.testing.fixtures import seeded_rng, standard_context


def _trajectory(model, ctx: BuildContext, num_slots: int, seeds=(1, 2)):
    rng = seeded_rng(seeds, ctx.world.device)
    state = model.reset(len(seeds), rng)
    rng.advance()
    states = [state]
    for _ in range(num_slots):
        state = model.step(state, rng)
        rng.advance()
        states.append(state)
    return states


@pytest.mark.parametrize(
    "params",
    [
        None,
        {"pause_min_s": 2.0, "pause_max_s": 2.0},
        {"clear_path": False, "waypoint_candidates": 1},
    ],
)
def test_random_waypoint_contract(params):
    check_mobility(RandomWaypoint, params)


@pytest.mark.parametrize(
    "params",
    [None, {"alpha": 1.0, "mean_direction_rad": 1.0, "edge_margin_m": 0.0}],
)
def test_gauss_markov_contract(params):
    check_mobility(GaussMarkov, params)


def test_random_waypoint_speeds_pauses_and_arrivals():
    ctx = standard_context()
    p = RandomWaypoint.Params(
        speed_min_mps=1.0, speed_max_mps=3.0, pause_min_s=2.0, pause_max_s=2.0
    )
    model = RandomWaypoint(p, ctx)
    states = _trajectory(model, ctx, 150)
    arrivals = 0
    for before, after in itertools.pairwise(states):
        step = torch.linalg.vector_norm(after.user_xy_m - before.user_xy_m, dim=-1)
        assert bool((step <= p.speed_max_mps * ctx.world.dt_s + 1e-4).all())
        speed = after.extra["speed_mps"]
        assert bool(((speed >= p.speed_min_mps) & (speed <= p.speed_max_mps)).all())
        # a paused user does not move, and its pause counts down one slot at a time
        paused = before.extra["pause_s"] > 0
        assert bool((step[paused] == 0).all())
        left = after.extra["pause_s"][paused]
        assert torch.allclose(left, (before.extra["pause_s"][paused] - 1.0).clamp(min=0))
        # an arrival stands on its old waypoint and pauses exactly pause_min_s
        arrived = (after.user_xy_m == before.extra["waypoint_xy_m"]).all(-1) & ~paused
        assert torch.allclose(after.extra["pause_s"][arrived], torch.tensor(2.0))
        arrivals += int(arrived.sum())
        assert not bool(ctx.city.contains(after.extra["waypoint_xy_m"]).any())
    assert arrivals > 10  # users do reach their destinations


def test_random_waypoint_params_are_checked():
    with pytest.raises(ValueError, match="speed_min_mps"):
        RandomWaypoint.Params(speed_min_mps=3.0, speed_max_mps=2.0)
    with pytest.raises(ValueError):
        RandomWaypoint.Params(speed_min_mps=0.0)  # v_min = 0 makes RWP decay


def test_random_waypoint_without_buildings():
    ctx = standard_context()
    ctx = BuildContext(world=ctx.world, city=None, radio=ctx.radio)
    states = _trajectory(RandomWaypoint(RandomWaypoint.Params(), ctx), ctx, 20)
    assert torch.isfinite(states[-1].user_xy_m).all()


def _crowd_context(num_users: int = 200) -> BuildContext:
    base = standard_context(
        layout=UserLayout(num_groups=0, group_size=1, num_individuals=num_users)
    )
    return base


def test_gauss_markov_alpha_one_keeps_velocity_away_from_walls():
    ctx = _crowd_context()
    p = GaussMarkov.Params(alpha=1.0, edge_margin_m=0.0)
    states = _trajectory(GaussMarkov(p, ctx), ctx, 5)
    for before, after in itertools.pairwise(states):
        assert torch.equal(after.extra["speed_mps"], before.extra["speed_mps"])
        taken = after.user_xy_m - before.user_xy_m
        speed = before.extra["speed_mps"]
        straight = torch.isclose(torch.linalg.vector_norm(taken, dim=-1), speed, atol=1e-4)
        same = torch.isclose(
            wrap_angle(after.extra["direction_rad"] - before.extra["direction_rad"]),
            torch.tensor(0.0),
            atol=1e-5,
        )
        assert bool(same[straight].all())  # undeflected users keep their heading
        assert float(straight.float().mean()) > 0.8


def test_gauss_markov_alpha_zero_speed_mean():
    ctx = _crowd_context()
    p = GaussMarkov.Params(alpha=0.0, mean_speed_mps=1.0, speed_std_mps=0.2, speed_max_mps=2.0)
    states = _trajectory(GaussMarkov(p, ctx), ctx, 20)
    speeds = torch.stack([s.extra["speed_mps"] for s in states[1:]])
    assert abs(float(speeds.mean()) - 1.0) < 0.02  # 8000 samples, std 0.2: 9 sigma
    assert abs(float(speeds.std()) - 0.2) < 0.02
    for before, after in itertools.pairwise(states):
        step = torch.linalg.vector_norm(after.user_xy_m - before.user_xy_m, dim=-1)
        assert bool((step <= p.speed_max_mps + 1e-4).all())


def test_wrap_angle():
    a = torch.tensor([0.0, math.pi, -math.pi, 3 * math.pi, 7.0])
    w = wrap_angle(a)
    assert bool(((w >= -math.pi) & (w < math.pi)).all())
    assert torch.allclose(torch.cos(w), torch.cos(a), atol=1e-6)
