"""Exact geometric line of sight against the city's prisms (paper Section II-C, SPEC 3)."""

from __future__ import annotations

import torch

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, PluginParams


class GeometricLoS:
    """A link is NLoS iff its 3-D segment passes through (or touches) a building prism.

    For each building whose footprint the link's ground projection crosses, the lowest point of
    the link over the footprint is compared with the roof: NLoS iff ``z_min <= h_i`` for some
    building (:meth:`aeronet.city.geometry.CityGeometry.link_blocked`, exact for any simple
    polygon). Deterministic: the RNG is not used. A city without buildings is all LoS.
    """

    #: ``los`` draws nothing from the RNG (candidate worlds may share a look-ahead map's columns)
    draws = False

    class Params(PluginParams):
        """No parameters: user heights come from ``user_xyz_m`` (``users.height_m``)."""

    def __init__(self, params: Params, ctx: BuildContext) -> None:
        if ctx.city is None:
            raise ValueError("geometric LoS needs the city: build it with ctx.city set")
        self.params = params
        self.city = ctx.city

    def los(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, rng: BatchedRNG | None = None
    ) -> torch.Tensor:
        """``uav_xyz_m (E,U,3)``, ``user_xyz_m (E,K,3)`` [m] -> ``(E,U,K)`` bool, True = LoS."""
        return ~self.city.links_blocked(user_xyz_m, uav_xyz_m)
