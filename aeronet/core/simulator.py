"""The batched simulator: E worlds stepped together with broadcast torch operations.

One slot (``dt_s``) of every environment, in order:

1. the UAV displacement is mapped onto the ``v_max * dt`` disc, then moved by the shared
   motion rule (boundary reflection, rejection of moves into buildings at least as tall as H,
   retries with a new direction and a shorter step) and the UAV separation rule;
2. the users move (the mobility plugin: groups, individuals, join/leave);
3. the radio: LoS (LoS plugin), path loss and fading (channel plugin), user association,
   then problem P2 (allocator plugin) for each UAV's cell;
4. the reward (reward plugin) and the episode flags.

The PettingZoo env (E = 1) and the rsl-rl adapter (E x U policy rows) are thin views of this
class. All randomness comes from one counter-based :class:`BatchedRNG`, so environment i's
trajectory is a pure function of its episode seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from aeronet.channel.rate import delivered_rate_bps, gain_hz_per_w, outage
from aeronet.city.geometry import CityGeometry
from aeronet.config import PluginSpec, Scenario, WorldScenario, load_scenario
from aeronet.core.kinematics import clip_to_disc
from aeronet.core.kmeans import kmeans
from aeronet.core.motion import move, points_blocked
from aeronet.core.observation import Observer
from aeronet.core.rng import BatchedRNG, salted, splitmix64
from aeronet.core.state import SlotRecord
from aeronet.errors import DeviceError
from aeronet.interfaces import (
    Allocation,
    Budget,
    BuildContext,
    ChannelSample,
    CsiMode,
    MobilityState,
    RadioSpec,
    SlotOutcome,
    UserLayout,
    WorldSpec,
    large_scale_gain,
)
from aeronet.registry import registry

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def resolve_device(name: str) -> torch.device:
    """``'cpu' | 'cuda' | 'cuda:N' | 'auto'`` -> a device that exists here, or DeviceError."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DeviceError(
                f"device {name!r} requested but CUDA is not available on this machine "
                f"(torch {torch.__version__}); use device: cpu or device: auto"
            )
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise DeviceError(
                f"device {name!r} requested but only {torch.cuda.device_count()} GPU(s) exist"
            )
    return torch.device(name)


def served_mask(serving: torch.Tensor, num_uavs: int) -> torch.Tensor:
    """``serving (E, K)`` int64 UAV of each user -> ``served (E, U, K)`` bool.

    ``one_hot(...).permute(0, 2, 1).bool()`` in one comparison (one_hot builds and copies
    int64 tensors: ~20x slower on the look-ahead's 4224 x 22 cells). An index outside
    ``[0, U)`` (an association plugin's bug) is an error, as one_hot makes it.
    """
    if serving.numel():
        lo, hi = (int(x) for x in torch.aminmax(serving))
        if lo < 0 or hi >= num_uavs:
            raise ValueError(
                f"association returned a UAV index outside [0, {num_uavs}): min {lo}, max {hi}"
            )
    uavs = torch.arange(num_uavs, device=serving.device).view(1, num_uavs, 1)
    return serving.unsqueeze(1) == uavs


def build_plugin(kind: str, spec: PluginSpec, ctx: BuildContext) -> Any:
    """Instantiate the plugin ``spec`` of ``kind`` with validated params (its registry's
    :meth:`~aeronet.registry.Registry.build`)."""
    return registry(kind).build(spec, ctx)


def build_city(scenario: WorldScenario, device: torch.device, dtype: torch.dtype) -> CityGeometry:
    world = world_spec(scenario, device, dtype)
    source = build_plugin("city", scenario.city, BuildContext(world=world))
    buildings = source.buildings(world.area_m)  # fills the source's report, if it keeps one
    report = getattr(source, "report", None)
    return CityGeometry.from_buildings(buildings, device=device, dtype=dtype, report=report)


def world_spec(scenario: WorldScenario, device: torch.device, dtype: torch.dtype) -> WorldSpec:
    """The typed world scalars of ``scenario`` that every plugin may read."""
    u = scenario.users
    return WorldSpec(
        area_m=tuple(scenario.world.area_m),
        dt_s=scenario.world.dt_s,
        horizon_slots=scenario.world.horizon_slots,
        altitude_m=scenario.uav.altitude_m,
        num_uavs=scenario.uav.count,
        layout=UserLayout(u.num_groups, u.group_size, u.num_individuals),
        device=device,
        dtype=dtype,
        user_height_m=u.height_m,
    )


