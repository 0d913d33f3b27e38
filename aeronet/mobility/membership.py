"""Join/leave rules: the ``membership`` plugin kind (SPEC section 2, paper II-A).

A rule is consulted twice per slot by the group mobility model (``HybridRpgm``):

1. :meth:`MembershipRule.detach`, *before* the users move, on each member's *proposed* offset
   from its group's new reference point (RP): members that drifted too far may leave (they then
   move as individuals this slot); the others get their offset pulled back. The pull is a
   projection onto a disc, which is why a member's step stays within its RP's step plus its own
   deviation step (projection onto a convex set is non-expansive);
2. :meth:`MembershipRule.attach`, *after* the users moved, on the final positions: individuals
   near an RP may join. Users that left in this slot are not eligible (no leave-and-rejoin in
   one slot).

Shapes: ``E`` environments, ``K`` users, ``G`` groups; group ``-1`` is an individual.
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import torch
from pydantic import BaseModel, Field, model_validator

from aeronet.core.rng import BatchedRNG
from aeronet.errors import RegistryError
from aeronet.interfaces import BuildContext, PluginParams
from aeronet.registry import registry


def _beyond(
    group: torch.Tensor, offset_m: torch.Tensor, radius_m: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(E,K)`` members farther than ``radius_m`` from their RP, and the squared offsets."""
    dist2 = offset_m[..., 0] * offset_m[..., 0] + offset_m[..., 1] * offset_m[..., 1]
    return (group >= 0) & (dist2 > radius_m * radius_m), dist2


def _pull_back(
    offset_m: torch.Tensor, mask: torch.Tensor, dist2: torch.Tensor, radius_m: float
) -> torch.Tensor:
    """Offsets ``(E,K,2)`` of the users in ``mask`` scaled back onto the ``radius_m`` circle."""
    scale = torch.where(mask, radius_m / torch.sqrt(dist2.clamp(min=1e-30)), 1.0)
    return offset_m * scale[..., None]


