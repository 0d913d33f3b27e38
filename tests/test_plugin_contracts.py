"""aeronet.testing on every registered plugin of every kind, and on deliberately broken ones.

Every built-in and every installed entry-point plugin is checked. A built-in whose module is not
written yet (``ModuleNotFoundError`` of an ``aeronet.*`` module) is skipped with that reason;
any other failure to load fails. Plugins that need parameters get them from ``_PARAMS``.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

import pytest
import torch
from pydantic import BaseModel, Field

from aeronet.interfaces import Allocation, Budget, Building, ChannelSample, PluginParams
from aeronet.registry import KINDS, registry
from aeronet.testing import (
    check_allocator,
    check_association,
    check_channel,
    check_city,
    check_los,
    check_mobility,
    check_plugin,
    check_reward,
)
from aeronet.testing.fixtures import standard_context

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------
# Every registered plugin
# ----------------------------------------------------------------------------------------
def _geojson_city(tmp_path: Path) -> dict[str, Any]:
    """A two-building GeoJSON file in local metres (the geojson city requires a path)."""
    features = [
        {
            "type": "Feature",
            "properties": {"height": "18 m"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[0, 0], [40, 0], [40, 30], [0, 30], [0, 0]]],
            },
        },
        {
            "type": "Feature",
            "properties": {"building:levels": 4},
            "geometry": {
                "type": "Polygon",
                "coordinates": [
                    [[70, 0], [120, 0], [120, 20], [90, 20], [90, 60], [70, 60], [70, 0]]
                ],
            },
        },
    ]
    path = tmp_path / "city.geojson"
    path.write_text(
        json.dumps({"type": "FeatureCollection", "crs": "local-metres", "features": features})
    )
    return {"path": str(path)}


def _ppo_policy(tmp_path: Path) -> dict[str, Any]:
    """A TorchScript stand-in for a trained policy: obs (N, D) -> raw actions (N, 2)."""

    class Policy(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.tanh(obs[:, :2] - 0.5)

    path = tmp_path / "policy.pt"
    with warnings.catch_warnings():  # TorchScript is deprecated, but it is what ppo loads
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(Policy()).save(str(path))
    return {"policy_path": str(path)}


#: Parameters for plugins whose Params have required fields (or need a file).
_PARAMS = {
    ("city", "geojson"): _geojson_city,
    ("planner", "ppo"): _ppo_policy,
    ("planner", "ppo_eq13"): _ppo_policy,
}


def _all_plugins() -> list[Any]:
    return [
        pytest.param(kind, name, id=f"{kind}:{name}")
        for kind in KINDS
        for name in registry(kind).names()
    ]


@pytest.mark.parametrize(("kind", "name"), _all_plugins())
def test_registered_plugin_contract(kind: str, name: str, tmp_path: Path) -> None:
    # A plugin that does not load (a deleted or broken built-in module) fails here: no skips.
    registry(kind).get(name)
    params = _PARAMS[(kind, name)](tmp_path) if (kind, name) in _PARAMS else None
    report = check_plugin(kind, name, params)
    assert report.checks, report


def test_plugin_packages_are_checked() -> None:
    """The two plugin packages are part of the run above when installed."""
    for kind, name in [
        ("mobility", "random_waypoint"),
        ("los", "tr36777_uma"),
        ("channel", "tr36777_umi"),
    ]:
        assert name in registry(kind), (
            f"{name!r} not registered: pip install -e plugins/... (see docs/plugins.md)"
        )
        assert registry(kind).origin(name).startswith("entry point")


def test_example_allocator_plugin() -> None:
    """The walk-through's example (docs/plugins.md) passes the allocator contract."""
    src = ROOT / "examples" / "custom_allocator_plugin" / "src"
    sys.path.insert(0, str(src))
    try:
        from aeronet_maxmin_allocator.allocator import MaxMinAllocator
    finally:
        sys.path.remove(str(src))
    check_allocator(MaxMinAllocator)


# ----------------------------------------------------------------------------------------
# Reference plugins (positive controls) and broken ones that must be rejected
# ----------------------------------------------------------------------------------------
def _equal_split(gain: torch.Tensor, active: torch.Tensor, budget: Budget) -> Allocation:
    """Equal band and power to the active users of each row; slack only when needed."""
    act = active.to(gain.dtype)
    n = act.sum(-1, keepdim=True).clamp(min=1)
    b = budget.bandwidth_hz / n * act
    p = budget.power_w / n * act
    rate = torch.where(
        active, b * torch.log2(1 + p * gain / b.clamp(min=1e-30)), torch.zeros_like(b)
    )
    total = rate.sum(-1, keepdim=True)
    rate = rate * torch.where(
        total > budget.fronthaul_bps, budget.fronthaul_bps / total.clamp(min=1e-30), 1.0
    )
    slack = ((budget.rate_min_bps - rate).clamp(0, budget.slack_max_bps)) * act
    ok = (rate >= budget.rate_min_bps - slack - 1e-6) | ~active
    return Allocation(b, p, slack, rate, ok.all(-1))


class EqualSplit:
    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        pass

    def allocate(self, gain: torch.Tensor, active: torch.Tensor, budget: Budget) -> Allocation:
        return _equal_split(gain, active, budget)


class RollingAllocator(EqualSplit):
    """Broken: each row's rates use the gains of the previous row (mixes the batch)."""

    def allocate(self, gain: torch.Tensor, active: torch.Tensor, budget: Budget) -> Allocation:
        own = _equal_split(gain, active, budget)
        mixed = _equal_split(torch.roll(gain, 1, 0), active, budget)
        rate = torch.minimum(own.rate_bps, mixed.rate_bps)  # still within its own Shannon bound
        slack = (budget.rate_min_bps - rate).clamp(0, budget.slack_max_bps) * active
        ok = ((rate >= budget.rate_min_bps - slack - 1e-6) | ~active).all(-1)
        return Allocation(own.bandwidth_hz, own.power_w, slack, rate, ok)


