"""Random waypoint mobility (Johnson & Maltz, 1996), batched, in a city.

Every user repeats: pick a destination uniformly in the area outside the buildings and a speed
``v ~ U[v_min, v_max]``; walk there in a straight line; pause ``T ~ U[pause_min, pause_max]``
seconds; repeat. In a city a straight path may cross a building, so a destination is drawn
from ``waypoint_candidates`` uniform candidates, preferring the first one that is both free
and reachable in a straight line (no building on the segment), then the first free one, then
a spot of a fixed raster of free cell centres. If the path still turns out blocked on the way
(the shared motion rule :func:`aeronet.core.motion.move` deflected or stopped the user),
the user picks a new destination at once.

Choices stated:
- ``speed_min_mps > 0`` is required: with ``v_min = 0`` the mean speed of RWP decays to zero
  over time (Yoon, Liu & Noble, "Random waypoint considered harmful", INFOCOM 2003).
- Time is slotted (``dt_s``): a user that reaches its waypoint stops there for the rest of the
  slot, and pauses last a whole number of slots (``ceil(T / dt)``, at least one slot if T > 0).
- At reset every user stands at a uniform free spot with a fresh destination and no pause
  (the model starts out of its stationary regime, as in Johnson & Maltz's simulations).
- Groups of the scenario's layout are ignored: every user is an individual (``user_group`` is
  all -1, ``rp_xy_m`` is ``(E, 0, 2)``); a join/leave rule does not apply.

All draws come from the environment's counter-based RNG (streams ``rwp.*``), so an
environment's trajectory depends only on its own seed.
"""

from __future__ import annotations

import torch
from pydantic import Field, model_validator

from aeronet.core.motion import move
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, MobilityState, PluginParams
from aeronet_mobility_extra.sampling import free_grid, pick_free