def radio_spec(scenario: WorldScenario) -> RadioSpec:
    """The typed radio scalars of ``scenario``: noise, CSI mode, budget."""
    a = scenario.allocation
    return RadioSpec(
        noise_psd_w_per_hz=scenario.channel.noise_psd_w_per_hz,
        csi=scenario.channel.csi,
        budget=Budget(a.bandwidth_max_hz, a.power_max_w, a.rate_min_bps, a.fronthaul_bps),
    )


def build_context(
    scenario: WorldScenario,
    device: torch.device,
    dtype: torch.dtype,
    city: CityGeometry | None = None,
) -> BuildContext:
    """The :class:`BuildContext` plugins of ``scenario`` are built with."""
    return BuildContext(
        world=world_spec(scenario, device, dtype), city=city, radio=radio_spec(scenario)
    )


@dataclass
class Radio:
    """The radio outcome of a set of UAV positions. Shapes ``(E, U, K)`` unless stated."""

    los: torch.Tensor
    pathloss_gain: torch.Tensor
    fading_power: torch.Tensor
    serving_uav: torch.Tensor  # (E, K)
    served: torch.Tensor  # bool
    allocation: Allocation  # fields (E, U, K); feasible (E, U); rate_bps = delivered rate
    planned_rate_bps: torch.Tensor | None = None  # the allocator's rate (None: = delivered)
    outage: torch.Tensor | None = None  # bool: plan met QoS, delivery did not (statistical CSI)


def _allocate_changed_cells(
    allocate: Any,
    gain: torch.Tensor,
    served: torch.Tensor,
    budget: Budget,
    previous: Radio,
    changed: torch.Tensor,
    repeats: int = 1,
) -> Allocation:
    """The allocation of cells ``(N, U, K)``, ``N = E * repeats``: world ``n`` reuses
    ``previous``'s world ``n // repeats`` (``previous`` has ``E`` worlds) where a cell's links
    (``changed (N, U)`` False) and users are the same, and ``allocate`` runs on the others."""
    n, u, k = served.shape

    def prev_rows(x: torch.Tensor) -> torch.Tensor:  # (E, U, ...) -> (N * U, ...), a copy
        return x.repeat_interleave(repeats, 0).reshape(n * u, *x.shape[2:])

    prev = previous.allocation
    planned = prev.rate_bps if previous.planned_rate_bps is None else previous.planned_rate_bps
    was_served = previous.served.repeat_interleave(repeats, 0)
    fresh = (changed | (served != was_served).any(-1)).reshape(-1)  # (N*U,)
    fields = [prev_rows(x) for x in (prev.bandwidth_hz, prev.power_w, prev.slack_bps, planned)]
    feasible = prev_rows(prev.feasible)
    rows = fresh.nonzero().squeeze(-1)
    if rows.numel():
        new = allocate(gain.reshape(n * u, k)[rows], served.reshape(n * u, k)[rows], budget)
        for dst, src in zip(fields, (new.bandwidth_hz, new.power_w, new.slack_bps, new.rate_bps)):
            dst.index_copy_(0, rows, src.to(dst.dtype))
        feasible.index_copy_(0, rows, new.feasible)
    return Allocation(*fields, feasible=feasible)


@dataclass
class StepResult:
    """``reward (E,U)``, ``terminated (E,)`` and ``truncated (E,)`` of one slot."""

    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor


