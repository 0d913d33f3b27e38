"""Gauss-Markov mobility (Liang & Haas, INFOCOM 1999), batched, in a city.

Speed and heading of every user are first-order autoregressive processes with memory
``alpha`` in [0, 1], slot by slot (``dt_s``)::

    s_n = alpha s_{n-1} + (1 - alpha) s_mean + sqrt(1 - alpha^2) sigma_s w_n
    d_n = alpha d_{n-1} + (1 - alpha) d_mean + sqrt(1 - alpha^2) sigma_d w'_n
    x_n = x_{n-1} + s_{n-1} dt [cos d_{n-1}, sin d_{n-1}]

with ``w, w'`` standard normal. ``alpha = 0`` is a memoryless random walk around the mean,
``alpha = 1`` straight-line motion at constant velocity.

Choices stated:
- Headings are angles: the heading recursion uses ``d_mean`` unwrapped to within pi of
  ``d_{n-1}`` (``d + (1 - alpha) wrap(d_mean - d)``), so a mean of 350 degrees pulls a heading
  of 10 degrees back through 0, not the long way round.
- Speeds are clipped to ``[0, speed_max_mps]`` (a Gaussian speed can go negative).
- Edges (Camp, Boleng & Davies 2002): within ``edge_margin_m`` of the border the mean
  heading points to the area's centre, which turns users away before they hit the wall. Any
  remaining wall hit is reflected by the shared motion rule
  (:func:`aeronet.core.motion.move`), which also rejects moves into buildings (retrying
  new directions with shorter steps). The heading then follows the path actually taken
  (reversed if the user could not move at all), so the process does not push into the wall.
- ``mean_direction_rad: null`` gives every user its own mean heading, uniform at reset.
- Groups of the scenario's layout are ignored: every user is an individual (``user_group`` is
  all -1, ``rp_xy_m`` is ``(E, 0, 2)``).

All draws come from the environment's counter-based RNG (streams ``gm.*``).
"""

from __future__ import annotations

import math

import torch
from pydantic import Field, model_validator

from aeronet.core.motion import move
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, MobilityState, PluginParams
from aeronet_mobility_extra.sampling import free_grid, pick_free

_START_CANDIDATES = 16


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles [rad] wrapped into ``[-pi, pi)``."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