@runtime_checkable
class MembershipRule(Protocol):
    """When members leave their group and individuals join one."""

    Params: ClassVar[type[BaseModel]]

    def detach(
        self, group: torch.Tensor, offset_m: torch.Tensor, rng: BatchedRNG
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Leave decisions on proposed offsets.

        Args:
            group: ``(E, K)`` int64 group of each user at the start of the slot, -1 individual.
            offset_m: ``(E, K, 2)`` proposed offset [m] of each member from its group's new RP
                (rows of individuals are arbitrary and must be ignored).
            rng: the batched RNG.

        Returns:
            ``group (E, K)`` (leavers set to -1), ``offset_m (E, K, 2)`` (members' offsets after
            any pull-back; other rows unchanged), ``left (E, K)`` bool.
        """
        ...

    def attach(
        self,
        user_xy_m: torch.Tensor,
        group: torch.Tensor,
        rp_xy_m: torch.Tensor,
        eligible: torch.Tensor,
        rng: BatchedRNG,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Join decisions on final positions.

        Args:
            user_xy_m: ``(E, K, 2)`` user positions [m] after the move.
            group: ``(E, K)`` int64 groups after :meth:`detach`.
            rp_xy_m: ``(E, G, 2)`` RP positions [m] (G >= 1).
            eligible: ``(E, K)`` bool, users that may join (individuals since the slot began).
            rng: the batched RNG.

        Returns:
            ``group (E, K)`` (joiners set to their new group), ``joined (E, K)`` bool.
        """
        ...


class DistanceProbabilistic:
    """Join within ``d_g`` of an RP with ``p_join``; leave beyond ``d_g`` with ``p_leave``.

    - An eligible individual whose nearest RP is within ``radius_m`` (``d_g``) joins, with
      probability ``p_join`` per slot, the group of that nearest RP (ties: the lower index).
    - A member whose proposed offset from its RP exceeds ``radius_m`` leaves with probability
      ``p_leave`` per slot; if it stays, its offset is scaled back onto the ``radius_m`` circle.

    RNG streams ``membership.leave`` and ``membership.join``, one uniform per user and slot.
    """

    class Params(PluginParams):
        radius_m: float = Field(20.0, ge=0, description="d_g: attach/detach radius [m]")
        p_join: float = Field(0.5, ge=0, le=1, description="join probability per slot")
        p_leave: float = Field(0.5, ge=0, le=1, description="leave probability per slot")

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params
        self.ctx = ctx

    def detach(
        self, group: torch.Tensor, offset_m: torch.Tensor, rng: BatchedRNG
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        radius = self.params.radius_m
        coin = rng.uniform("membership.leave", (group.shape[1],), offset_m.dtype)
        beyond, dist2 = _beyond(group, offset_m, radius)
        left = beyond & (coin < self.params.p_leave)
        group = torch.where(left, torch.full_like(group, -1), group)
        return group, _pull_back(offset_m, beyond & ~left, dist2, radius), left

    def attach(
        self,
        user_xy_m: torch.Tensor,
        group: torch.Tensor,
        rp_xy_m: torch.Tensor,
        eligible: torch.Tensor,
        rng: BatchedRNG,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        radius = self.params.radius_m
        coin = rng.uniform("membership.join", (group.shape[1],), user_xy_m.dtype)
        # (G, E, K): the reduction over groups runs over the outer dimension, vectorised over
        # users (a min over an inner dimension of size G is slow on the CPU).
        rp = rp_xy_m.permute(2, 1, 0)[..., None]  # (2, G, E, 1)
        dx = user_xy_m[None, :, :, 0] - rp[0]
        dy = user_xy_m[None, :, :, 1] - rp[1]
        nearest_d2, nearest = (dx * dx + dy * dy).min(0)
        joined = eligible & (group < 0) & (nearest_d2 <= radius * radius)
        joined &= coin < self.params.p_join
        return torch.where(joined, nearest, group), joined


class FixedMembership:
    """Nobody joins or leaves. Members' offsets are kept within ``radius_m`` (None: unbounded,
    the deviation random walk then spreads a group without limit)."""

    class Params(PluginParams):
        radius_m: float | None = Field(
            20.0, ge=0, description="members are pulled back onto this circle [m] (None: never)"
        )

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params
        self.ctx = ctx

    def detach(
        self, group: torch.Tensor, offset_m: torch.Tensor, rng: BatchedRNG
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        left = torch.zeros_like(group, dtype=torch.bool)
        radius = self.params.radius_m
        if radius is None:
            return group, offset_m, left
        beyond, dist2 = _beyond(group, offset_m, radius)
        return group, _pull_back(offset_m, beyond, dist2, radius), left

    def attach(
        self,
        user_xy_m: torch.Tensor,
        group: torch.Tensor,
        rp_xy_m: torch.Tensor,
        eligible: torch.Tensor,
        rng: BatchedRNG,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return group, torch.zeros_like(group, dtype=torch.bool)


class MembershipSpec(PluginParams):
    """A membership plugin by registry name with its params, checked against its ``Params``."""

    name: str = "distance_probabilistic"
    params: dict[str, Any] = Field(
        default_factory=lambda: {"radius_m": 20.0, "p_join": 0.5, "p_leave": 0.5}
    )

    @model_validator(mode="after")
    def _check_plugin(self) -> MembershipSpec:
        self.validated()
        return self

    def validated(self) -> BaseModel:
        """The plugin's validated ``Params`` (ValueError naming the bad keys otherwise)."""
        try:
            return registry("membership").params(self)
        except RegistryError as exc:
            raise ValueError(str(exc)) from None

    def build(self, ctx: BuildContext | None) -> MembershipRule:
        """An instance of the plugin, built by its registry: ``cls(params, ctx)``."""
        return registry("membership").build(self, ctx)
