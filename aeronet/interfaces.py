"""The contract of every plugin kind: data types and Protocols with shapes and units.

Shape letters: ``E`` environments, ``U`` UAVs, ``K`` users, ``G`` groups, ``N`` allocation rows
(``E*U``: one row per UAV cell). All positions are metres in the scenario's local frame, the
area is ``[0, x_max] x [0, y_max]``. Every plugin class has a class attribute ``Params`` (a
pydantic model) and is built as ``cls(params, context)``; all methods are batched over the
leading environment dimension and must not loop in Python over environments, users, UAVs or
buildings. Every plugin is constructed the same way, ``cls(params, ctx)``, where ``params`` is
its validated ``Params`` instance and ``ctx`` a :class:`BuildContext`. Plugins are functional: they return new tensors; the simulator owns the state and
copies results into it (in place, so that rsl-rl's ``inference_mode`` rollouts work).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Protocol, get_args, runtime_checkable

import torch
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from aeronet.city.geometry import CityGeometry
    from aeronet.core.rng import BatchedRNG


class NoParams(BaseModel):
    """A plugin without parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class PluginParams(BaseModel):
    """Base of every plugin's ``Params``: frozen, unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ----------------------------------------------------------------------------------------
# Context handed to plugin constructors
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UserLayout:
    """How the K users start: ``num_groups`` groups of ``group_size`` plus individuals.

    Users ``0 .. G*S-1`` start as members (user ``k`` in group ``k // S``), the rest as
    individuals. Membership changes during the episode (join/leave).
    """

    num_groups: int
    group_size: int
    num_individuals: int

    @property
    def num_users(self) -> int:
        return self.num_groups * self.group_size + self.num_individuals


@dataclass(frozen=True)
class WorldSpec:
    """Scalars every plugin may need. Units in the names.

    ``altitude_m`` is the UAVs' flight altitude H, ``user_height_m`` the ground users' antenna
    height (``users.height_m``).
    """

    area_m: tuple[float, float]
    dt_s: float
    horizon_slots: int
    altitude_m: float
    num_uavs: int
    layout: UserLayout
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    dtype: torch.dtype = torch.float32
    user_height_m: float = 0.0


#: How the allocator and the delivered rates see the small-scale fading (``channel.csi``,
#: SPEC section 4): ``mean`` (the paper) plans and rates with ``g-bar = E|g|^2 = 1``;
#: ``statistical`` plans with ``g-bar`` and delivers ``min(planned, b log2(1 + p beta |g|^2 /
#: (b N0)))`` (outages counted); ``instantaneous`` plans and rates with the slot's ``|g_k|^2``.
#: Applied only in :mod:`aeronet.channel.rate` (``gain_hz_per_w``, ``delivered_rate_bps``).
CsiMode = Literal["mean", "statistical", "instantaneous"]
CSI_MODES: tuple[str, ...] = get_args(CsiMode)


@dataclass(frozen=True)
class Budget:
    """Per-cell radio budget of problem P2 (one UAV's band, power and fronthaul)."""

    bandwidth_hz: float
    power_w: float
    rate_min_bps: float
    fronthaul_bps: float

    @property
    def slack_max_bps(self) -> float:
        """Largest allowed QoS slack, ``R_min / 10`` (SPEC.md section 4)."""
        return self.rate_min_bps / 10.0


@dataclass(frozen=True)
class RadioSpec:
    """The radio scalars of the scenario that are not any one plugin's parameters.

    Attributes:
        noise_psd_w_per_hz: ``N0`` [W/Hz] (``channel.noise_psd_dbm_per_hz``).
        csi: the CSI mode (``channel.csi``), one of :data:`CSI_MODES`.
        budget: the per-cell radio budget (``allocation.*``).
    """

    noise_psd_w_per_hz: float
    csi: CsiMode
    budget: Budget

    def __post_init__(self) -> None:
        if self.csi not in CSI_MODES:
            raise ValueError(f"csi must be one of {', '.join(CSI_MODES)}, got {self.csi!r}")


@dataclass(frozen=True)
class BuildContext:
    """What a plugin constructor receives beside its params: typed values, no back door.

    A plugin's own constants are its ``Params``; the context carries only what the scenario
    shares between plugins.

    Attributes:
        world: the scalars of the world (area, slot, altitude, user layout, device, dtype).
        city: the city's tensors (None while the city itself is being built).
        radio: noise, CSI mode and radio budget (None where no radio is built, e.g. a city).
    """

    world: WorldSpec
    city: CityGeometry | None = None
    radio: RadioSpec | None = None


# ----------------------------------------------------------------------------------------
# City
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Building:
    """A vertical prism: a simple polygon footprint (shapely, metres) and a roof height."""

    footprint: Any  # shapely.Polygon, local metres
    height_m: float


@runtime_checkable
class CityModel(Protocol):
    """A source of buildings, built once per simulator (host side, not batched)."""

    Params: ClassVar[type[BaseModel]]

    def buildings(self, area_m: tuple[float, float]) -> list[Building]:
        """Buildings inside ``[0, x_max] x [0, y_max]`` (metres)."""
        ...


# ----------------------------------------------------------------------------------------
# Mobility
# ----------------------------------------------------------------------------------------
@dataclass
class MobilityState:
    """Users' kinematic state, batched.

    Attributes:
        user_xy_m: ``(E, K, 2)`` user positions.
        user_group: ``(E, K)`` int64 group index of each user, -1 for individuals.
        rp_xy_m: ``(E, G, 2)`` group reference points (G may be 0).
        extra: plugin-owned tensors, each with leading dimension E (e.g. deviations, velocities).
    """

    user_xy_m: torch.Tensor
    user_group: torch.Tensor
    rp_xy_m: torch.Tensor
    extra: dict[str, torch.Tensor] = field(default_factory=dict)

    def where(self, mask: torch.Tensor, other: MobilityState) -> MobilityState:
        """Rows of ``other`` where ``mask`` ``(E,)`` is True, of ``self`` elsewhere."""

        def pick(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            m = mask.reshape((-1,) + (1,) * (a.dim() - 1))
            return torch.where(m, b, a)

        return replace(
            self,
            user_xy_m=pick(self.user_xy_m, other.user_xy_m),
            user_group=pick(self.user_group, other.user_group),
            rp_xy_m=pick(self.rp_xy_m, other.rp_xy_m),
            extra={k: pick(v, other.extra[k]) for k, v in self.extra.items()},
        )


@runtime_checkable
class MobilityModel(Protocol):
    """How ground users move (``ctx.city`` gives the buildings to avoid)."""

    Params: ClassVar[type[BaseModel]]

    def reset(self, num_envs: int, rng: BatchedRNG) -> MobilityState:
        """A fresh state for every environment (the caller keeps only the masked rows)."""
        ...

    def step(self, state: MobilityState, rng: BatchedRNG) -> MobilityState:
        """The state one slot (``dt_s``) later. Users stay in the area and out of buildings."""
        ...


# ----------------------------------------------------------------------------------------
# Channel
# ----------------------------------------------------------------------------------------
@runtime_checkable
class LoSModel(Protocol):
    """Line-of-sight state of every UAV-user link."""

    Params: ClassVar[type[BaseModel]]

    def los(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, rng: BatchedRNG
    ) -> torch.Tensor:
        """``uav_xyz_m (E,U,3)``, ``user_xyz_m (E,K,3)`` -> ``(E,U,K)`` bool, True = LoS."""
        ...


@dataclass
class ChannelSample:
    """Large- and small-scale gains of every link, ``(E, U, K)``, linear power ratios."""

    pathloss_gain: torch.Tensor  # beta_k, dimensionless
    fading_power: torch.Tensor  # |g_k|^2, dimensionless, E|g|^2 = 1


@runtime_checkable
class ChannelModel(Protocol):
    """Path loss and fading (its constants are its own ``Params``)."""

    Params: ClassVar[type[BaseModel]]

    def sample(
        self,
        uav_xyz_m: torch.Tensor,
        user_xyz_m: torch.Tensor,
        los: torch.Tensor,
        rng: BatchedRNG,
    ) -> ChannelSample:
        """Gains of every link ``(E,U,K)`` given positions and the LoS mask ``(E,U,K)``."""
        ...

    # Optional: ``large_scale_gain(uav_xyz_m, user_xyz_m, los, rng) -> (E,U,K)``, the
    # ``pathloss_gain`` of :meth:`sample` without the fading draw (a look-ahead at mean CSI
    # needs no fading). :func:`large_scale_gain` falls back to ``sample`` when it is absent.


def large_scale_gain(
    channel: ChannelModel,
    uav_xyz_m: torch.Tensor,
    user_xyz_m: torch.Tensor,
    los: torch.Tensor,
    rng: BatchedRNG,
) -> torch.Tensor:
    """``(E,U,K)`` the channel's ``pathloss_gain`` (linear) without drawing the fading, where
    the plugin offers ``large_scale_gain``; else that of a full :meth:`ChannelModel.sample`."""
    fn = getattr(channel, "large_scale_gain", None)
    if fn is not None:
        return fn(uav_xyz_m, user_xyz_m, los, rng)
    return channel.sample(uav_xyz_m, user_xyz_m, los, rng).pathloss_gain


@runtime_checkable
class AssociationModel(Protocol):
    """Which UAV serves each user."""

    Params: ClassVar[type[BaseModel]]

    def associate(
        self, gain: torch.Tensor, uav_xy_m: torch.Tensor, user_xy_m: torch.Tensor
    ) -> torch.Tensor:
        """``gain (E,U,K)`` -> ``(E,K)`` int64 index of the serving UAV, in ``[0, U)``."""
        ...


# ----------------------------------------------------------------------------------------
# Allocation (problem P2)
# ----------------------------------------------------------------------------------------
@dataclass
class Allocation:
    """One slot's radio allocation of N cells (rows) of K users.

    Inactive users (not served by the cell) get zeros everywhere.

    Attributes:
        bandwidth_hz: ``(N, K)``, ``b_k >= 0``, ``sum_k b_k <= B_max``.
        power_w: ``(N, K)``, ``p_k >= 0``, ``sum_k p_k <= P_max``.
        slack_bps: ``(N, K)``, ``0 <= s_k <= R_min / 10``.
        rate_bps: ``(N, K)``, delivered rate ``R_k`` (capped so ``sum_k R_k <= C_f``).
        feasible: ``(N,)`` bool, every active user met ``R_k >= R_min - s_k``.
    """

    bandwidth_hz: torch.Tensor
    power_w: torch.Tensor
    slack_bps: torch.Tensor
    rate_bps: torch.Tensor
    feasible: torch.Tensor


@runtime_checkable
class Allocator(Protocol):
    """Per-slot bandwidth and power allocation (problem P2)."""

    Params: ClassVar[type[BaseModel]]

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` is ``a_k = beta_k |g_k|^2 / N0`` [Hz/W]; ``active (N,K)`` bool."""
        ...


# ----------------------------------------------------------------------------------------
# Reward and planners
# ----------------------------------------------------------------------------------------
@dataclass
class SlotOutcome:
    """What the reward sees of one slot. Shapes ``(E, U, K)`` unless stated."""

    rate_bps: torch.Tensor
    slack_bps: torch.Tensor
    served: torch.Tensor  # bool, user k served by UAV u
    feasible: torch.Tensor  # (E, U) bool
    displacement_m: torch.Tensor  # (E, U, 2)
    budget: Budget
    uav_xy_m: torch.Tensor | None = None  # (E, U, 2) UAV positions after the move


@runtime_checkable
class RewardModel(Protocol):
    """Per-UAV reward of a slot, and whether the slot ends the episode (the simulator calls
    both every slot)."""

    Params: ClassVar[type[BaseModel]]

    def __call__(self, outcome: SlotOutcome) -> torch.Tensor:
        """``(E, U)`` finite rewards."""
        ...

    def terminates(self, outcome: SlotOutcome) -> torch.Tensor:
        """``(E,)`` bool: the episode ends on this slot (all False: it runs to the horizon)."""
        ...


@runtime_checkable
class Planner(Protocol):
    """A way to fly the UAVs. Built as ``cls(params, ctx, sim)`` with the simulator it flies."""

    Params: ClassVar[type[BaseModel]]

    def reset(self, mask: torch.Tensor) -> None:
        """Forget per-episode memory of the environments in ``mask (E,)``."""
        ...

    def act(self) -> torch.Tensor:
        """Displacements ``(E, U, 2)`` in metres for the simulator's current state."""
        ...