class GaussMarkov:
    """Gauss-Markov users: correlated speed and heading, steered away from the edges.

    State extras (all ``(E, K)``): ``speed_mps`` [m/s], ``direction_rad`` heading [rad] from
    the x axis, ``mean_direction_rad`` each user's mean heading [rad].
    """

    class Params(PluginParams):
        alpha: float = Field(
            0.75, ge=0, le=1, description="memory: 0 random walk, 1 constant velocity"
        )
        mean_speed_mps: float = Field(
            1.0, ge=0, description="s_mean, the asymptotic mean speed [m/s]"
        )
        speed_std_mps: float = Field(
            0.5, ge=0, description="sigma_s, asymptotic std of the speed [m/s]"
        )
        direction_std_rad: float = Field(
            0.5, ge=0, description="sigma_d, asymptotic std of the heading [rad]"
        )
        mean_direction_rad: float | None = Field(
            None, description="d_mean for every user [rad]; null: uniform per user at reset"
        )
        speed_max_mps: float = Field(2.0, gt=0, description="speeds are clipped to [0, this] [m/s]")
        edge_margin_m: float = Field(
            10.0, ge=0, description="within this of the border d_mean points to the centre [m]"
        )
        move_retries: int = Field(
            4, ge=0, le=16, description="retries of the motion rule when blocked"
        )
        move_shrink: float = Field(0.5, gt=0, le=1, description="step factor per retry")

        @model_validator(mode="after")
        def _speeds(self) -> GaussMarkov.Params:
            if self.mean_speed_mps > self.speed_max_mps:
                raise ValueError(
                    f"mean_speed_mps = {self.mean_speed_mps} exceeds speed_max_mps = {self.speed_max_mps}"
                )
            return self

    def __init__(self, params: Params, ctx: BuildContext) -> None:
        self.params = params
        self.area_m = (float(ctx.world.area_m[0]), float(ctx.world.area_m[1]))
        self.dt_s = float(ctx.world.dt_s)
        self.num_users = ctx.world.layout.num_users
        self.dtype = ctx.world.dtype
        self.city = ctx.city
        self.grid = free_grid(self.area_m, self.city, self.dtype, ctx.world.device)
        self.tol_m = 1e-5 * max(self.area_m)

    def reset(self, num_envs: int, rng: BatchedRNG) -> MobilityState:
        """Users at uniform free spots, at the mean speed, with uniform headings."""
        if num_envs != rng.num_envs:
            raise ValueError(f"num_envs = {num_envs} but the rng has {rng.num_envs} envs")
        p, e, k, dev = self.params, num_envs, self.num_users, rng.device
        area = torch.tensor(self.area_m, dtype=self.dtype, device=dev)
        cand = rng.uniform("gm.start", (k, _START_CANDIDATES, 2), self.dtype) * area
        fallback = rng.uniform("gm.start.fallback", (k,), self.dtype)
        everyone = torch.ones((e, k), dtype=torch.bool, device=dev)
        xy = pick_free(cand, fallback, everyone, self.grid, self.area_m, self.city)
        heading = wrap_angle(2 * math.pi * rng.uniform("gm.direction0", (k,), self.dtype))
        if p.mean_direction_rad is None:
            mean_dir = wrap_angle(2 * math.pi * rng.uniform("gm.mean_direction", (k,), self.dtype))
        else:
            fixed = (p.mean_direction_rad + math.pi) % (2 * math.pi) - math.pi
            mean_dir = torch.full((e, k), fixed, dtype=self.dtype, device=dev)
        return MobilityState(
            user_xy_m=xy,
            user_group=torch.full((e, k), -1, dtype=torch.int64, device=dev),
            rp_xy_m=torch.zeros((e, 0, 2), dtype=self.dtype, device=dev),
            extra={
                "speed_mps": torch.full((e, k), p.mean_speed_mps, dtype=self.dtype, device=dev),
                "direction_rad": heading,
                "mean_direction_rad": mean_dir,
            },
        )

    def _effective_mean(self, xy: torch.Tensor, mean_dir: torch.Tensor) -> torch.Tensor:
        """``d_mean`` per user, replaced by the heading to the centre near the border."""
        m = self.params.edge_margin_m
        if m <= 0:
            return mean_dir
        x_max, y_max = self.area_m
        x, y = xy[..., 0], xy[..., 1]
        near = (x < m) | (x > x_max - m) | (y < m) | (y > y_max - m)
        to_centre = torch.atan2(0.5 * y_max - y, 0.5 * x_max - x)
        return torch.where(near, to_centre, mean_dir)

    def step(self, state: MobilityState, rng: BatchedRNG) -> MobilityState:
        """Move with the previous speed and heading, then update both (eq. above)."""
        p = self.params
        xy = state.user_xy_m
        speed = state.extra["speed_mps"]
        heading = state.extra["direction_rad"]
        mean_dir = state.extra["mean_direction_rad"]
        length = speed * self.dt_s
        wanted = torch.stack((length * torch.cos(heading), length * torch.sin(heading)), -1)
        new, blocked = move(
            xy,
            wanted,
            self.area_m,
            self.city,
            rng,
            stream="gm.move",
            retries=p.move_retries,
            shrink=p.move_shrink,
        )
        # Follow the path actually taken after a reflection or a detour; turn round if stuck.
        taken = new - xy
        off_course = torch.linalg.vector_norm(new - (xy + wanted), dim=-1) > self.tol_m
        moved = torch.linalg.vector_norm(taken, dim=-1) > self.tol_m
        heading = torch.where(
            off_course & moved, torch.atan2(taken[..., 1], taken[..., 0]), heading
        )
        heading = torch.where(blocked, heading + math.pi, heading)

        k = self.num_users
        a = p.alpha
        noise = math.sqrt(max(0.0, 1.0 - a * a))
        w_s = rng.normal("gm.speed", (k,), self.dtype)
        w_d = rng.normal("gm.direction", (k,), self.dtype)
        target = self._effective_mean(new, mean_dir)
        next_speed = a * speed + (1 - a) * p.mean_speed_mps + noise * p.speed_std_mps * w_s
        next_speed = next_speed.clamp(0.0, p.speed_max_mps)
        next_heading = (
            heading + (1 - a) * wrap_angle(target - heading) + noise * p.direction_std_rad * w_d
        )
        return MobilityState(
            user_xy_m=new,
            user_group=state.user_group.clone(),
            rp_xy_m=state.rp_xy_m.clone(),
            extra={
                "speed_mps": next_speed,
                "direction_rad": wrap_angle(next_heading),
                "mean_direction_rad": mean_dir.clone(),
            },
        )
