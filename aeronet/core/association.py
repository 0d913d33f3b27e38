"""User association plugins: which UAV serves each user (multi-UAV scenarios)."""

from __future__ import annotations

from typing import Any

import torch

from aeronet.interfaces import BuildContext, PluginParams


class StrongestGain:
    """Each user is served by the UAV with the largest large-scale gain beta (no fading, so the
    association does not flicker with every fading draw). Ties go to the lowest UAV index."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Params | None = None, ctx: BuildContext | None = None) -> None:
        self.params = params or self.Params()

    def associate(self, gain: torch.Tensor, uav_xy_m: torch.Tensor, user_xy_m: torch.Tensor) -> Any:
        """``gain (E,U,K)`` -> ``(E,K)`` int64 serving UAV index."""
        # max(1).indices is argmax(1) (the first maximum on ties, as documented), several
        # times faster on CPU for a strided dim of a few UAVs.
        return gain.max(1).indices


class Nearest:
    """Each user is served by the horizontally nearest UAV."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Params | None = None, ctx: BuildContext | None = None) -> None:
        self.params = params or self.Params()

    def associate(self, gain: torch.Tensor, uav_xy_m: torch.Tensor, user_xy_m: torch.Tensor) -> Any:
        d2 = ((uav_xy_m[:, :, None] - user_xy_m[:, None]) ** 2).sum(-1)  # (E,U,K)
        return d2.argmin(1)
