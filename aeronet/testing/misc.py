"""Contract checks of city, association and reward plugins."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import shapely
import torch
from pydantic import BaseModel

from aeronet.city.geometry import CityGeometry
from aeronet.core.simulator import served_mask
from aeronet.interfaces import BuildContext, Building, SlotOutcome
from aeronet.testing.common import Checker, CheckReport, check_params, resolve
from aeronet.testing.fixtures import (
    PERMUTED_ROWS,
    free_points,
    standard_budget,
    standard_context,
)
from aeronet.testing.simulate import check_in_simulator

_BIG = 5  # size of the bigger batch of the batch-independence checks


# ----------------------------------------------------------------------------------------
# City
# ----------------------------------------------------------------------------------------
def check_city(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
) -> CheckReport:
    """Check a city plugin against :class:`~aeronet.interfaces.CityModel`.

    Checks: Params rules; ``buildings(area_m)`` returns a list of :class:`Building` with valid,
    non-empty shapely polygons inside the area and finite positive heights; two calls (and two
    instances) give the same buildings (seeded); the city tensors build from them and contain
    each footprint's representative point.
    """
    cls, label = resolve("city", cls_or_name)
    chk = Checker("city", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context(with_city=False)
    model = cls(p, ctx)
    chk.expect(callable(getattr(model, "buildings", None)), "protocol", "has no method buildings()")
    chk.ok("protocol")
    area = tuple(ctx.world.area_m)
    found = model.buildings(area)
    chk.expect(
        isinstance(found, list),
        "output",
        f"buildings() returned {type(found).__name__}, not a list",
    )
    x_max, y_max = area
    tol = 1e-6 * max(x_max, y_max)
    for i, b in enumerate(found):
        chk.expect(
            isinstance(b, Building),
            "output",
            f"buildings()[{i}] is {type(b).__name__}, not Building",
        )
        fp = b.footprint
        chk.expect(
            isinstance(fp, shapely.Polygon) and fp.is_valid and not fp.is_empty and fp.area > 0,
            "footprint",
            f"buildings()[{i}] footprint is not a valid non-empty polygon: {getattr(fp, 'wkt', fp)!s:.80}",
        )
        x0, y0, x1, y1 = fp.bounds
        chk.expect(
            x0 >= -tol and y0 >= -tol and x1 <= x_max + tol and y1 <= y_max + tol,
            "in-area",
            f"buildings()[{i}] bounds {[x0, y0, x1, y1]} are not inside [0, {x_max:g}] x [0, {y_max:g}]",
        )
        h = float(b.height_m)
        chk.expect(
            h > 0 and h == h and h != float("inf"), "height", f"buildings()[{i}] height_m = {h!r}"
        )
    for name in ("output", "footprint", "in-area", "height"):
        chk.ok(name)

    def signature(bs: list[Building]) -> list[tuple[str, float]]:
        return [(b.footprint.normalize().wkt, float(b.height_m)) for b in bs]

    chk.expect(
        signature(model.buildings(area)) == signature(found),
        "reproducible",
        "a second buildings() call differs",
    )
    chk.expect(
        signature(cls(p, ctx).buildings(area)) == signature(found),
        "reproducible",
        "a second instance with the same params builds a different city",
    )
    chk.ok("reproducible")
    geom = CityGeometry.from_buildings(found, device=ctx.world.device, dtype=ctx.world.dtype)
    if found:
        reps = torch.tensor(
            [list(b.footprint.representative_point().coords[0]) for b in found],
            dtype=ctx.world.dtype,
            device=ctx.world.device,
        )
        inside = geom.contains(reps[None])[0]
        chk.expect(
            bool(inside.all()),
            "geometry",
            f"CityGeometry does not contain the representative points of buildings {(~inside).nonzero().flatten().tolist()}",
        )
    chk.ok("geometry")
    check_in_simulator(chk, "city", cls, p, ctx)
    return chk.report


# ----------------------------------------------------------------------------------------
# Association
# ----------------------------------------------------------------------------------------
def _association_inputs(
    ctx: BuildContext, num_envs: int, num_users: int, seed: int
) -> tuple[torch.Tensor, ...]:
    gen = torch.Generator().manual_seed(seed)
    u = ctx.world.num_uavs
    gain = 10.0 ** (
        -14.0 + 6.0 * torch.rand((num_envs, u, num_users), generator=gen, dtype=torch.float64)
    )
    uav_xy = free_points(ctx, num_envs, u, seed=seed + 1)
    user_xy = free_points(ctx, num_envs, num_users, seed=seed + 2)
    return gain.to(ctx.world.device, ctx.world.dtype), uav_xy, user_xy


def check_association(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
    *,
    num_users: int = 12,
) -> CheckReport:
    """Check an association plugin against :class:`~aeronet.interfaces.AssociationModel`.

    Checks: Params rules; ``(E,K)`` int64 on the inputs' device with values in ``[0, U)`` (also
    for float64 inputs and for a single UAV); inputs not mutated; reproducible; batch
    independence (envs permuted among strangers).
    """
    cls, label = resolve("association", cls_or_name)
    chk = Checker("association", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    model = cls(p, ctx)
    chk.expect(callable(getattr(model, "associate", None)), "protocol", "has no method associate()")
    chk.ok("protocol")
    u, dev = ctx.world.num_uavs, ctx.world.device
    big = _association_inputs(ctx, _BIG, num_users, seed=3)
    rows = list(PERMUTED_ROWS)
    small = tuple(x[rows] for x in big)
    for dtype in (ctx.world.dtype, torch.float64):
        inputs = tuple(x.to(dtype) for x in small)
        copies = tuple(x.clone() for x in inputs)
        out = model.associate(*inputs)
        chk.tensor(
            out,
            "output",
            f"associate() for {dtype} inputs",
            (len(rows), num_users),
            dtype=torch.int64,
            device=dev,
        )
        bad = (out < 0) | (out >= u)
        chk.expect(
            not bool(bad.any()),
            "range",
            f"serving UAV indices outside [0, {u}): {out[bad][:5].tolist()}",
        )
        for got, want, name in zip(inputs, copies, ("gain", "uav_xy_m", "user_xy_m")):
            chk.close(got, want, "no-mutation", f"associate() mutated {name}")
        chk.close(model.associate(*inputs), out, "reproducible", f"{dtype}: a second call")
    one = model.associate(small[0][:, :1], small[1][:, :1], small[2])
    chk.tensor(
        one,
        "output",
        "associate() with one UAV",
        (len(rows), num_users),
        dtype=torch.int64,
        device=dev,
    )
    chk.expect(
        bool((one == 0).all()),
        "range",
        f"with one UAV every user must be served by UAV 0, got {one.unique().tolist()}",
    )
    chk.close(
        model.associate(*big)[rows],
        model.associate(*small),
        "batch-independence",
        f"envs {rows} vs [0, 1, 2]",
    )
    for name in ("output", "range", "no-mutation", "reproducible", "batch-independence"):
        chk.ok(name)
    check_in_simulator(chk, "association", cls, p, ctx)
    return chk.report


# ----------------------------------------------------------------------------------------
# Reward
# ----------------------------------------------------------------------------------------
def standard_outcome(ctx: BuildContext, num_envs: int, num_users: int, seed: int) -> SlotOutcome:
    """A random but consistent :class:`SlotOutcome`: each user served by one UAV, rates up to
    3 R_min, some slack, some infeasible cells, displacements up to 20 m."""
    gen = torch.Generator().manual_seed(seed)
    u, dt, dev = ctx.world.num_uavs, ctx.world.dtype, ctx.world.device
    budget = standard_budget(ctx)
    serving = torch.randint(0, u, (num_envs, num_users), generator=gen)
    served = served_mask(serving, u)
    rate = torch.rand((num_envs, u, num_users), generator=gen) * 3 * budget.rate_min_bps * served
    slack = torch.rand((num_envs, u, num_users), generator=gen) * budget.slack_max_bps * served
    feasible = torch.rand((num_envs, u), generator=gen) < 0.8
    disp = (torch.rand((num_envs, u, 2), generator=gen) - 0.5) * 40.0
    area = torch.tensor(ctx.world.area_m, dtype=torch.float64)
    xy = torch.rand((num_envs, u, 2), generator=gen, dtype=torch.float64) * area
    return SlotOutcome(
        rate_bps=rate.to(dev, dt),
        slack_bps=slack.to(dev, dt),
        served=served.to(dev),
        feasible=feasible.to(dev),
        displacement_m=disp.to(dev, dt),
        budget=budget,
        uav_xy_m=xy.to(dev, dt),
    )


def _rows(o: SlotOutcome, rows: list[int]) -> SlotOutcome:
    return SlotOutcome(
        o.rate_bps[rows],
        o.slack_bps[rows],
        o.served[rows],
        o.feasible[rows],
        o.displacement_m[rows],
        o.budget,
        None if o.uav_xy_m is None else o.uav_xy_m[rows],
    )


def check_reward(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
    *,
    num_users: int = 12,
) -> CheckReport:
    """Check a reward plugin against :class:`~aeronet.interfaces.RewardModel`.

    Checks: Params rules; ``(E,U)`` finite floating rewards on the inputs' device, also for all
    rates zero and for rates far above the fronthaul; ``terminates(outcome)`` exists and is
    ``(E,)`` bool; inputs not mutated; reproducible; batch independence; a Simulator steps
    with it (:func:`aeronet.testing.simulate.check_in_simulator`).
    """
    cls, label = resolve("reward", cls_or_name)
    chk = Checker("reward", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    model = cls(p, ctx)
    chk.expect(callable(model), "protocol", "instances are not callable (reward(outcome))")
    chk.expect(
        callable(getattr(model, "terminates", None)),
        "protocol",
        "has no method terminates(outcome): the simulator calls it every slot (return "
        "torch.zeros(E, dtype=torch.bool) for episodes that always run to the horizon)",
    )
    chk.ok("protocol")
    u, dev = ctx.world.num_uavs, ctx.world.device
    big = standard_outcome(ctx, _BIG, num_users, seed=8)
    rows = list(PERMUTED_ROWS)
    small = _rows(big, rows)
    zero = _rows(big, rows)
    zero.rate_bps = torch.zeros_like(zero.rate_bps)
    huge = _rows(big, rows)
    huge.rate_bps = huge.rate_bps * 1e4
    for when, o in (
        ("random outcome", small),
        ("all rates zero", zero),
        ("rates far above C_f", huge),
    ):
        copies = (o.rate_bps.clone(), o.slack_bps.clone(), o.displacement_m.clone())
        r = model(o)
        chk.tensor(r, "output", f"{when}: reward", (len(rows), u), floating=True, device=dev)
        chk.finite(r, "finite", f"{when}: reward")
        for got, want, name in zip(
            (o.rate_bps, o.slack_bps, o.displacement_m), copies, ("rate", "slack", "disp")
        ):
            chk.close(got, want, "no-mutation", f"{when}: the reward mutated outcome.{name}")
        t = model.terminates(o)
        chk.tensor(
            t, "terminates", f"{when}: terminates()", (len(rows),), dtype=torch.bool, device=dev
        )
    chk.close(model(small), model(small), "reproducible", "a second call")
    chk.close(
        model(big)[rows],
        model(small),
        "batch-independence",
        f"rewards of envs {rows} vs [0, 1, 2]",
        rtol=1e-5,
    )
    for name in (
        "output",
        "finite",
        "terminates",
        "no-mutation",
        "reproducible",
        "batch-independence",
    ):
        chk.ok(name)
    check_in_simulator(chk, "reward", cls, p, ctx)
    return chk.report
