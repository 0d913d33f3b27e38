"""Hybrid mobility: reference-point group mobility (RPGM) plus random-walk individuals, with
join/leave (paper Section II-A, eqs. (1)-(3); SPEC section 2).

One slot, in order. All of the slot's own uniforms come from one draw of stream
``mobility.step`` (per RP and user: step length, heading, retry direction; per user the
resampled deviation if any); the membership rule draws its own coins.

1. **Proposals.** RPs, eq. (1): step ``U[0, v dt]``, heading ``U[0, 2 pi)``. Every user draws
   a random-walk step ``w`` the same way. A member's proposed offset from its RP is, for
   ``deviation: random_walk``, its current actual offset plus ``w`` (the deviation's own bounded
   random walk: members fluctuate and can drift away); for ``deviation: resample`` (the literal
   eq. (2)) a fresh point uniform in the disc of radius ``deviation_max_m``.
2. **Leave** (:meth:`MembershipRule.detach` on the proposed offsets): members beyond ``d_g``
   leave with ``p_leave`` (and take the individual step ``w`` this slot), the others have their
   offset projected back onto the ``d_g`` circle.
3. **Move**, RPs and users in one :func:`~aeronet.core.motion.move` call (reflection at the
   walls, rejection by buildings, retries). RPs are movers like any other (SPEC 2 lists them):
   buildings block them, so a group's centre walks the streets instead of crossing blocks its
   members would have to walk around. Individuals move by ``w`` (eq. (3)); members move from
   their old position toward ``RP_aim + offset``, where ``RP_aim`` is the RP's unobstructed,
   reflected new position (one call for all movers is much cheaper than two; if a building
   turns the RP back, which happens to ~1% of RP moves, its members catch up the next slot). So
   no member ever enters a building. A member's step is capped at ``member_step_max_m``
   (``2 v dt`` for random_walk: the RP's step plus the deviation's step, which the projection
   preserves; ``v dt + 2 deviation_max_m`` for resample); the cap binds only for a member that
   lags its target after being blocked.
4. **Join** (:meth:`MembershipRule.attach` on the final positions): individuals (since the slot
   began) within ``d_g`` of an RP join the nearest group with ``p_join``.

The deviation of a member is its *actual* offset from its RP (``extra["deviation_m"]``), so a
member held back by a building simply carries a larger offset.

On the CPU (float32, the built-in membership rules) the slot's elementwise passes run in C
(:mod:`aeronet.native.rpgm`, :meth:`HybridRpgm._step_native`) around the same torch calls for
``cos``, ``sin``, ``sqrt`` and the move, with the same values; the torch code runs elsewhere.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from typing import Literal

import torch
from pydantic import Field

from aeronet.city.geometry import CityGeometry
from aeronet.core.motion import move, points_blocked, reflect
from aeronet.core.rng import BatchedRNG
from aeronet.core.xy_ops import gather_xy, where_xy
from aeronet.interfaces import BuildContext, MobilityState, PluginParams, UserLayout
from aeronet.mobility.membership import DistanceProbabilistic, FixedMembership, MembershipSpec
from aeronet.native import rpgm as native_rpgm

#: Placement candidates per entity and round at reset, and the most rounds before giving up.
_CANDIDATES = 16
_ROUNDS = 16


def polar(length: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """``length, angle (...)`` -> vectors ``(..., 2)``."""
    return torch.stack((length * torch.cos(angle), length * torch.sin(angle)), -1)


def at_group(rp_xy_m: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
    """``rp_xy_m (E, G, 2)``, ``group (E, K)`` -> ``(E, K, 2)`` each user's RP (garbage if -1)."""
    return gather_xy(rp_xy_m, group.clamp(min=0))


