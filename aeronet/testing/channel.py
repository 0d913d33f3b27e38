"""Contract checks of LoS plugins (``LoSModel``) and channel plugins (``ChannelModel``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from pydantic import BaseModel

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, ChannelSample
from aeronet.testing.common import Checker, CheckReport, check_params, resolve
from aeronet.testing.fixtures import (
    BIG_SEEDS,
    PERMUTED_ROWS,
    SEEDS,
    free_points,
    seeded_rng,
    standard_context,
    with_height,
)
from aeronet.testing.simulate import check_in_simulator

#: Relative tolerance of float outputs between batch layouts.
_BATCH_RTOL = 1e-5


def _links(
    ctx: BuildContext, num_envs: int, num_users: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """UAVs ``(E,U,3)`` at the world's altitude and users ``(E,K,3)`` at the users' height.

    UAV 0 of every env hovers right above user 0 (a zero horizontal distance is a legal input).
    """
    u = ctx.world.num_uavs
    uav_xy = free_points(ctx, num_envs, u, seed=seed)
    user_xy = free_points(ctx, num_envs, num_users, seed=seed + 1)
    user_xy[:, 0] = uav_xy[:, 0]
    return with_height(uav_xy, ctx.world.altitude_m), with_height(user_xy, ctx.world.user_height_m)


def _los_mask(shape: tuple[int, ...], device: torch.device, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(shape, generator=gen) < 0.5).to(device)


def _batch_checks(
    chk: Checker,
    call: Callable[[torch.Tensor, torch.Tensor, torch.Tensor, BatchedRNG], dict[str, torch.Tensor]],
    ctx: BuildContext,
    num_users: int,
) -> None:
    """Reproducibility (same key + counter -> bitwise same) and batch independence.

    Inputs of the big batch are the small batch's rows placed at ``PERMUTED_ROWS`` among two
    strangers, with the same seeds, over three slots. ``call(uav, user, los, rng)`` gets a
    random LoS mask ``(E,U,K)`` (row-consistent between the batches) for channel models.
    """
    dev = ctx.world.device
    uav5, user5 = _links(ctx, len(BIG_SEEDS), num_users, seed=5)
    los5 = _los_mask((len(BIG_SEEDS), ctx.world.num_uavs, num_users), dev, seed=4)
    rows = list(PERMUTED_ROWS)
    uav3, user3, los3 = uav5[rows], user5[rows], los5[rows]
    rng3, rng3b, rng5 = seeded_rng(SEEDS, dev), seeded_rng(SEEDS, dev), seeded_rng(BIG_SEEDS, dev)
    for t in range(3):
        for rng in (rng3, rng3b, rng5):
            rng.advance()
        a, a_again = call(uav3, user3, los3, rng3), call(uav3, user3, los3, rng3)
        b, big = call(uav3, user3, los3, rng3b), call(uav5, user5, los5, rng5)
        for name in a:
            chk.close(
                a_again[name],
                a[name],
                "reproducible",
                f"slot {t + 1}: {name} of a second call, same rng state",
            )
            chk.close(
                b[name],
                a[name],
                "reproducible",
                f"slot {t + 1}: {name} of a second rng with the same seeds",
            )
            tol = _BATCH_RTOL if a[name].dtype.is_floating_point else 0.0
            chk.close(
                big[name][rows],
                a[name],
                "batch-independence",
                f"slot {t + 1}: {name} of envs {rows} vs [0, 1, 2]",
                rtol=tol,
            )
    chk.ok("reproducible")
    chk.ok("batch-independence")


# ----------------------------------------------------------------------------------------
# LoS
# ----------------------------------------------------------------------------------------
def check_los(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
    *,
    num_users: int = 16,
) -> CheckReport:
    """Check a LoS plugin against :class:`~aeronet.interfaces.LoSModel`.

    Checks: Params rules; output ``(E,U,K)`` torch.bool on the inputs' device (also for float64
    inputs); seeded reproducibility; batch independence; the inputs are not mutated.

    Raises:
        AssertionError: naming the plugin, the failed check and the offending values.
    """
    cls, label = resolve("los", cls_or_name)
    chk = Checker("los", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    model = cls(p, ctx)
    chk.expect(callable(getattr(model, "los", None)), "protocol", "has no method los()")
    chk.ok("protocol")
    u, k = ctx.world.num_uavs, num_users
    for dtype in (ctx.world.dtype, torch.float64):
        uav, user = _links(ctx, 3, k, seed=1)
        uav, user = uav.to(dtype), user.to(dtype)
        uav0, user0 = uav.clone(), user.clone()
        rng = seeded_rng(SEEDS, ctx.world.device)
        rng.advance()
        out = model.los(uav, user, rng)
        chk.tensor(
            out,
            "output",
            f"los() for {dtype} inputs",
            (3, u, k),
            dtype=torch.bool,
            device=ctx.world.device,
        )
        chk.close(uav, uav0, "no-mutation", "los() mutated uav_xyz_m")
        chk.close(user, user0, "no-mutation", "los() mutated user_xyz_m")
    chk.ok("output")
    chk.ok("no-mutation")

    def call(
        uav: torch.Tensor, user: torch.Tensor, los: torch.Tensor, rng: BatchedRNG
    ) -> dict[str, torch.Tensor]:
        return {"los": model.los(uav, user, rng)}

    _batch_checks(chk, call, ctx, k)
    check_in_simulator(chk, "los", cls, p, ctx)
    return chk.report


# ----------------------------------------------------------------------------------------
# Channel
# ----------------------------------------------------------------------------------------
def check_channel(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
    *,
    num_users: int = 16,
    moment_users: int = 1024,
    moment_slots: int = 8,
    moment_tol: float = 0.05,
) -> CheckReport:
    """Check a channel plugin against :class:`~aeronet.interfaces.ChannelModel`.

    Checks: Params rules; a :class:`ChannelSample` of ``(E,U,K)`` floating tensors on the
    inputs' device, with the inputs' dtype (also float64); ``0 < pathloss_gain <= 1`` and finite
    (a passive channel at >= 1 m); ``fading_power >= 0`` and finite; ``E|g|^2 = 1`` within
    ``moment_tol`` separately over LoS and NLoS links (``E * U * moment_users * moment_slots / 2``
    samples each); reproducibility; batch independence.

    Raises:
        AssertionError: naming the plugin, the failed check and the offending values.
    """
    cls, label = resolve("channel", cls_or_name)
    chk = Checker("channel", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    model = cls(p, ctx)
    chk.expect(callable(getattr(model, "sample", None)), "protocol", "has no method sample()")
    chk.ok("protocol")
    u, k, dev = ctx.world.num_uavs, num_users, ctx.world.device

    def sample(
        uav: torch.Tensor, user: torch.Tensor, los: torch.Tensor, rng: BatchedRNG, when: str
    ) -> ChannelSample:
        out = model.sample(uav, user, los, rng)
        chk.expect(
            isinstance(out, ChannelSample),
            "output",
            f"{when}: sample() returned {type(out).__name__}, not ChannelSample",
        )
        shape = tuple(los.shape)
        for name in ("pathloss_gain", "fading_power"):
            chk.tensor(
                getattr(out, name), "output", f"{when}: {name}", shape, dtype=uav.dtype, device=dev
            )
            chk.finite(getattr(out, name), "finite", f"{when}: {name}")
        g = out.pathloss_gain
        if bool(((g <= 0) | (g > 1)).any()):
            bad = ((g <= 0) | (g > 1)).nonzero()[0].tolist()
            chk.fail(
                "gain-range",
                f"{when}: pathloss_gain must lie in (0, 1], got {g[tuple(bad)].item()!r} at {bad}",
            )
        if bool((out.fading_power < 0).any()):
            chk.fail(
                "fading-range",
                f"{when}: fading_power has negative entries, min {out.fading_power.min().item()!r}",
            )
        return out

    for dtype in (ctx.world.dtype, torch.float64):
        uav, user = _links(ctx, 3, k, seed=1)
        uav, user = uav.to(dtype), user.to(dtype)
        los = _los_mask((3, u, k), dev, seed=2)
        copies = (uav.clone(), user.clone(), los.clone())
        rng = seeded_rng(SEEDS, dev)
        rng.advance()
        sample(uav, user, los, rng, f"{dtype} inputs")
        for got, want, name in zip((uav, user, los), copies, ("uav_xyz_m", "user_xyz_m", "los")):
            chk.close(got, want, "no-mutation", f"sample() mutated {name}")
        # The optional fading-free path (a look-ahead at mean CSI) must be sample()'s gain.
        if callable(getattr(model, "large_scale_gain", None)):
            want_g = model.sample(uav, user, los, rng).pathloss_gain
            got_g = model.large_scale_gain(uav, user, los, rng)
            chk.tensor(
                got_g, "large-scale", f"{dtype}: large_scale_gain", tuple(los.shape), dtype=dtype
            )
            chk.close(got_g, want_g, "large-scale", "large_scale_gain() != sample().pathloss_gain")
    for name in ("output", "finite", "gain-range", "fading-range", "no-mutation", "large-scale"):
        chk.ok(name)

    def call(
        uav: torch.Tensor, user: torch.Tensor, los: torch.Tensor, rng: BatchedRNG
    ) -> dict[str, torch.Tensor]:
        out = model.sample(uav, user, los, rng)
        return {"pathloss_gain": out.pathloss_gain, "fading_power": out.fading_power}

    _batch_checks(chk, call, ctx, k)

    # E|g|^2 = 1 over many links and slots, LoS and NLoS separately.
    uav, user = _links(ctx, 3, moment_users, seed=6)
    los = _los_mask((3, u, moment_users), dev, seed=7)
    rng = seeded_rng(SEEDS, dev)
    sums = {True: 0.0, False: 0.0}
    counts = {True: 0, False: 0}
    for _ in range(moment_slots):
        rng.advance()
        fading = sample(uav, user, los, rng, "moments").fading_power.double()
        for state in (True, False):
            sel = los if state else ~los
            sums[state] += float(fading[sel].sum())
            counts[state] += int(sel.sum())
    for state in (True, False):
        mean = sums[state] / max(counts[state], 1)
        chk.expect(
            abs(mean - 1.0) <= moment_tol,
            "fading-mean",
            f"E|g|^2 over {counts[state]} {'LoS' if state else 'NLoS'} samples is {mean:.4f}, expected 1 +- {moment_tol}",
        )
    chk.ok("fading-mean")
    check_in_simulator(chk, "channel", cls, p, ctx)
    return chk.report
