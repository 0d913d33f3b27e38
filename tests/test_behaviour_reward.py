"""Eq. (14) per UAV in a two-UAV, two-world batch, computed here term by term in plain Python.

``r_u = scale * (sum_{k in u} log(eps + R_k) - lambda sum_{k in u} [R_min - R_k]^+
- eta [sum_{k in u} R_k - C_f]^+ - mu ||a_u||^2)`` with rates in Mbps: each UAV's sums run
over the users it serves only (``cooperation: own``); the default ``team`` pays every UAV the
sum of those over the UAVs of its world.
"""

from __future__ import annotations

import math

import torch

from aeronet.envs.reward import PaperReward
from aeronet.interfaces import Budget, SlotOutcome
from aeronet.registry import get_plugin

BUDGET = Budget(bandwidth_hz=20e6, power_w=2.0, rate_min_bps=1e6, fronthaul_bps=5e6)
# (E=2, U=2, K=3) Mbps; user k is served by UAV serving[e][k].
RATES = [[0.5, 2.0, 4.0], [3.0, 0.2, 1.5]]
SERVING = [[0, 1, 1], [1, 1, 0]]
SLACK = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]
DISP = [[[3.0, 4.0], [0.0, 1.0]], [[6.0, 8.0], [1.0, 1.0]]]


def outcome(feasible: list[list[bool]]) -> SlotOutcome:
    served = torch.zeros(2, 2, 3, dtype=torch.bool)
    rate = torch.zeros(2, 2, 3, dtype=torch.float64)
    slack = torch.zeros(2, 2, 3, dtype=torch.float64)
    for e in range(2):
        for k in range(3):
            u = SERVING[e][k]
            served[e, u, k] = True
            rate[e, u, k] = RATES[e][k] * 1e6
            slack[e, u, k] = SLACK[e][k] * 1e6
    return SlotOutcome(
        rate_bps=rate,
        slack_bps=slack,
        served=served,
        feasible=torch.tensor(feasible),
        displacement_m=torch.tensor(DISP, dtype=torch.float64),
        budget=BUDGET,
    )


def by_hand(eps, lam, eta, mu, scale, literal=False) -> list[list[float]]:
    out = []
    for e in range(2):
        row = []
        for u in range(2):
            mine = [k for k in range(3) if SERVING[e][k] == u]
            r = [RATES[e][k] for k in mine]
            target = [1.0 + (SLACK[e][k] if literal else 0.0) for k in mine]
            value = sum(math.log(eps + x) for x in r)
            value -= lam * sum(max(t - x, 0.0) for t, x in zip(target, r))
            value -= eta * max(sum(r) - 5.0, 0.0)
            value -= mu * (DISP[e][u][0] ** 2 + DISP[e][u][1] ** 2)
            row.append(scale * value)
        out.append(row)
    return out


def team(rows: list[list[float]]) -> list[list[float]]:
    return [[sum(r)] * len(r) for r in rows]


def test_each_uav_sums_over_its_own_users() -> None:
    p = PaperReward.Params(
        epsilon_mbps=0.05,
        qos_weight=2.0,
        fronthaul_weight=0.7,
        action_weight=0.01,
        scale=0.5,
        cooperation="own",
    )
    got = PaperReward(p)(outcome([[True, True], [True, True]]))
    want = torch.tensor(by_hand(0.05, 2.0, 0.7, 0.01, 0.5), dtype=torch.float64)
    assert got.shape == (2, 2)
    torch.testing.assert_close(got.double(), want, rtol=1e-9, atol=1e-9)
    literal = PaperReward(p.model_copy(update={"penalty_form": "literal"}))
    want = torch.tensor(by_hand(0.05, 2.0, 0.7, 0.01, 0.5, literal=True), dtype=torch.float64)
    torch.testing.assert_close(literal(outcome([[True, True]] * 2)).double(), want)


def test_the_defaults_are_the_paper_scenarios_weights() -> None:
    cls = get_plugin("reward", "paper")
    assert cls is PaperReward
    got = cls(None, None)(outcome([[True, True], [True, True]]))
    want = torch.tensor(team(by_hand(0.01, 1.0, 1.0, 1e-3, 1.0)), dtype=torch.float64)
    torch.testing.assert_close(got.double(), want, rtol=1e-9, atol=1e-9)


def test_infeasible_slots_cost_the_penalty_and_end_the_episode_only_when_asked() -> None:
    feas = [[True, False], [True, True]]
    plain = PaperReward(PaperReward.Params(cooperation="own"))
    assert plain.terminates(outcome(feas)).tolist() == [False, False]
    torch.testing.assert_close(
        plain(outcome(feas)).double(), torch.tensor(by_hand(0.01, 1.0, 1.0, 1e-3, 1.0)).double()
    )
    strict = PaperReward(
        PaperReward.Params(
            terminate_on_infeasible=True, infeasible_penalty=40.0, scale=0.1, cooperation="own"
        )
    )
    assert strict.terminates(outcome(feas)).tolist() == [True, False]
    want = torch.tensor(by_hand(0.01, 1.0, 1.0, 1e-3, 1.0), dtype=torch.float64)
    want[0, 1] -= 40.0
    torch.testing.assert_close(strict(outcome(feas)).double(), 0.1 * want, rtol=1e-9, atol=1e-9)


