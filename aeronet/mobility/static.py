"""Users that never move: placed like :class:`~aeronet.mobility.hybrid.HybridRpgm` places them,
groups fixed (a baseline and a test aid)."""

from __future__ import annotations

import torch
from pydantic import Field

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, MobilityState, PluginParams
from aeronet.mobility.hybrid import place_users


class StaticUsers:
    """Users (and RPs) stay where :func:`~aeronet.mobility.hybrid.place_users` put them."""

    class Params(PluginParams):
        deviation_max_m: float = Field(
            20.0, ge=0, description="spread of members around their RP at reset [m]"
        )

    def __init__(self, params: Params, ctx: BuildContext) -> None:
        self.params = params
        self.area_m = (float(ctx.world.area_m[0]), float(ctx.world.area_m[1]))
        self.layout = ctx.world.layout
        self.dtype = ctx.world.dtype
        self.city = ctx.city

    def reset(self, num_envs: int, rng: BatchedRNG) -> MobilityState:
        if num_envs != rng.num_envs:
            raise ValueError(f"num_envs = {num_envs} but the rng has {rng.num_envs} envs")
        return place_users(
            self.layout, self.area_m, self.city, rng, self.params.deviation_max_m, self.dtype
        )

    def step(self, state: MobilityState, rng: BatchedRNG) -> MobilityState:
        extra = {k: v.clone() for k, v in state.extra.items()}
        for key in ("joined", "left"):
            if key in extra:
                extra[key] = torch.zeros_like(extra[key])
        return MobilityState(
            user_xy_m=state.user_xy_m.clone(),
            user_group=state.user_group.clone(),
            rp_xy_m=state.rp_xy_m.clone(),
            extra=extra,
        )