class Simulator:
    """E batched worlds of one scenario's world part (:class:`~aeronet.config.WorldScenario`).

    Attributes:
        uav_xy_m: ``(E, U, 2)`` UAV positions (altitude ``scenario.uav.altitude_m``).
        mob: the users' :class:`MobilityState` (``user_xy_m (E,K,2)``, ``user_group (E,K)``, ...).
        slot: ``(E,)`` int64 slots elapsed in the current episode.
        episode_seed: ``(E,)`` int64 seed of each environment's current episode.
        record: :class:`SlotRecord` of the last slot.
    """

    def __init__(
        self,
        scenario: WorldScenario,
        num_envs: int = 1,
        device: str | torch.device | None = None,
        seed: int | None = None,
        first_env_id: int = 0,
    ) -> None:
        """``first_env_id``: the id of this simulator's first environment (ids ``first_env_id
        ... + num_envs - 1``). Training episode seeds are a hash of the simulator seed and the
        id, so a shard of a larger batch (:mod:`aeronet.envs.sharded`) simulates exactly
        the environments it stands for."""
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if first_env_id < 0:
            raise ValueError(f"first_env_id must be >= 0, got {first_env_id}")
        # The simulator reads the world part only (a whole Scenario's train/evaluation/studies
        # are the run's business).
        scenario = scenario.world_scenario()
        self.scenario: WorldScenario = scenario
        self.num_envs = num_envs
        self.device = resolve_device(str(device) if device is not None else scenario.device)
        self.dtype = _DTYPES[scenario.dtype]
        self.seed = scenario.seed if seed is None else seed
        self.city = build_city(scenario, self.device, self.dtype)
        ctx = build_context(scenario, self.device, self.dtype, self.city)
        self.ctx = ctx
        self.world: WorldSpec = ctx.world
        self.radio_spec: RadioSpec = ctx.radio
        self.mobility = build_plugin("mobility", scenario.users.mobility, ctx)
        self.los_model = build_plugin("los", scenario.channel.los, ctx)
        self.channel = build_plugin("channel", scenario.channel.model, ctx)
        self.association = build_plugin("association", scenario.uav.association, ctx)
        self.allocator = build_plugin("allocator", scenario.allocation.allocator, ctx)
        self.reward_model = build_plugin("reward", scenario.reward, ctx)
        self.budget = self.radio_spec.budget
        self.noise_psd_w_per_hz = self.radio_spec.noise_psd_w_per_hz
        self.rng = BatchedRNG(num_envs, self.device)
        #: Set by a joint rollout to share one slot's look-ahead maps between its planners
        #: (:class:`aeronet.core.lookahead.LookaheadMemo`); None: every map is scored.
        self.lookahead_memo: Any = None
        self._observer: Observer | None = None
        self.env_ids = torch.arange(
            first_env_id, first_env_id + num_envs, dtype=torch.int64, device=self.device
        )
        self.episode_count = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.episode_seed = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.slot = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.uav_xy_m = torch.zeros(
            (num_envs, self.num_uavs, 2), dtype=self.dtype, device=self.device
        )
        self.record = SlotRecord.zeros(
            num_envs, self.num_uavs, self.num_users, self.device, self.dtype
        )
        self.mob: MobilityState = self.mobility.reset(num_envs, self.rng)
        self.mob = MobilityState(
            self.mob.user_xy_m.clone(),
            self.mob.user_group.clone(),
            self.mob.rp_xy_m.clone(),
            {k: v.clone() for k, v in self.mob.extra.items()},
        )
        self.reset()

    @classmethod
    def from_scenario(
        cls,
        scenario: Scenario | str | Path | dict,
        num_envs: int = 1,
        overrides: tuple[str, ...] | list[str] = (),
        **kwargs: Any,
    ) -> Simulator:
        return cls(load_scenario(scenario, overrides), num_envs=num_envs, **kwargs)

    # -- sizes -----------------------------------------------------------------------------
    @property
    def num_uavs(self) -> int:
        return self.scenario.uav.count

    @property
    def num_users(self) -> int:
        return self.scenario.users.num_users

    @property
    def horizon(self) -> int:
        return self.scenario.world.horizon_slots

    @property
    def step_max_m(self) -> float:
        return self.scenario.uav.speed_max_mps * self.scenario.world.dt_s

    @property
    def area_m(self) -> tuple[float, float]:
        return self.world.area_m

    # -- episode control -------------------------------------------------------------------
    def derive_seeds(self) -> torch.Tensor:
        """Training episode seeds ``(E,)``: a hash of (simulator seed, env id, episode count)."""
        base = salted(self.env_ids, self.seed * 0x9E3779B1 + 0x5EED)
        return splitmix64(base + self.episode_count * 0x632BE59BD9B4E019)

    def reset(self, mask: torch.Tensor | None = None, seeds: torch.Tensor | None = None) -> None:
        """Start new episodes in the environments of ``mask (E,)`` (all if None).

        ``seeds (E,)`` int64 fixes the episode seeds (evaluation); by default they are derived
        from the simulator seed, the environment id and its episode count (training).
        """
        if mask is None:
            mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        if seeds is None:
            seeds = self.derive_seeds()
        seeds = torch.as_tensor(seeds, dtype=torch.int64, device=self.device)
        self.episode_seed.copy_(torch.where(mask, seeds, self.episode_seed))
        self.episode_count.add_(mask.to(torch.int64))
        self.rng.reseed(seeds, mask)
        fresh = self.mobility.reset(self.num_envs, self.rng)
        self._assign_mobility(fresh, mask)
        start = self._safe_start(self._initial_uav_xy(self.mob.user_xy_m), self.mob.user_xy_m)
        self.uav_xy_m.copy_(torch.where(mask[:, None, None], start, self.uav_xy_m))
        self.slot.copy_(torch.where(mask, torch.zeros_like(self.slot), self.slot))
        self.record.assign(
            SlotRecord.zeros(self.num_envs, self.num_uavs, self.num_users, self.device, self.dtype),
            mask,
        )
        self.rng.counter.add_(mask.to(torch.int64))  # slot 1 draws from counter 1

    def _assign_mobility(self, new: MobilityState, mask: torch.Tensor | None) -> None:
        """Copy ``new`` into the state where ``mask`` ``(E,)`` (None: everywhere, in place
        of a ``where`` with an all-True mask: the same values, ~0.3 ms less at E = 1024)."""
        merged = new if mask is None else self.mob.where(mask, new)
        self.mob.user_xy_m.copy_(merged.user_xy_m)
        self.mob.user_group.copy_(merged.user_group)
        self.mob.rp_xy_m.copy_(merged.rp_xy_m)
        for k, v in self.mob.extra.items():  # the state's keys, as ``where`` takes them
            v.copy_(merged.extra[k])

    def _safe_start(self, start: torch.Tensor, user_xy_m: torch.Tensor) -> torch.Tensor:
        """A start inside a building at least as tall as H could never move (the motion rule
        rejects every step out of it): such a UAV starts above the user nearest to its
        planned start instead (users are never inside buildings)."""
        inside = self._tall_at(start)
        if not bool(inside.any()):
            return start
        d = torch.cdist(start, user_xy_m)  # (E,U,K)
        nearest = torch.gather(user_xy_m, 1, d.argmin(-1)[..., None].expand(-1, -1, 2))  # (E,U,2)
        return torch.where(inside[..., None], nearest, start)

    def _tall_at(self, xy_m: torch.Tensor) -> torch.Tensor:
        """``(E,M)`` bool: the point lies in a building with ``h >= H``."""
        return points_blocked(xy_m, self.area_m, self.city, self.world.altitude_m)

    def _initial_uav_xy(self, user_xy_m: torch.Tensor) -> torch.Tensor:
        init = self.scenario.uav.init
        if init == "kmeans":
            return kmeans(user_xy_m, self.num_uavs)
        if init == "center":
            c = torch.tensor(self.area_m, dtype=self.dtype, device=self.device) / 2
            return c.expand(self.num_envs, self.num_uavs, 2).clone()
        u = self.rng.uniform("uav.init", (self.num_uavs, 2), self.dtype)
        return u * torch.tensor(self.area_m, dtype=self.dtype, device=self.device)

    # -- one slot --------------------------------------------------------------------------
    def step(self, displacement_m: torch.Tensor) -> StepResult:
        """Advance every environment one slot. ``displacement_m (E,U,2)`` metres (clipped)."""
        moved = self.move_world(displacement_m)
        radio = self.radio(self.uav_xy_m, self.mob.user_xy_m, self.rng)
        outcome = self.outcome(radio, moved)
        reward = self.reward_model(outcome)
        self._record(radio, reward, moved)
        self.slot.add_(1)
        terminated = self.reward_model.terminates(outcome)
        truncated = (self.slot >= self.horizon) & ~terminated
        self.rng.advance()
        return StepResult(reward=reward, terminated=terminated, truncated=truncated)

    def move_world(self, displacement_m: torch.Tensor) -> torch.Tensor:
        """Steps 1-2 of a slot: move the UAVs (clipped, motion rules, separation) and the users.

        Returns the UAV displacement actually made ``(E,U,2)``. Does not advance the RNG.
        """
        wanted = clip_to_disc(displacement_m.to(self.device, self.dtype), self.step_max_m)
        old = self.uav_xy_m.clone()
        new, _ = move(
            old,
            wanted,
            self.area_m,
            self.city,
            self.rng,
            stream="uav.move",
            min_height_m=self.world.altitude_m,
        )
        new = self._enforce_separation(old, new)
        self.uav_xy_m.copy_(new)
        self._assign_mobility(self.mobility.step(self.mob, self.rng), None)
        return new - old

    def _enforce_separation(self, old: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """Revert moves that bring two UAVs closer than ``min_separation_m`` (and closer than
        they were): a fixed number (U) of passes, each reverting every UAV of a violating pair."""
        sep = self.scenario.uav.min_separation_m
        if self.num_uavs == 1 or sep <= 0:
            return new
        eye = torch.eye(self.num_uavs, dtype=torch.bool, device=self.device)
        d_old = torch.cdist(old, old)
        for _ in range(self.num_uavs):
            d_new = torch.cdist(new, new)
            bad = (d_new < sep) & (d_new < d_old - 1e-9) & ~eye
            revert = bad.any(-1, keepdim=True)  # (E,U,1)
            new = torch.where(revert, old, new)
        return new

    def radio(
        self,
        uav_xy_m: torch.Tensor,
        user_xy_m: torch.Tensor,
        rng: BatchedRNG,
        csi: CsiMode | None = None,
        allocator: Any | None = None,
    ) -> Radio:
        """LoS, gains, association and allocation for UAVs ``(E,U,2)`` and users ``(E,K,2)``.

        The allocator and the rates see the fading as the CSI mode says (``csi``, default the
        scenario's ``channel.csi``; the planners' look-ahead passes ``"mean"``), through
        :func:`aeronet.channel.rate.gain_hz_per_w`. ``allocator`` replaces the scenario's
        allocator (a look-ahead's cheaper stand-in).
        """
        los, sample = self.links(uav_xy_m, user_xy_m, rng)
        return self.serve(los, sample, uav_xy_m, user_xy_m, csi, allocator)

    def links(
        self,
        uav_xy_m: torch.Tensor,
        user_xy_m: torch.Tensor,
        rng: BatchedRNG,
        fading: bool = True,
    ) -> tuple[torch.Tensor, ChannelSample]:
        """``(los (E,M,K) bool, ChannelSample (E,M,K))`` of M UAV positions ``(E,M,2)`` at the
        flight altitude to the users ``(E,K,2)``: the LoS and channel plugins, nothing else.

        ``fading=False`` (a look-ahead at mean CSI): no fading is drawn and ``fading_power``
        is 1 (``E|g|^2``); the path loss is the same. Draws are keyed by stream, not by order,
        so leaving one out changes no other draw."""
        uav_xyz = torch.cat(
            [uav_xy_m, torch.full_like(uav_xy_m[..., :1], self.world.altitude_m)], -1
        )
        user_xyz = torch.cat(
            [user_xy_m, torch.full_like(user_xy_m[..., :1], self.world.user_height_m)], -1
        )
        los = self.los_model.los(uav_xyz, user_xyz, rng)
        if fading:
            return los, self.channel.sample(uav_xyz, user_xyz, los, rng)
        gain = large_scale_gain(self.channel, uav_xyz, user_xyz, los, rng)
        return los, ChannelSample(gain, torch.ones_like(gain))

    def serve(
        self,
        los: torch.Tensor,
        sample: ChannelSample,
        uav_xy_m: torch.Tensor,
        user_xy_m: torch.Tensor,
        csi: CsiMode | None = None,
        allocator: Any | None = None,
        reuse: tuple[Radio, torch.Tensor, int] | None = None,
    ) -> Radio:
        """Association and allocation on given links (``(E,U,K)``); see :meth:`radio`.

        ``reuse = (radio, changed, repeats)``: a radio of ``E / repeats`` worlds; world ``e``
        here has the links of its world ``e // repeats`` in every cell ``(e, u)`` where
        ``changed (E, U)`` is False (a look-ahead's candidate worlds, where one UAV moves).
        Such a cell keeps that radio's allocation when its users are the same too; only the
        other cells are allocated. Allocators work cell by cell, so the result is
        the full allocation's exactly (tested).
        """
        e, u, k = uav_xy_m.shape[0], uav_xy_m.shape[1], user_xy_m.shape[1]
        serving = self.association.associate(sample.pathloss_gain, uav_xy_m, user_xy_m)
        served = served_mask(serving, u)  # (E,U,K)
        mode = self.radio_spec.csi if csi is None else csi
        gain = gain_hz_per_w(
            sample.pathloss_gain, sample.fading_power, self.noise_psd_w_per_hz, mode
        )
        allocate = (allocator or self.allocator).allocate
        if reuse is None:
            alloc = allocate(gain.reshape(e * u, k), served.reshape(e * u, k), self.budget)
        else:
            alloc = _allocate_changed_cells(allocate, gain, served, self.budget, *reuse)
        bandwidth = alloc.bandwidth_hz.reshape(e, u, k).to(self.dtype)
        power = alloc.power_w.reshape(e, u, k).to(self.dtype)
        slack = alloc.slack_bps.reshape(e, u, k).to(self.dtype)
        planned = alloc.rate_bps.reshape(e, u, k).to(self.dtype)
        # statistical CSI: the plan (on g-bar) meets the slot's |g|^2; elsewhere delivered = plan
        delivered = delivered_rate_bps(
            planned,
            bandwidth,
            power,
            sample.pathloss_gain,
            sample.fading_power,
            self.noise_psd_w_per_hz,
            mode,
        )
        # Only statistical CSI can miss a plan (elsewhere delivered = planned): None there is
        # the all-False outage, without three (E, U, K) passes per slot and per look-ahead map.
        missed = (
            outage(planned, delivered, slack, served, self.budget.rate_min_bps)
            if mode == "statistical"
            else None
        )
        shaped = Allocation(
            bandwidth_hz=bandwidth,
            power_w=power,
            slack_bps=slack,
            rate_bps=delivered,
            feasible=alloc.feasible.reshape(e, u),
        )
        return Radio(
            los,
            sample.pathloss_gain,
            sample.fading_power,
            serving,
            served,
            shaped,
            planned_rate_bps=planned,
            outage=missed,
        )

    def outcome(
        self, radio: Radio, displacement_m: torch.Tensor, uav_xy_m: torch.Tensor | None = None
    ) -> SlotOutcome:
        """What the reward sees: the allocation, the move ``(E,U,2)`` and where the UAVs are
        (``uav_xy_m (E,U,2)``, default the simulator's current positions)."""
        a = radio.allocation
        return SlotOutcome(
            rate_bps=a.rate_bps,
            slack_bps=a.slack_bps,
            served=radio.served,
            feasible=a.feasible,
            displacement_m=displacement_m,
            budget=self.budget,
            uav_xy_m=self.uav_xy_m if uav_xy_m is None else uav_xy_m,
        )

    def _record(self, radio: Radio, reward: torch.Tensor, displacement_m: torch.Tensor) -> None:
        a, served = radio.allocation, radio.served.to(self.dtype)

        def per_user(x: torch.Tensor) -> torch.Tensor:
            return (x * served).sum(1)

        r = self.record
        r.los.copy_(radio.los)
        r.pathloss_gain.copy_(radio.pathloss_gain)
        r.fading_power.copy_(radio.fading_power)
        r.serving_uav.copy_(radio.serving_uav)
        r.bandwidth_hz.copy_(per_user(a.bandwidth_hz))
        r.power_w.copy_(per_user(a.power_w))
        r.slack_bps.copy_(per_user(a.slack_bps))
        r.rate_bps.copy_(per_user(a.rate_bps))
        planned = a.rate_bps if radio.planned_rate_bps is None else radio.planned_rate_bps
        r.planned_rate_bps.copy_(per_user(planned))
        if radio.outage is None:
            r.outage.zero_()
        else:
            r.outage.copy_((radio.outage & radio.served).any(1))
        r.feasible.copy_(a.feasible)
        r.reward.copy_(reward)
        r.displacement_m.copy_(displacement_m)

    # -- views -----------------------------------------------------------------------------
    def observations(self) -> torch.Tensor:
        """``(E, U, D)`` observations per UAV as the scenario's ``observation`` section says:
        eq. (13) normalised by the area, and the optional extensions
        (:class:`aeronet.core.observation.Observer` documents the layout)."""
        return self.observer()

    @property
    def observer(self) -> Observer:
        """The :class:`~aeronet.core.observation.Observer` of the scenario (built on first use)."""
        if self._observer is None:
            self._observer = Observer(self, self.scenario.observation)
        return self._observer

    @property
    def obs_dim(self) -> int:
        return int(self.observer.dim)

    def metrics(self) -> dict[str, torch.Tensor]:
        """Per-environment metrics of the last slot, ``(E,)`` each."""
        rate = self.record.rate_bps
        total = rate.sum(-1)
        jain = total**2 / (self.num_users * (rate**2).sum(-1)).clamp(min=1e-30)
        qos = (rate >= self.budget.rate_min_bps * (1 - 1e-4)).to(self.dtype).mean(-1)
        return {
            "sum_rate_bps": total,
            "jain": jain,
            "qos_satisfaction": qos,
            "infeasible": (~self.record.feasible.all(-1)).to(self.dtype),
            # share of users whose plan met QoS but whose delivery missed it (statistical CSI)
            "outage": self.record.outage.to(self.dtype).mean(-1),
            "reward": self.record.reward.mean(-1),
        }