def test_terminates_is_one_bool_per_world() -> None:
    """``(E,)`` bool also when E differs from U (three worlds of two UAVs)."""
    o = outcome([[True, True], [True, True]])
    three = SlotOutcome(
        rate_bps=torch.cat([o.rate_bps, o.rate_bps[:1]]),
        slack_bps=torch.cat([o.slack_bps, o.slack_bps[:1]]),
        served=torch.cat([o.served, o.served[:1]]),
        feasible=torch.tensor([[True, True], [False, True], [True, True]]),
        displacement_m=torch.cat([o.displacement_m, o.displacement_m[:1]]),
        budget=BUDGET,
    )
    for strict, want in ((False, [False, False, False]), (True, [False, True, False])):
        got = PaperReward(PaperReward.Params(terminate_on_infeasible=strict)).terminates(three)
        assert got.dtype == torch.bool and got.shape == (3,)
        assert got.tolist() == want


def test_difference_reward_is_the_team_minus_the_team_without_the_uav() -> None:
    """``cooperation: difference``: G - G_{-u}, where without UAV u its users are each scored
    as unserved (log(eps) - lambda R_min, rate 0); by hand on the two-world batch, with
    lambda = 1.5 and R_min = 1 Mbps, then the null user's value alone at R_min = 2 Mbps."""
    eps, lam = 0.01, 1.5
    params = PaperReward.Params(
        cooperation="difference", action_weight=0.0, scale=2.0, qos_weight=lam
    )
    r = PaperReward(params)
    got = r(outcome([[True, True], [True, True]]))
    own = by_hand(eps, lam, 1.0, 0.0, 1.0)
    null_user = math.log(eps) - lam * 1.0
    want = []
    for e in range(2):
        counts = [sum(1 for k in range(3) if SERVING[e][k] == u) for u in range(2)]
        want.append([2.0 * (own[e][u] - null_user * counts[u]) for u in range(2)])
    torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float64))
    # At R_min = 2 Mbps: difference minus own is -scale * (log(eps) - lambda R_min) per user.
    base = outcome([[True, True], [True, True]])
    two = SlotOutcome(**{**base.__dict__, "budget": Budget(20e6, 2.0, 2e6, 5e6)})
    own_two = PaperReward(params.model_copy(update={"cooperation": "own"}))(two)
    users = torch.tensor([[1.0, 2.0], [1.0, 2.0]], dtype=torch.float64)  # users per UAV
    want_two = -2.0 * (math.log(eps) - lam * 2.0) * users
    torch.testing.assert_close(r(two) - own_two, want_two)


def test_fly_to_point_is_minus_the_distance_over_the_diagonal() -> None:
    from aeronet.envs.reward import FlyToPoint
    from aeronet.interfaces import BuildContext, UserLayout, WorldSpec

    world = WorldSpec((400.0, 300.0), 1.0, 10, 100.0, 2, UserLayout(0, 1, 3))
    target = (100.1, 50.3)  # not float32 numbers: the target must keep the positions' dtype
    r = FlyToPoint(FlyToPoint.Params(target_m=target, scale=3.0), BuildContext(world=world))
    base = outcome([[True, True], [True, False]])
    uav = torch.tensor(
        [[[100.1, 50.3], [130.1, 90.3]], [[0.0, 0.0], [400.0, 300.0]]], dtype=torch.float64
    )
    got = r(SlotOutcome(**{**base.__dict__, "uav_xy_m": uav}))
    d = [
        [math.dist(p, target) for p in row]
        for row in ([[100.1, 50.3], [130.1, 90.3]], [[0.0, 0.0], [400.0, 300.0]])
    ]
    want = [[-3.0 * x / 500.0 for x in row] for row in d]  # the 400 x 300 area's diagonal
    torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float64), rtol=0, atol=1e-12)
    three = SlotOutcome(**{**base.__dict__, "feasible": torch.ones(3, 2, dtype=torch.bool)})
    done = r.terminates(three)
    assert done.dtype == torch.bool and done.tolist() == [False, False, False]
    assert FlyToPoint().diagonal_m == math.hypot(300.0, 300.0)  # without a context
    assert FlyToPoint().params.target_m == (250.0, 250.0)
    import pytest

    with pytest.raises(
        ValueError, match=r"^fly_to_point needs outcome\.uav_xy_m \(the UAV positions\)$"
    ):
        r(base)
