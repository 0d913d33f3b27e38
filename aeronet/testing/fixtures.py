"""The small standard world the contract checks run in, unless a caller brings its own.

A 200 m x 160 m area with three buildings: a rectangle (25 m), an L-shaped block (45 m, so the
concave code path of :class:`~aeronet.city.geometry.CityGeometry` is exercised) and a thin tower
taller than the UAV altitude (120 m). Two UAVs at 100 m; users laid out as 2 groups of 3 plus 4
individuals (K = 10). Everything is built from plain constructors, so the checks need nothing
from AeroNet beyond the interfaces, the config models, the city tensors and the RNG.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from shapely.geometry import Polygon, box

from aeronet.city.geometry import CityGeometry
from aeronet.config import Scenario
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import Budget, BuildContext, Building, RadioSpec, UserLayout, WorldSpec

#: Side lengths of the standard area [m].
AREA_M: tuple[float, float] = (200.0, 160.0)
#: UAV altitude of the standard world [m].
ALTITUDE_M = 100.0
#: Seeds of the environments of the standard batch; the larger batch reuses them permuted.
SEEDS: tuple[int, ...] = (11, 22, 33)
#: ``SEEDS`` spread over a batch of five (two strangers in between): row ``PERMUTED_ROWS[i]`` of
#: the big batch has seed ``SEEDS[i]``.
BIG_SEEDS: tuple[int, ...] = (901, 33, 902, 11, 22)
PERMUTED_ROWS: tuple[int, ...] = (3, 4, 1)

_RECT = (30.0, 30.0, 70.0, 60.0)
_L_SHAPE = (
    (110.0, 80.0),
    (170.0, 80.0),
    (170.0, 100.0),
    (130.0, 100.0),
    (130.0, 140.0),
    (110.0, 140.0),
)
_TOWER = (150.0, 20.0, 160.0, 30.0)


def standard_buildings() -> list[Building]:
    """A rectangle, an L-shaped (concave) block and a tower taller than the UAVs."""
    return [
        Building(footprint=box(*_RECT), height_m=25.0),
        Building(footprint=Polygon(_L_SHAPE), height_m=45.0),
        Building(footprint=box(*_TOWER), height_m=120.0),
    ]


def standard_layout() -> UserLayout:
    return UserLayout(num_groups=2, group_size=3, num_individuals=4)


def standard_scenario(num_uavs: int = 2, layout: UserLayout | None = None) -> Scenario:
    """A :class:`Scenario` describing the standard world (plugin names are not resolved).

    Built with ``model_validate`` rather than :func:`aeronet.config.validate_scenario`, so that a
    contract check does not need every built-in plugin to import.
    """
    layout = layout or standard_layout()

    def spec(b: Building) -> dict:
        return {
            "footprint": [list(p) for p in b.footprint.exterior.coords[:-1]],
            "height_m": b.height_m,
        }

    return Scenario.model_validate(
        {
            "name": "aeronet.testing standard world",
            "world": {"area_m": list(AREA_M), "dt_s": 1.0, "horizon_slots": 20},
            "city": {
                "name": "explicit",
                "params": {"buildings": [spec(b) for b in standard_buildings()]},
            },
            "users": {
                "num_users": layout.num_users,
                "num_groups": layout.num_groups,
                "group_size": layout.group_size,
            },
            "uav": {"count": num_uavs, "altitude_m": ALTITUDE_M},
        }
    )


def standard_context(
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    *,
    num_uavs: int = 2,
    layout: UserLayout | None = None,
    with_city: bool = True,
) -> BuildContext:
    """The :class:`BuildContext` of the standard world (``with_city=False``: as a city sees it)."""
    layout = layout or standard_layout()
    scenario = standard_scenario(num_uavs, layout)
    world = WorldSpec(
        area_m=AREA_M,
        dt_s=scenario.world.dt_s,
        horizon_slots=scenario.world.horizon_slots,
        altitude_m=ALTITUDE_M,
        num_uavs=num_uavs,
        layout=layout,
        device=torch.device(device),
        dtype=dtype,
        user_height_m=scenario.users.height_m,
    )
    a = scenario.allocation
    radio = RadioSpec(
        noise_psd_w_per_hz=scenario.channel.noise_psd_w_per_hz,
        csi=scenario.channel.csi,
        budget=Budget(a.bandwidth_max_hz, a.power_max_w, a.rate_min_bps, a.fronthaul_bps),
    )
    city = (
        CityGeometry.from_buildings(standard_buildings(), device=device, dtype=dtype)
        if with_city
        else None
    )
    return BuildContext(world=world, city=city, radio=radio)


def standard_budget(ctx: BuildContext | None = None) -> Budget:
    """The context's radio budget (paper values: 20 MHz, 2 W, 1 Mbit/s, 500 Mbit/s)."""
    if ctx is not None and ctx.radio is not None:
        return ctx.radio.budget
    a = standard_scenario().allocation
    return Budget(a.bandwidth_max_hz, a.power_max_w, a.rate_min_bps, a.fronthaul_bps)


def seeded_rng(seeds: Sequence[int], device: torch.device | str = "cpu") -> BatchedRNG:
    """A :class:`BatchedRNG` whose environment ``i`` is keyed by ``seeds[i]`` (counter 0)."""
    rng = BatchedRNG(len(seeds), device)
    rng.reseed(torch.tensor(list(seeds), dtype=torch.int64, device=device))
    return rng


def free_points(
    ctx: BuildContext, num_envs: int, num_points: int, seed: int = 0, margin_m: float = 1.0
) -> torch.Tensor:
    """``(num_envs, num_points, 2)`` test positions inside the area and outside every building.

    Drawn with a seeded ``torch.Generator`` on the host (these are test inputs, not simulation
    draws), by rejection against ``ctx.city``.
    """
    gen = torch.Generator().manual_seed(seed)
    x_max, y_max = ctx.world.area_m
    need = num_envs * num_points
    out = torch.empty((0, 2), dtype=torch.float64)
    while out.shape[0] < need:
        cand = torch.rand((4 * need, 2), generator=gen, dtype=torch.float64)
        cand = margin_m + cand * torch.tensor(
            [x_max - 2 * margin_m, y_max - 2 * margin_m], dtype=torch.float64
        )
        if ctx.city is not None and ctx.city.num_pieces:
            inside = ctx.city.to("cpu", torch.float64).contains(cand[None])[0]
            cand = cand[~inside]
        out = torch.cat([out, cand])
    pts = out[:need].reshape(num_envs, num_points, 2)
    return pts.to(ctx.world.device, ctx.world.dtype)


def with_height(xy_m: torch.Tensor, height_m: float) -> torch.Tensor:
    """``(..., 2)`` -> ``(..., 3)`` with a constant height [m]."""
    return torch.cat([xy_m, torch.full_like(xy_m[..., :1], height_m)], -1)
