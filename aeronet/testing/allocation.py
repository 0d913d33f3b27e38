"""Contract check of allocator plugins (``aeronet.interfaces.Allocator``, problem P2)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from pydantic import BaseModel

from aeronet.interfaces import Allocation, Budget, BuildContext
from aeronet.testing.common import Checker, CheckReport, check_params, resolve
from aeronet.testing.fixtures import standard_budget, standard_context
from aeronet.testing.simulate import check_in_simulator

_FIELDS = ("bandwidth_hz", "power_w", "slack_bps", "rate_bps")
#: Relative slack on the budget sums (float32 rounding of an exactly-full budget).
_BUDGET_RTOL = 1e-5
#: Relative slack on the fronthaul cap, as SPEC.md section 4 allows a tolerance there.
_FRONTHAUL_RTOL = 1e-4
#: Rows may differ this much (relative) between batch layouts: iterative allocators may stop on
#: batch-wide criteria, which moves converged rows by round-off.
_BATCH_RTOL = 1e-4


def standard_gains(
    device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """Test inputs of P2: ``gain_hz_per_w (8, 8)`` [Hz/W] and ``active (8, 8)`` bool.

    Rows: 0 all active; 1 half active; 2 nobody active; 3 one user; 4 one hopeless user
    (``a = 1e5`` Hz/W, so the row is infeasible for any sane allocator); 5 strong users whose
    uncapped sum rate exceeds the 500 Mbit/s fronthaul; 6-7 random masks. Gains of typical
    users are ``beta |g|^2 / N0`` between ``1e8`` and ``1e12`` Hz/W (the paper's channel).
    """
    gen = torch.Generator().manual_seed(1234)
    n, k = 8, 8
    gain = 10.0 ** (8.0 + 4.0 * torch.rand((n, k), generator=gen, dtype=torch.float64))
    gain[4, 0] = 1e5
    gain[5] = 1e16
    active = torch.ones((n, k), dtype=torch.bool)
    active[1, ::2] = False
    active[2] = False
    active[3] = False
    active[3, 5] = True
    active[6:] = torch.rand((2, k), generator=gen) < 0.6
    return gain.to(device, dtype), active.to(device)


def _stranger_gains(
    device: torch.device | str, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(99)
    gain = 10.0 ** (8.0 + 4.0 * torch.rand((3, 8), generator=gen, dtype=torch.float64))
    active = torch.rand((3, 8), generator=gen) < 0.7
    return gain.to(device, dtype), active.to(device)


def _check_allocation(
    chk: Checker, out: Any, gain: torch.Tensor, active: torch.Tensor, budget: Budget, when: str
) -> None:
    n, k = gain.shape
    chk.expect(
        isinstance(out, Allocation),
        "output",
        f"{when}: allocate() returned {type(out).__name__}, not Allocation",
    )
    for name in _FIELDS:
        chk.tensor(
            getattr(out, name),
            "output",
            f"{when}: {name}",
            (n, k),
            floating=True,
            device=gain.device,
        )
        if gain.dtype == torch.float64:
            chk.expect(
                getattr(out, name).dtype == torch.float64,
                "output",
                f"{when}: {name} lost float64 precision",
            )
        chk.finite(getattr(out, name), "finite", f"{when}: {name}")
    chk.tensor(
        out.feasible, "output", f"{when}: feasible", (n,), dtype=torch.bool, device=gain.device
    )
    b, p, s, r = (getattr(out, f).double() for f in _FIELDS)
    a = gain.double()

    def row_fail(check: str, mask: torch.Tensor, text: str, values: torch.Tensor) -> None:
        if bool(mask.any()):
            idx = mask.nonzero()[0].tolist()
            chk.fail(check, f"{when}: {text} at {idx}: {values[tuple(idx)].item()!r}")

    scale = {"bandwidth_hz": budget.bandwidth_hz, "power_w": budget.power_w}
    scale["slack_bps"] = scale["rate_bps"] = max(budget.rate_min_bps, 1.0)
    for name, v in zip(_FIELDS, (b, p, s, r)):
        row_fail("non-negative", v < -1e-9 * scale[name], f"{name} < 0", v)
        row_fail("inactive-zero", ~active & (v != 0), f"{name} of an inactive user is not 0", v)
    row_fail(
        "bandwidth-budget",
        b.sum(-1) > budget.bandwidth_hz * (1 + _BUDGET_RTOL),
        "sum_k b_k > B_max",
        b.sum(-1),
    )
    row_fail(
        "power-budget",
        p.sum(-1) > budget.power_w * (1 + _BUDGET_RTOL),
        "sum_k p_k > P_max",
        p.sum(-1),
    )
    row_fail(
        "fronthaul",
        r.sum(-1) > budget.fronthaul_bps * (1 + _FRONTHAUL_RTOL),
        f"sum_k R_k > C_f = {budget.fronthaul_bps:g}",
        r.sum(-1),
    )
    row_fail(
        "slack-range",
        s > budget.slack_max_bps * (1 + _BUDGET_RTOL),
        f"s_k > R_min/10 = {budget.slack_max_bps:g}",
        s,
    )
    # Delivered rates cannot beat Shannon with the allocated band and power, eq. (6).
    achievable = torch.where(
        b > 0, b * torch.log2(1 + p * a / b.clamp(min=1e-300)), torch.zeros_like(b)
    )
    row_fail(
        "rate-bound",
        r > achievable * (1 + 1e-3) + 1e-6 * scale["rate_bps"],
        "R_k exceeds b_k log2(1 + p_k a_k / b_k)",
        r - achievable,
    )
    short = (
        active & out.feasible[:, None] & (r < budget.rate_min_bps - s - 1e-4 * scale["rate_bps"])
    )
    row_fail(
        "qos-when-feasible",
        short,
        "a feasible row has R_k < R_min - s_k (shortfall shown)",
        budget.rate_min_bps - s - r,
    )
    empty = ~active.any(-1)
    row_fail(
        "empty-row-feasible",
        empty & ~out.feasible,
        "a row without active users must be feasible",
        empty.double(),
    )
    for name in (
        "output",
        "finite",
        "non-negative",
        "inactive-zero",
        "bandwidth-budget",
        "power-budget",
        "fronthaul",
        "slack-range",
        "rate-bound",
        "qos-when-feasible",
        "empty-row-feasible",
    ):
        chk.ok(name)


def check_allocator(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
    *,
    budget: Budget | None = None,
) -> CheckReport:
    """Check an allocator plugin against :class:`~aeronet.interfaces.Allocator`.

    Checks (SPEC.md section 4), for float32 and float64 inputs: Params rules; an
    :class:`Allocation` of ``(N,K)`` floating tensors and ``feasible (N,)`` bool on the inputs'
    device; finite; ``b, p, s, R >= 0``; ``sum b <= B_max``, ``sum p <= P_max``,
    ``sum R <= C_f`` (tolerance); ``0 <= s <= R_min/10``; ``R_k`` within Shannon's bound of its
    ``(b_k, p_k)``; ``R_k >= R_min - s_k`` in feasible rows; zeros for inactive users; rows with
    no active user feasible; inputs not mutated; reproducible (bitwise); batch independence
    (row i's allocation unchanged when rows are permuted and strangers added).

    Raises:
        AssertionError: naming the plugin, the failed check and the offending values.
    """
    cls, label = resolve("allocator", cls_or_name)
    chk = Checker("allocator", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    budget = budget or standard_budget(ctx)
    model = cls(p, ctx)
    chk.expect(callable(getattr(model, "allocate", None)), "protocol", "has no method allocate()")
    chk.ok("protocol")
    dev = ctx.world.device
    for dtype in (ctx.world.dtype, torch.float64):
        gain, active = standard_gains(dev, dtype)
        g0, a0 = gain.clone(), active.clone()
        out = model.allocate(gain, active, budget)
        _check_allocation(chk, out, gain, active, budget, f"{dtype} inputs")
        chk.close(gain, g0, "no-mutation", "allocate() mutated gain_hz_per_w")
        chk.close(active, a0, "no-mutation", "allocate() mutated active")
        chk.ok("no-mutation")
        again = model.allocate(gain.clone(), active.clone(), budget)
        for name in (*_FIELDS, "feasible"):
            chk.close(
                getattr(again, name),
                getattr(out, name),
                "reproducible",
                f"{dtype}: {name} of a second call",
            )
        chk.ok("reproducible")

        # Batch independence: the 8 rows permuted among 3 strangers.
        sg, sa = _stranger_gains(dev, dtype)
        big_g, big_a = torch.cat([gain, sg]), torch.cat([active, sa])
        perm = torch.randperm(big_g.shape[0], generator=torch.Generator().manual_seed(5)).to(dev)
        big = model.allocate(big_g[perm], big_a[perm], budget)
        _check_allocation(chk, big, big_g[perm], big_a[perm], budget, f"{dtype} permuted batch")
        where = torch.argsort(perm)[: gain.shape[0]]  # position of original row i in the big batch
        scales = {
            "bandwidth_hz": budget.bandwidth_hz,
            "power_w": budget.power_w,
            "slack_bps": budget.rate_min_bps,
            "rate_bps": budget.rate_min_bps,
        }
        for name in _FIELDS:
            chk.close(
                getattr(big, name)[where],
                getattr(out, name),
                "batch-independence",
                f"{dtype}: {name} of rows moved to {where.tolist()} (rows mixed?)",
                rtol=_BATCH_RTOL,
                atol=1e-6 * scales[name],
            )
        chk.close(
            big.feasible[where],
            out.feasible,
            "batch-independence",
            f"{dtype}: feasible of permuted rows",
        )
        chk.ok("batch-independence")
    check_in_simulator(chk, "allocator", cls, p, ctx)
    return chk.report