class RandomWaypoint:
    """Random waypoint users: straight walks to random free destinations, with pauses.

    State extras (all ``(E, K, ...)``): ``waypoint_xy_m (E,K,2)`` destination [m],
    ``speed_mps (E,K)`` speed of the current leg [m/s], ``pause_s (E,K)`` pause left [s].
    """

    class Params(PluginParams):
        speed_min_mps: float = Field(0.5, gt=0, description="v_min of a leg [m/s] (> 0, see docs)")
        speed_max_mps: float = Field(2.0, gt=0, description="v_max of a leg [m/s]")
        pause_min_s: float = Field(0.0, ge=0, description="shortest pause at a waypoint [s]")
        pause_max_s: float = Field(5.0, ge=0, description="longest pause at a waypoint [s]")
        waypoint_candidates: int = Field(
            8, ge=1, le=64, description="uniform candidates per destination draw"
        )
        clear_path: bool = Field(
            True, description="prefer destinations reachable in a straight line (no building)"
        )
        move_retries: int = Field(
            4, ge=0, le=16, description="retries of the shared motion rule when a step is blocked"
        )
        move_shrink: float = Field(0.5, gt=0, le=1, description="step factor per retry")

        @model_validator(mode="after")
        def _ranges(self) -> RandomWaypoint.Params:
            if self.speed_min_mps > self.speed_max_mps:
                raise ValueError(
                    f"speed_min_mps = {self.speed_min_mps} exceeds speed_max_mps = {self.speed_max_mps}"
                )
            if self.pause_min_s > self.pause_max_s:
                raise ValueError(
                    f"pause_min_s = {self.pause_min_s} exceeds pause_max_s = {self.pause_max_s}"
                )
            return self

    def __init__(self, params: Params, ctx: BuildContext) -> None:
        self.params = params
        self.area_m = (float(ctx.world.area_m[0]), float(ctx.world.area_m[1]))
        self.dt_s = float(ctx.world.dt_s)
        self.num_users = ctx.world.layout.num_users
        self.dtype = ctx.world.dtype
        self.device = ctx.world.device
        self.city = ctx.city
        self.grid = free_grid(self.area_m, self.city, self.dtype, self.device)
        # Tolerance [m] of "the user went where it was told" (float rounding of x + step).
        self.tol_m = 1e-5 * max(self.area_m)

    # -- draws ---------------------------------------------------------------------------
    def _destinations(
        self, rng: BatchedRNG, origin: torch.Tensor | None, need: torch.Tensor, tag: str
    ) -> torch.Tensor:
        """``(E,K,2)`` new destinations where ``need`` (origin, or garbage, elsewhere)."""
        k, c = self.num_users, self.params.waypoint_candidates
        area = torch.tensor(self.area_m, dtype=self.dtype, device=rng.device)
        cand = rng.uniform(f"rwp.{tag}", (k, c, 2), self.dtype) * area
        fallback = rng.uniform(f"rwp.{tag}.fallback", (k,), self.dtype)
        origin = origin if self.params.clear_path else None
        return pick_free(cand, fallback, need, self.grid, self.area_m, self.city, origin)

    def _speeds(self, rng: BatchedRNG) -> torch.Tensor:
        p = self.params
        u = rng.uniform("rwp.speed", (self.num_users,), self.dtype)
        return p.speed_min_mps + (p.speed_max_mps - p.speed_min_mps) * u

    def _pauses(self, rng: BatchedRNG) -> torch.Tensor:
        p = self.params
        u = rng.uniform("rwp.pause", (self.num_users,), self.dtype)
        return p.pause_min_s + (p.pause_max_s - p.pause_min_s) * u

    # -- protocol ------------------------------------------------------------------------
    def reset(self, num_envs: int, rng: BatchedRNG) -> MobilityState:
        """Users at uniform free spots, each with a destination and a speed, not paused."""
        if num_envs != rng.num_envs:
            raise ValueError(f"num_envs = {num_envs} but the rng has {rng.num_envs} envs")
        e, k, dev = num_envs, self.num_users, rng.device
        everyone = torch.ones((e, k), dtype=torch.bool, device=dev)
        xy = self._destinations(rng, None, everyone, "start")
        waypoint = self._destinations(rng, xy, everyone, "waypoint")
        return MobilityState(
            user_xy_m=xy,
            user_group=torch.full((e, k), -1, dtype=torch.int64, device=dev),
            rp_xy_m=torch.zeros((e, 0, 2), dtype=self.dtype, device=dev),
            extra={
                "waypoint_xy_m": waypoint,
                "speed_mps": self._speeds(rng),
                "pause_s": torch.zeros((e, k), dtype=self.dtype, device=dev),
            },
        )

    def step(self, state: MobilityState, rng: BatchedRNG) -> MobilityState:
        """One slot: paused users wait, the others walk ``speed * dt`` toward their waypoint."""
        xy = state.user_xy_m
        waypoint = state.extra["waypoint_xy_m"]
        speed = state.extra["speed_mps"]
        pause = state.extra["pause_s"]
        moving = pause <= 0
        delta = waypoint - xy
        dist = torch.linalg.vector_norm(delta, dim=-1)
        reach = speed * self.dt_s
        arrive = dist <= reach
        scale = torch.where(arrive, torch.ones_like(dist), reach / dist.clamp(min=1e-12))
        wanted = delta * scale[..., None]
        new, blocked = move(
            xy,
            wanted,
            self.area_m,
            self.city,
            rng,
            stream="rwp.move",
            retries=self.params.move_retries,
            shrink=self.params.move_shrink,
            active=moving,
        )
        off_course = torch.linalg.vector_norm(new - (xy + wanted), dim=-1) > self.tol_m
        detour = moving & (blocked | off_course)
        arrived = moving & arrive & ~detour
        new = torch.where(arrived[..., None], waypoint, new)  # land exactly on the waypoint
        # Arrivals pause (whole slots), then leave for a new waypoint at a new speed; a user
        # whose straight path turned out blocked re-routes at once, without pausing.
        fresh = arrived | detour
        next_waypoint = torch.where(
            fresh[..., None], self._destinations(rng, new, fresh, "waypoint"), waypoint
        )
        next_speed = torch.where(fresh, self._speeds(rng), speed)
        left = torch.where(moving, torch.zeros_like(pause), (pause - self.dt_s).clamp(min=0.0))
        next_pause = torch.where(arrived, self._pauses(rng), left)
        return MobilityState(
            user_xy_m=new,
            user_group=state.user_group.clone(),
            rp_xy_m=state.rp_xy_m.clone(),
            extra={"waypoint_xy_m": next_waypoint, "speed_mps": next_speed, "pause_s": next_pause},
        )
