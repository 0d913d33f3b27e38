"""TR 36.777 Table B-1 LoS plugins: one Bernoulli draw per link and slot.

``P_LoS(h_UT, d_2D)`` is evaluated with ``h_UT`` the UAV's height (``uav_xyz_m[..., 2]``) and
``d_2D`` the horizontal UAV-user distance, then each link is LoS with that probability,
independently per slot (no spatial or temporal correlation: the TR's LoS state is drawn per
drop). Buildings of the scenario's city play no part: this is the statistical alternative
to the exact ``geometric`` model. See :mod:`aeronet_propagation_3gpp.tr36777` for the
formulas and their verification status.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import torch

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, PluginParams
from aeronet_propagation_3gpp.tr36777 import los_probability_uma, los_probability_umi


def horizontal_distance_m(uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor) -> torch.Tensor:
    """``(E,U,3)``, ``(E,K,3)`` -> ``(E,U,K)`` horizontal distances [m].

    An explicit difference, not ``torch.cdist``, whose matrix-product path changes the
    rounding with the batch size (and so would break batch independence).
    """
    diff = uav_xyz_m[:, :, None, :2] - user_xyz_m[:, None, :, :2]
    return torch.linalg.vector_norm(diff, dim=-1)


class _Tr36777LoS:
    """Shared body of the UMa-AV / UMi-AV LoS plugins."""

    class Params(PluginParams):
        """No parameters: Table B-1 depends only on the geometry."""

    probability: ClassVar[Callable[[torch.Tensor, torch.Tensor], torch.Tensor]]
    stream: ClassVar[str]

    def __init__(self, params: PluginParams | None = None, ctx: BuildContext | None = None) -> None:
        self.params = params or self.Params()

    def probability_of(self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor) -> torch.Tensor:
        """``(E,U,K)`` LoS probability of every link."""
        d2 = horizontal_distance_m(uav_xyz_m, user_xyz_m)
        h = uav_xyz_m[..., 2:3].expand_as(d2)
        return type(self).probability(h, d2)

    def los(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, rng: BatchedRNG
    ) -> torch.Tensor:
        """``uav_xyz_m (E,U,3)``, ``user_xyz_m (E,K,3)`` [m] -> ``(E,U,K)`` bool, True = LoS."""
        p = self.probability_of(uav_xyz_m, user_xyz_m)
        u = rng.uniform(self.stream, tuple(p.shape[1:]), p.dtype)  # open (0, 1): P = 1 is LoS
        return u < p


class Tr36777UmaLoS(_Tr36777LoS):
    """TR 36.777 Table B-1, UMa-AV (LoS certain above 100 m)."""

    probability = staticmethod(los_probability_uma)
    stream = "tr36777.uma.los"


class Tr36777UmiLoS(_Tr36777LoS):
    """TR 36.777 Table B-1, UMi-AV."""

    probability = staticmethod(los_probability_umi)
    stream = "tr36777.umi.los"