class AllLoS:
    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        pass

    def los(self, uav: torch.Tensor, user: torch.Tensor, rng: Any) -> torch.Tensor:
        return torch.ones(
            (uav.shape[0], uav.shape[1], user.shape[1]), dtype=torch.bool, device=uav.device
        )


class FloatLoS(AllLoS):
    """Broken: returns LoS probabilities (floats) instead of a bool mask."""

    def los(self, uav: torch.Tensor, user: torch.Tensor, rng: Any) -> torch.Tensor:
        return super().los(uav, user, rng).to(uav.dtype) * 0.7


class UnfrozenParamsLoS(AllLoS):
    """Broken: its Params model allows unknown keys and assignment."""

    class Params(BaseModel):
        threshold: float = Field(0.5)


class LeavingUsers:
    """Broken: users walk east 5 m per slot and never turn."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        self.ctx = ctx

    def reset(self, num_envs: int, rng: Any) -> Any:
        from aeronet.interfaces import MobilityState

        k = self.ctx.world.layout.num_users
        xy = torch.zeros((num_envs, k, 2), dtype=self.ctx.world.dtype)
        xy[..., 1] = 5.0  # a street along the bottom edge, clear of the standard buildings
        xy[..., 0] = 1.0 + rng.uniform("leaving.x", (k,), self.ctx.world.dtype) * 10
        return MobilityState(xy, torch.full((num_envs, k), -1), torch.zeros((num_envs, 0, 2)))

    def step(self, state: Any, rng: Any) -> Any:
        from aeronet.interfaces import MobilityState

        xy = state.user_xy_m + torch.tensor([5.0, 0.0], dtype=state.user_xy_m.dtype)
        return MobilityState(xy, state.user_group.clone(), state.rp_xy_m.clone())


class MemoryUsers(LeavingUsers):
    """Broken: keeps per-call state in the instance, so a masked reset is not a fresh episode."""

    def reset(self, num_envs: int, rng: Any) -> Any:
        self.calls = 0
        state = super().reset(num_envs, rng)
        state.extra["tick"] = torch.zeros(num_envs)
        return state

    def step(self, state: Any, rng: Any) -> Any:
        self.calls += 1
        new = type(state)(state.user_xy_m.clone(), state.user_group.clone(), state.rp_xy_m.clone())
        new.extra["tick"] = state.extra["tick"] + self.calls
        return new


class DoubleFading:
    """Broken: E|g|^2 = 2."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        pass

    def sample(
        self, uav: torch.Tensor, user: torch.Tensor, los: torch.Tensor, rng: Any
    ) -> ChannelSample:
        u = rng.uniform("double.fading", tuple(los.shape[1:]), uav.dtype)
        return ChannelSample(torch.full_like(u, 1e-9), -2.0 * torch.log(u))


class OffByOneAssociation:
    """Broken: serving indices in [1, U] instead of [0, U)."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        pass

    def associate(
        self, gain: torch.Tensor, uav_xy: torch.Tensor, user_xy: torch.Tensor
    ) -> torch.Tensor:
        return gain.argmax(1) + 1


class FlatReward:
    """Broken: one reward per env (E,), not per UAV (E, U)."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        pass

    def __call__(self, outcome: Any) -> torch.Tensor:
        return outcome.rate_bps.sum((1, 2))

    def terminates(self, outcome: Any) -> torch.Tensor:
        return torch.zeros(outcome.feasible.shape[0], dtype=torch.bool)


class SpillingCity:
    """Broken: a building sticks out of the area."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any) -> None:
        pass

    def buildings(self, area_m: tuple[float, float]) -> list[Building]:
        from shapely.geometry import box

        return [Building(box(area_m[0] - 10, 10, area_m[0] + 10, 30), 20.0)]


def test_reference_plugins_pass() -> None:
    check_allocator(EqualSplit)
    check_los(AllLoS)


@pytest.mark.parametrize(
    ("check", "cls", "rule"),
    [
        (check_allocator, RollingAllocator, "batch-independence"),
        (check_los, FloatLoS, "output"),
        (check_los, UnfrozenParamsLoS, "params-model"),
        (check_mobility, LeavingUsers, "in-area"),
        (check_mobility, MemoryUsers, "masked-reset"),
        (check_channel, DoubleFading, "fading-mean"),
        (check_association, OffByOneAssociation, "range"),
        (check_reward, FlatReward, "output"),
        (check_city, SpillingCity, "in-area"),
    ],
    ids=lambda v: v if isinstance(v, str) else getattr(v, "__name__", "?"),
)
def test_broken_plugins_are_rejected(check: Any, cls: type, rule: str) -> None:
    with pytest.raises(AssertionError, match=rf"{cls.__qualname__} failed \[{rule}\]"):
        check(cls)


def test_failure_message_names_values() -> None:
    with pytest.raises(AssertionError) as info:
        check_mobility(LeavingUsers, ctx=standard_context())
    msg = str(info.value)
    assert msg.startswith("mobility plugin ") and "outside [0, 200] x [0, 160]" in msg


def test_check_plugin_dispatch() -> None:
    with pytest.raises(ValueError, match="unknown plugin kind"):
        check_plugin("teleporter", "x")
    from aeronet.testing import CHECKS

    assert set(CHECKS) == set(KINDS)
