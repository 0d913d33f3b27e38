"""Baseline planners: static k-means hover, centroid following, random."""

from __future__ import annotations

from typing import Any

import torch
from pydantic import Field

from aeronet.core.kinematics import clip_to_disc
from aeronet.core.kmeans import kmeans
from aeronet.interfaces import BuildContext, PluginParams
from aeronet.planners.base import PlannerRNG


class KMeansHover:
    """Hover at the start position (the k-means centre of the users at slot 1)."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim = sim

    def reset(self, mask: torch.Tensor) -> None:
        pass

    def act(self) -> torch.Tensor:
        return torch.zeros_like(self.sim.uav_xy_m)


class Centroid:
    """Fly at full speed toward the current k-means centres of the users (the centroid for
    one UAV); UAV i chases the centre nearest to it in a fixed greedy matching."""

    class Params(PluginParams):
        speed_fraction: float = Field(1.0, gt=0, le=1, description="share of v_max used")

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim, self.params = sim, params

    def reset(self, mask: torch.Tensor) -> None:
        pass

    def act(self) -> torch.Tensor:
        sim = self.sim
        centres = kmeans(sim.mob.user_xy_m, sim.num_uavs)  # (E,U,2)
        if sim.num_uavs > 1:
            # Match UAVs to centres by a greedy nearest assignment (U is small).
            d = torch.cdist(sim.uav_xy_m, centres)  # (E,U,U)
            order = d.argmin(-1)  # nearest centre per UAV (ties resolved by index)
            centres = torch.gather(centres, 1, order[..., None].expand(-1, -1, 2))
        step = sim.step_max_m * self.params.speed_fraction
        return clip_to_disc(centres - sim.uav_xy_m, step)


class RandomPlanner:
    """Uniformly random displacements in the ``v_max * dt`` disc (seeded per episode)."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim = sim
        self.rng = PlannerRNG(sim, salt=0x4A4D)

    def reset(self, mask: torch.Tensor) -> None:
        self.rng.reset(mask)

    def act(self) -> torch.Tensor:
        u = self.rng.uniform("planner.random", (self.sim.num_uavs, 2))
        radius = torch.sqrt(u[..., 0]) * self.sim.step_max_m
        angle = 2 * torch.pi * u[..., 1]
        return torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], -1)
