"""Contract check of membership (join/leave) plugins (``aeronet.mobility.membership``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from pydantic import BaseModel

from aeronet.interfaces import BuildContext
from aeronet.testing.common import Checker, CheckReport, check_params, resolve
from aeronet.testing.fixtures import (
    BIG_SEEDS,
    PERMUTED_ROWS,
    SEEDS,
    free_points,
    seeded_rng,
    standard_context,
)
from aeronet.testing.simulate import check_in_simulator

_GROUPS = 2


def _inputs(ctx: BuildContext, seed: int) -> dict[str, torch.Tensor]:
    """Batch-of-5 inputs: groups (members and individuals), offsets up to 40 m, positions."""
    gen = torch.Generator().manual_seed(seed)
    e, k = len(BIG_SEEDS), ctx.world.layout.num_users
    dev, dt = ctx.world.device, ctx.world.dtype
    group = torch.randint(-1, _GROUPS, (e, k), generator=gen)
    offset = (torch.rand((e, k, 2), generator=gen) - 0.5) * 80.0
    eligible = torch.rand((e, k), generator=gen) < 0.7
    return {
        "group": group.to(dev),
        "offset_m": offset.to(dev, dt),
        "eligible": eligible.to(dev),
        "user_xy_m": free_points(ctx, e, k, seed=seed + 1),
        "rp_xy_m": free_points(ctx, e, _GROUPS, seed=seed + 2),
    }


def _detach(
    chk: Checker, model: Any, x: dict[str, torch.Tensor], rng: Any, when: str
) -> dict[str, torch.Tensor]:
    e, k = x["group"].shape
    dev = x["group"].device
    before = {n: v.clone() for n, v in x.items()}
    out = model.detach(x["group"], x["offset_m"], rng)
    for n, v in before.items():
        chk.close(x[n], v, "no-mutation", f"{when}: detach() mutated its input {n}")
    chk.expect(
        isinstance(out, tuple) and len(out) == 3,
        "detach-output",
        f"{when}: detach() must return (group, offset_m, left)",
    )
    group, offset, left = out
    chk.tensor(
        group, "detach-output", f"{when}: detach group", (e, k), dtype=torch.int64, device=dev
    )
    chk.tensor(
        offset,
        "detach-output",
        f"{when}: detach offset_m",
        (e, k, 2),
        dtype=x["offset_m"].dtype,
        device=dev,
    )
    chk.tensor(left, "detach-output", f"{when}: detach left", (e, k), dtype=torch.bool, device=dev)
    chk.finite(offset, "detach-output", f"{when}: detach offset_m")
    member = x["group"] >= 0
    chk.expect(
        not bool((left & ~member).any()), "detach-rules", f"{when}: an individual 'left' a group"
    )
    want = torch.where(left, torch.full_like(x["group"], -1), x["group"])
    chk.close(
        group, want, "detach-rules", f"{when}: group after detach (leavers -> -1, others unchanged)"
    )
    chk.close(
        offset[~member],
        x["offset_m"][~member],
        "detach-rules",
        f"{when}: offsets of individuals changed",
    )
    return {"group": group, "offset_m": offset, "left": left}


def _attach(
    chk: Checker, model: Any, x: dict[str, torch.Tensor], rng: Any, when: str
) -> dict[str, torch.Tensor]:
    e, k = x["group"].shape
    dev = x["group"].device
    before = {n: v.clone() for n, v in x.items()}
    out = model.attach(x["user_xy_m"], x["group"], x["rp_xy_m"], x["eligible"], rng)
    for n, v in before.items():
        chk.close(x[n], v, "no-mutation", f"{when}: attach() mutated its input {n}")
    chk.expect(
        isinstance(out, tuple) and len(out) == 2,
        "attach-output",
        f"{when}: attach() must return (group, joined)",
    )
    group, joined = out
    chk.tensor(
        group, "attach-output", f"{when}: attach group", (e, k), dtype=torch.int64, device=dev
    )
    chk.tensor(
        joined, "attach-output", f"{when}: attach joined", (e, k), dtype=torch.bool, device=dev
    )
    allowed = x["eligible"] & (x["group"] < 0)
    chk.expect(
        not bool((joined & ~allowed).any()),
        "attach-rules",
        f"{when}: a member or an ineligible user joined",
    )
    chk.close(
        group[~joined],
        x["group"][~joined],
        "attach-rules",
        f"{when}: group of a user that did not join changed",
    )
    g = group[joined]
    chk.expect(
        bool(((g >= 0) & (g < _GROUPS)).all()),
        "attach-rules",
        f"{when}: joiners must get a group in [0, {_GROUPS}), got {g.tolist()[:5]}",
    )
    return {"group": group, "joined": joined}


def check_membership(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
) -> CheckReport:
    """Check a join/leave plugin against :class:`aeronet.mobility.membership.MembershipRule`.

    Checks: Params rules; ``detach(group, offset_m, rng)`` returns ``(E,K)`` int64 groups,
    ``(E,K,2)`` finite offsets and ``(E,K)`` bool ``left``, only members leave, leavers become
    -1 and nothing else changes group, individuals' offsets are untouched;
    ``attach(user_xy_m, group, rp_xy_m, eligible, rng)`` returns ``(E,K)`` groups and ``joined``,
    only eligible individuals join, joiners get a group in ``[0, G)``, nobody else changes;
    inputs not mutated; reproducible; batch independence (envs permuted among strangers).
    """
    cls, label = resolve("membership", cls_or_name)
    chk = Checker("membership", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    model = cls(p, ctx)
    for method in ("detach", "attach"):
        chk.expect(callable(getattr(model, method, None)), "protocol", f"has no method {method}()")
    chk.ok("protocol")
    big = _inputs(ctx, seed=21)
    rows = list(PERMUTED_ROWS)
    small = {n: v[rows] for n, v in big.items()}
    dev = ctx.world.device
    for t in range(3):
        rng3, rng3b, rng5 = (
            seeded_rng(SEEDS, dev),
            seeded_rng(SEEDS, dev),
            seeded_rng(BIG_SEEDS, dev),
        )
        for rng in (rng3, rng3b, rng5):
            rng.counter.add_(t + 1)
        for fn in (_detach, _attach):
            a = fn(chk, model, small, rng3, f"slot {t + 1}")
            b = fn(chk, model, small, rng3b, f"slot {t + 1} (second rng)")
            c = fn(chk, model, big, rng5, f"slot {t + 1} (batch of 5)")
            for name in a:
                chk.close(
                    b[name], a[name], "reproducible", f"slot {t + 1}: {fn.__name__[1:]} {name}"
                )
                tol = 1e-5 if a[name].dtype.is_floating_point else 0.0
                chk.close(
                    c[name][rows],
                    a[name],
                    "batch-independence",
                    f"slot {t + 1}: {fn.__name__[1:]} {name} of envs {rows}",
                    rtol=tol,
                )
    for name in (
        "detach-output",
        "detach-rules",
        "attach-output",
        "attach-rules",
        "reproducible",
        "batch-independence",
        "no-mutation",
    ):
        chk.ok(name)
    check_in_simulator(chk, "membership", cls, p, ctx)
    return chk.report