def _first_free(
    propose: Callable[[int], torch.Tensor],
    area_m: tuple[float, float],
    city: CityGeometry | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The first candidate inside the area and outside every building, per entity.

    ``propose(round) -> (E, n, C, 2)`` candidates; rounds go on until every entity has one
    (at most ``_ROUNDS``; stopping early changes nothing, later rounds only fill gaps).
    Returns ``xy (E, n, 2)`` and ``found (E, n)`` bool.
    """
    xy = found = None
    for r in range(_ROUNDS):
        cand = propose(r)
        e, n, c, _ = cand.shape
        area = torch.tensor(area_m, dtype=cand.dtype, device=cand.device)
        ok = ((cand >= 0) & (cand <= area)).all(-1)
        ok &= ~points_blocked(cand.reshape(e, n * c, 2), area_m, city).view(e, n, c)
        first = ok.to(torch.uint8).argmax(-1)  # index of the first valid candidate
        pick = torch.gather(cand, 2, first[..., None, None].expand(e, n, 1, 2)).squeeze(2)
        if xy is None:
            xy, found = pick, ok.any(-1)
        else:
            take = ~found & ok.any(-1)
            xy = torch.where(take[..., None], pick, xy)
            found = found | take
        if bool(found.all()):
            break
    return xy, found


def place_users(
    layout: UserLayout,
    area_m: tuple[float, float],
    city: CityGeometry | None,
    rng: BatchedRNG,
    spread_m: float,
    dtype: torch.dtype = torch.float32,
) -> MobilityState:
    """Initial users, ``rng.num_envs`` environments: RPs and individuals uniform in the area
    outside buildings, members uniform in the disc of radius ``spread_m`` around their RP (inside
    the area, outside buildings; at the RP itself if no candidate fits). Users ``0 .. G*S-1``
    are in group ``k // S``, the rest are individuals (-1).

    Raises:
        RuntimeError: no free spot for an RP or an individual (the city covers the area).
    """
    g, s, ni = layout.num_groups, layout.group_size, layout.num_individuals
    e, dev = rng.num_envs, rng.device
    area = torch.tensor(area_m, dtype=dtype, device=dev)

    def uniform(stream: str, n: int) -> Callable[[int], torch.Tensor]:
        return lambda r: rng.uniform(stream, (n, _CANDIDATES, 2), dtype, index=r) * area

    rp, ok_rp = _first_free(uniform("mobility.reset.rp", g), area_m, city)
    ind, ok_ind = _first_free(uniform("mobility.reset.individual", ni), area_m, city)
    if not (bool(ok_rp.all()) and bool(ok_ind.all())):
        raise RuntimeError(
            f"could not place users outside buildings after {_ROUNDS * _CANDIDATES} uniform "
            "candidates: the buildings cover (almost) the whole area"
        )
    centre = rp.repeat_interleave(s, dim=1)  # (E, G*S, 2)

    def around(r: int) -> torch.Tensor:
        u = rng.uniform("mobility.reset.member", (g * s, _CANDIDATES, 2), dtype, index=r)
        offset = polar(spread_m * torch.sqrt(u[..., 0]), 2.0 * math.pi * u[..., 1])
        return centre[:, :, None, :] + offset

    mem, ok_mem = _first_free(around, area_m, city)
    mem = torch.where(ok_mem[..., None], mem, centre)
    xy = torch.cat((mem, ind), 1)
    group = torch.full((e, g * s + ni), -1, dtype=torch.int64, device=dev)
    group[:, : g * s] = torch.arange(g * s, device=dev) // s
    deviation = torch.cat((mem - centre, torch.zeros_like(ind)), 1)
    flags = torch.zeros(group.shape, dtype=torch.bool, device=dev)
    extra = {"deviation_m": deviation, "joined": flags, "left": flags.clone()}
    return MobilityState(user_xy_m=xy, user_group=group, rp_xy_m=rp, extra=extra)


class HybridRpgm:
    """RPGM groups and random-walk individuals with a pluggable join/leave rule."""

    class Params(PluginParams):
        speed_max_mps: float = Field(2.0, ge=0, description="r_d^max: user speed bound [m/s]")
        deviation: Literal["random_walk", "resample"] = Field(
            "random_walk", description="members' deviation: bounded random walk or eq. (2)"
        )
        deviation_max_m: float = Field(
            20.0, ge=0, description="initial spread of members and the resample radius [m]"
        )
        membership: MembershipSpec = Field(
            default_factory=MembershipSpec, description="join/leave rule {name, params}"
        )
        retries: int = Field(8, ge=0, le=32, description="retries of a blocked move")
        shrink: float = Field(0.5, gt=0, le=1, description="step factor per retry")

    def __init__(self, params: Params, ctx: BuildContext) -> None:
        self.params = params
        world = ctx.world
        self.area_m = (float(world.area_m[0]), float(world.area_m[1]))
        self.layout = world.layout
        self.dtype = world.dtype
        self.city = ctx.city
        self.membership = params.membership.build(ctx)
        self.step_max_m = params.speed_max_mps * world.dt_s
        if params.deviation == "random_walk":
            self.member_step_max_m = 2.0 * self.step_max_m
        else:
            self.member_step_max_m = self.step_max_m + 2.0 * params.deviation_max_m

    def reset(self, num_envs: int, rng: BatchedRNG) -> MobilityState:
        if num_envs != rng.num_envs:
            raise ValueError(f"num_envs = {num_envs} but the rng has {rng.num_envs} envs")
        return place_users(
            self.layout, self.area_m, self.city, rng, self.params.deviation_max_m, self.dtype
        )

    def step(self, state: MobilityState, rng: BatchedRNG) -> MobilityState:
        fast = self._step_native(state, rng)  # the same values from C passes, where they run
        if fast is not None:
            return fast
        xy, group, rp = state.user_xy_m, state.user_group, state.rp_xy_m
        num_users, num_groups = xy.shape[1], rp.shape[1]
        movers = num_groups + num_users
        resample = self.params.deviation == "resample"
        # One draw per slot: (RPs, users) x (step length, heading, retry direction), then the
        # users' resampled deviations (radius, angle) if any.
        u = rng.uniform("mobility.step", (movers + (num_users if resample else 0), 3), xy.dtype)
        steps = polar(self.step_max_m * u[:, :movers, 0], (2.0 * math.pi) * u[:, :movers, 1])
        rp_step, walk = steps[:, :num_groups], steps[:, num_groups:]  # (E, G, 2), (E, K, 2)

        left = torch.zeros(group.shape, dtype=torch.bool, device=xy.device)
        if num_groups:
            member = group >= 0
            # Members aim at their RP's unobstructed new position (all movers move in one call).
            rp_aim = reflect(rp, rp_step, self.area_m)
            if resample:
                w = u[:, movers:]
                r = self.params.deviation_max_m * torch.sqrt(w[..., 0])
                offset = polar(r, (2.0 * math.pi) * w[..., 1])
            else:
                offset = (xy - at_group(rp, group)) + walk
            group, offset, left = self.membership.detach(group, offset, rng)
            stay = group >= 0
            target_step = (at_group(rp_aim, group) + offset) - xy
            # Cap members' steps (binds only for a member lagging behind its target).
            cap = self.member_step_max_m
            len2 = (
                target_step[..., 0] * target_step[..., 0]
                + target_step[..., 1] * target_step[..., 1]
            )
            scale = torch.where(len2 > cap * cap, cap / torch.sqrt(len2.clamp(min=1e-30)), 1.0)
            walk = where_xy(stay, target_step * scale[..., None], walk)

        p = self.params
        new, _ = move(
            torch.cat((rp, xy), 1),
            torch.cat((rp_step, walk), 1),
            self.area_m,
            self.city,
            rng,
            "mobility.move",
            -math.inf,
            p.retries,
            p.shrink,
            retry_uniform=u[:, :movers, 2],
        )
        rp_new, new_xy = new[:, :num_groups], new[:, num_groups:]
        flags = torch.zeros_like(left)
        if not num_groups:
            extra = {"deviation_m": torch.zeros_like(xy), "joined": flags, "left": left}
            return MobilityState(new_xy, group.clone(), rp_new, extra)

        group, joined = self.membership.attach(new_xy, group, rp_new, ~member, rng)
        deviation = where_xy(group >= 0, new_xy - at_group(rp_new, group), torch.zeros_like(new_xy))
        extra = {"deviation_m": deviation, "joined": joined, "left": left}
        return MobilityState(user_xy_m=new_xy, user_group=group, rp_xy_m=rp_new, extra=extra)

    def _native_params(self, e: int, k: int, g: int, nu: int) -> native_rpgm.Params | None:
        """The C passes' scalars (as torch casts them), or None for a membership rule they do
        not implement (a plugin's)."""
        rule, radius, p_leave, p_join = self.membership, 0.0, 0.0, 0.0
        if type(rule) is DistanceProbabilistic:
            code = native_rpgm.DISTANCE
            radius, p_leave, p_join = rule.params.radius_m, rule.params.p_leave, rule.params.p_join
        elif type(rule) is FixedMembership:
            radius = rule.params.radius_m
            code = native_rpgm.FIXED if radius is not None else native_rpgm.FIXED_UNBOUNDED
            radius = radius or 0.0
        else:
            return None
        cap = self.member_step_max_m
        return native_rpgm.Params(
            e, k, g, nu, self.area_m[0], self.area_m[1], self.step_max_m, radius,
            radius * radius, p_leave, p_join, cap, cap * cap, code,
        )  # fmt: skip

    def _step_native(self, state: MobilityState, rng: BatchedRNG) -> MobilityState | None:
        """:meth:`step` with its elementwise passes in C (:mod:`aeronet.native.rpgm`): the
        same draws, the same torch calls for cos, sin, sqrt and the move, the same values.
        None where it does not apply (no groups, not float32 on the CPU, a plugin's rule)."""
        xy, group, rp = state.user_xy_m, state.user_group, state.rp_xy_m
        if rp.shape[1] == 0 or not native_rpgm.plain(xy, group, rp) or group.dtype != torch.int64:
            return None
        lib = native_rpgm.kernel()
        if lib is None:
            return None
        e, k, g = xy.shape[0], xy.shape[1], rp.shape[1]
        m, resample = g + k, self.params.deviation == "resample"
        par = self._native_params(e, k, g, m + (k if resample else 0))
        if par is None:
            return None
        ptr, f32 = native_rpgm.ptr, torch.float32
        u = rng.uniform("mobility.step", (par.nu, 3), xy.dtype)
        heading = (2.0 * math.pi) * u[:, :m, 1]
        cos, sin = torch.cos(heading), torch.sin(heading)
        off_rs = None
        if resample:  # the literal eq. (2): torch's polar, as step() draws it
            w = u[:, m:]
            r = self.params.deviation_max_m * torch.sqrt(w[..., 0])
            off_rs = polar(r, (2.0 * math.pi) * w[..., 1]).contiguous()
        distance = par.rule == native_rpgm.DISTANCE
        leave = rng.uniform("membership.leave", (k,), xy.dtype) if distance else None
        steps, pos = torch.empty(e, m, 2, dtype=f32), torch.empty(e, m, 2, dtype=f32)
        aim, off = torch.empty(e, g, 2, dtype=f32), torch.empty(e, k, 2, dtype=f32)
        grp = torch.empty(e, k, dtype=torch.int64)
        left, pull = torch.empty(e, k, dtype=torch.bool), torch.empty(e, k, dtype=torch.bool)
        d2c, target = torch.empty(e, k, dtype=f32), torch.empty(e, k, 2, dtype=f32)
        len2, len2c = torch.empty(e, k, dtype=f32), torch.empty(e, k, dtype=f32)
        pp = ctypes.byref(par)  # (every tensor passed by pointer is held by a name: no temporary)
        chunks = native_rpgm.parts(e)  # environments side by side on torch's threads
        lib.aeronet_rpgm_a1(
            chunks, pp, ptr(xy), ptr(group), ptr(rp), ptr(u), ptr(cos), ptr(sin), ptr(off_rs),
            ptr(leave), ptr(steps), ptr(aim), ptr(off), ptr(grp), ptr(left), ptr(pull), ptr(d2c),
        )  # fmt: skip
        sq = torch.sqrt(d2c)
        lib.aeronet_rpgm_a2(
            chunks, pp, ptr(xy), ptr(aim), ptr(grp), ptr(pull), ptr(sq), ptr(off),
            ptr(target), ptr(len2), ptr(len2c),
        )  # fmt: skip
        sq = torch.sqrt(len2c)
        lib.aeronet_rpgm_a3(
            chunks, pp, ptr(xy), ptr(rp), ptr(grp), ptr(target), ptr(len2), ptr(sq),
            ptr(steps), ptr(pos),
        )  # fmt: skip
        p = self.params
        moved, _ = move(
            pos, steps, self.area_m, self.city, rng, "mobility.move", -math.inf, p.retries,
            p.shrink, retry_uniform=u[:, :m, 2],
        )  # fmt: skip
        moved = moved.contiguous()
        join = rng.uniform("membership.join", (k,), xy.dtype) if distance else None
        new_xy, rp_new = torch.empty(e, k, 2, dtype=f32), torch.empty(e, g, 2, dtype=f32)
        joined, deviation = torch.empty(e, k, dtype=torch.bool), torch.empty(e, k, 2, dtype=f32)
        lib.aeronet_rpgm_b(
            chunks, pp, ptr(moved), ptr(group), ptr(join), ptr(grp), ptr(new_xy), ptr(rp_new),
            ptr(joined), ptr(deviation),
        )  # fmt: skip
        extra = {"deviation_m": deviation, "joined": joined, "left": left}
        return MobilityState(user_xy_m=new_xy, user_group=grp, rp_xy_m=rp_new, extra=extra)
