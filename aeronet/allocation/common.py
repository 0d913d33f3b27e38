"""Shared math of the P2 allocators: units, rates, the SNR-price map, caps and checks.

Internal units. Every allocator converts its input to float64 and to *normalised* units, solves,
and converts back to the caller's dtype and device (so float32 callers get float64 robustness):

- bandwidth ``b_bar = b / B_max`` and power ``p_bar = p / P_max`` (both budgets become 1);
- rates ``r_bar = r / B_max`` in bit/s/Hz of the whole band (``R_min = 1 Mbps`` -> 0.05);
- gains ``a_bar = a P_max / B_max``: the SNR a user would get with the whole band and power,
  so ``R_bar = b_bar log2(1 + a_bar p_bar / b_bar)``.

Shapes: ``N`` rows (cells), ``K`` users; ``(N, K)`` tensors unless stated. Inactive users carry
``a_bar = 0`` and get zeros everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from aeronet.channel.rate import rate_bps
from aeronet.interfaces import Allocation, Budget

LN2 = math.log(2.0)
TINY = 1e-300
#: Gains are clamped here (full-budget SNR) so that no product overflows float64.
A_BAR_MAX = 1e200


@dataclass(frozen=True)
class Problem:
    """One ``allocate`` call in normalised float64 units (see the module docstring)."""

    a: torch.Tensor  # (N, K) a_bar, 0 for inactive users
    act: torch.Tensor  # (N, K) bool
    actf: torch.Tensor  # (N, K) float64 0/1
    n_act: torch.Tensor  # (N,) float64 number of active users
    rate_min: float  # R_min / B_max
    slack_max: float  # R_min / (10 B_max)
    cap: float  # C_f / B_max
    budget: Budget
    dtype: torch.dtype
    device: torch.device


def normalize(gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget) -> Problem:
    """Float64 normalised view of ``gain (N,K)`` [Hz/W] and ``active (N,K)``; odd values sanitised.

    NaN gains count as 0, +inf as huge, negative as 0; an active user with zero gain stays active
    (it simply cannot be served).
    """
    bw = max(float(budget.bandwidth_hz), 1e-30)
    pw = max(float(budget.power_w), 1e-30)
    g = torch.nan_to_num(gain_hz_per_w.detach().to(torch.float64), nan=0.0, posinf=A_BAR_MAX)
    act = active.to(device=g.device, dtype=torch.bool).expand_as(g)
    a = g.mul_(pw / bw).clamp_(0.0, A_BAR_MAX).mul_(act)  # g is nan_to_num's own copy
    actf = act.to(torch.float64)
    return Problem(
        a=a,
        act=act,
        actf=actf,
        n_act=actf.sum(1),
        rate_min=max(float(budget.rate_min_bps), 0.0) / bw,
        slack_max=max(float(budget.slack_max_bps), 0.0) / bw,
        cap=max(float(budget.fronthaul_bps), 0.0) / bw,
        budget=budget,
        dtype=gain_hz_per_w.dtype if gain_hz_per_w.is_floating_point() else torch.float32,
        device=gain_hz_per_w.device,
    )


def finish(
    prob: Problem,
    b: torch.Tensor,
    p: torch.Tensor,
    s: torch.Tensor,
    r: torch.Tensor,
    feasible: torch.Tensor,
) -> Allocation:
    """Denormalise to SI units in the caller's dtype; zero inactive users, never emit NaN/inf.

    Bandwidth and power are shrunk by two ulps of the output dtype so that rounding on the cast
    cannot push a budget over its limit. A rate within 1e-12 (relative) below ``R_min`` is
    reported as ``R_min``: users held exactly at their QoS rate then compare ``>= R_min`` in
    any dtype (their float64 rate is ``R_min`` up to an ulp or two).
    """
    bud = prob.budget
    shrink = 1.0 - 2.0 * torch.finfo(prob.dtype).eps

    def out(x: torch.Tensor, scale: float, own: bool = False) -> torch.Tensor:
        # In place on one fresh buffer (``own``: x itself): the same operations in the same
        # order, without four (N, K) float64 temporaries per output.
        y = x.mul_(prob.actf) if own else torch.mul(x, prob.actf)
        torch.nan_to_num(y, nan=0.0, posinf=0.0, neginf=0.0, out=y)
        y.clamp_min_(0.0).mul_(scale)
        return y.to(device=prob.device, dtype=prob.dtype)

    t = prob.rate_min
    r = r.masked_fill((r < t) & (r >= t * (1.0 - 1e-12)), t)
    bw, pw = float(bud.bandwidth_hz), float(bud.power_w)
    return Allocation(
        bandwidth_hz=out(b, bw * shrink),
        power_w=out(p, pw * shrink),
        slack_bps=out(s.clamp(0.0, prob.slack_max), bw, own=True),
        rate_bps=out(r, bw, own=True),
        feasible=feasible.to(device=prob.device, dtype=torch.bool),
    )


# ----------------------------------------------------------------------------------------
# Rates and the SNR-price map
# ----------------------------------------------------------------------------------------
#: ``rate(b, p, a) = b log2(1 + a p / b)`` in any consistent units, 0 where ``b = 0``: the one
#: rate function of AeroNet (:func:`aeronet.channel.rate.rate_bps`), under its short name.
rate = rate_bps


def power_for_rate(b: torch.Tensor, r: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Least power giving rate ``r`` on bandwidth ``b`` (eq. (9)): ``b (2^{r/b} - 1) / a``."""
    x = (r / b.clamp_min(TINY)).clamp(max=1000.0)
    return b * torch.expm1(x * LN2) / a.clamp_min(TINY)


def h(g: torch.Tensor) -> torch.Tensor:
    """``h(gamma) = (1 + gamma) ln(1 + gamma) - gamma``: the KKT map ``h(gamma_k) = a_k / theta``.

    A user's cost per bit ``(b + theta p) / R`` is least at the SNR that solves this equation
    (SPEC.md section 4). Relative rounding error about ``2 eps / gamma`` for tiny ``gamma``.
    """
    return _h_from_log(g, torch.log1p(g))


def _h_from_log(g: torch.Tensor, lg: torch.Tensor) -> torch.Tensor:
    """``h(g)`` given ``lg = log1p(g)``; a series below ``g = 1e-3`` avoids the cancellation."""
    direct = (1.0 + g) * lg - g
    gs = g.clamp(max=1e-3)
    series = gs * gs * (0.5 - gs / 6.0 + gs * gs / 12.0)
    small = (g < 1e-3).to(g.dtype)
    return (direct + small * (series - direct)).clamp_min(0.0)


_E = math.e
_Y_SWITCH = 1.0 + _E * _E


def hinv(y: torch.Tensor, steps: int = 2) -> torch.Tensor:
    """Inverse of :func:`h` for ``y >= 0`` (clamped to ``[0, 1e250]``), relative error ~1e-10
    (2 steps; 3 give ~1e-15).

    Initial guess: ``s + s^2/6`` with ``s = sqrt(2y)`` below ``y = 1 + e^2`` and the exact form
    ``gamma = (y-1)/W((y-1)/e) - 1`` with a two-term asymptotic Lambert W above (both within 8%);
    then ``steps`` Halley iterations (``h' = ln(1+g)``, ``h'' = 1/(1+g)``), cubic convergence.
    """
    y = y.clamp(0.0, 1e250)
    s = torch.sqrt(2.0 * y)
    g_small = s + s * s / 6.0
    z = ((y - 1.0) / _E).clamp_min(_E)
    lz = torch.log(z)
    llz = torch.log(lz)
    g_big = (y - 1.0) / (lz - llz + llz / lz) - 1.0
    big = (y > _Y_SWITCH).to(y.dtype)
    g = g_small + big * (g_big - g_small)
    for _ in range(steps):
        lg = torch.log1p(g).clamp_min(TINY)
        f = _h_from_log(g, lg) - y
        halley = (1.0 - f / (2.0 * (1.0 + g) * (lg * lg).clamp_min(TINY))).clamp(0.5, 2.0)
        g = torch.maximum(g - f / (lg * halley), 0.125 * g)
    return g


# ln(hinv(e^v)) tabulated on v in [-700, 580] (step 1/8): its slope runs from 1/2 to 1 and
# bends gently, so linear interpolation is within ~2e-4 and one Halley step gives ~1e-12.
# The per-bit costs themselves, tabulated at step 1/128 and interpolated linearly (~2e-6),
# serve search iterations (gathers are cheaper than transcendentals on CPU).
_V0, _V1 = -700.0, 580.0
_TABLES: dict[tuple[str, torch.device], tuple[torch.Tensor, ...]] = {}


def _tables(kind: str, device: torch.device) -> tuple[torch.Tensor, ...]:
    key = (kind, device)
    if key not in _TABLES:
        step = 0.125 if kind == "gamma" else 1.0 / 128.0
        v = torch.arange(_V0, _V1 + step, step, dtype=torch.float64)
        g = hinv(torch.exp(v), steps=4).clamp_min(TINY)
        if kind == "gamma":
            cols = [torch.log(g)]
        else:  # bandwidth per bit and a * power per bit
            bw = (LN2 / torch.log1p(g).clamp_min(TINY)).clamp(max=1e250)
            cols = [bw, (bw * g).clamp(max=1e250)]
        out: list[torch.Tensor] = []
        for c in cols:
            out += [c.to(device), torch.diff(c, append=c[-1:]).to(device)]
        _TABLES[key] = (*out, torch.tensor(step))
    return _TABLES[key]


def _lerp(v: torch.Tensor, kind: str) -> list[torch.Tensor]:
    """Linear interpolation of every column of a table at ``v`` (gathers via index_select)."""
    *tabs, step = _tables(kind, v.device)
    pos = ((v - _V0) / float(step)).clamp(0.0, float(tabs[0].numel() - 2))
    i = pos.floor()
    w = pos - i
    flat = i.to(torch.int64).reshape(-1)
    return [
        torch.addcmul(f.index_select(0, flat).view_as(v), df.index_select(0, flat).view_as(v), w)
        for f, df in zip(tabs[0::2], tabs[1::2])
    ]


def hinv_log(v: torch.Tensor, y: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(gamma, ln(1+gamma))`` with ``h(gamma) = y = e^v`` (float64), relative error ~1e-12.

    A table gives ``ln gamma`` to ~2e-4, then one Halley step (cubic) on ``h(gamma) = y``.
    Pass ``y`` when the caller has it (saves an ``exp``).
    """
    (lg0,) = _lerp(v, "gamma")
    g = torch.exp(lg0)
    if y is None:
        y = torch.exp(v.clamp(max=575.0))
    lg = torch.log1p(g).clamp_min(TINY)
    f = _h_from_log(g, lg) - y
    halley = (1.0 - f / (2.0 * (1.0 + g) * (lg * lg).clamp_min(TINY))).clamp(0.5, 2.0)
    g = torch.maximum(g - f / (lg * halley), 0.125 * g)
    return g, torch.log1p(g).clamp_min(TINY)


def costs_log(
    v: torch.Tensor, inv_a: torch.Tensor, accurate: bool, y: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-bit bandwidth ``1/log2(1+g)`` and power ``g/(a log2(1+g))`` at ``g = hinv(e^v)``.

    ``inv_a = 1/a``. ``accurate=False`` interpolates a table (relative error ~2e-6, for search
    iterations); ``accurate=True`` solves for ``gamma`` (~1e-12, for allocations). Clamped to
    ``1e250``.
    """
    if accurate:
        g, lg = hinv_log(v, y)
        bw = (LN2 / lg).clamp(max=1e250)
        return bw, (bw * g * inv_a).clamp(max=1e250)
    bw, pa = _lerp(v, "costs")
    return bw, (pa * inv_a).clamp(max=1e250)


# ----------------------------------------------------------------------------------------
# Fronthaul cap and water-filling
# ----------------------------------------------------------------------------------------
def sorted_rows(x: torch.Tensor, descending: bool = False) -> torch.Tensor:
    """The values of each row of ``x (N, K)`` sorted (``x.sort(1).values``).

    On the CPU numpy's vectorised sort does it ~8x faster than ``torch.sort`` for rows of a few
    dozen users (0.5 against 4 ms for 8448 x 22 float64, the look-ahead's allocation). The
    values are the same bits: a sort only permutes a row, and equal values are equal bits here
    (no NaN; a ``-0.0`` tied with a ``0.0`` would be the one difference, and the allocators'
    rates and costs are never ``-0.0``).
    """
    if x.device.type != "cpu" or x.requires_grad or x.dim() != 2:
        return x.sort(1, descending=descending).values
    out = torch.from_numpy(np.sort(x.numpy(), axis=1))
    return out.flip(1) if descending else out


def cap_rates(r: torch.Tensor, cap: float) -> torch.Tensor:
    """Delivered rates under ``sum_k r_k <= cap``: ``min(r_k, L)`` with the level ``L`` set so the
    sum is exactly ``cap`` (only rows over the cap change).

    The excess is trimmed from the largest rates first, so users near their QoS rate keep it as
    long as possible (with ``cap >= K R_min`` no user is pushed below ``R_min``). The level is
    ``L = max_i (cap - sum_{j>i} v_j) / (i+1)`` over the rates ``v`` sorted in decreasing order.
    """
    over = r.sum(1) > cap
    if not bool(over.any()):
        return r
    idx = over.nonzero().squeeze(1)
    ro = r.index_select(0, idx)
    v = sorted_rows(ro, descending=True)
    tail = v.flip(1).cumsum(1).flip(1) - v
    count = torch.arange(1, r.shape[1] + 1, dtype=r.dtype, device=r.device)
    level = ((cap - tail) / count).amax(1, keepdim=True).clamp_min(0.0)
    return r.index_copy(0, idx, torch.minimum(ro, level))


def water_level(c: torch.Tensor, budget: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``mu (N,)`` with ``sum_k mask_k [mu - c_k]^+ = budget`` (classic water-filling, by sorting).

    Uses ``mu = min_j (budget + sum_{i<=j} c_(i)) / (j+1)`` over ``c`` sorted ascending: every
    prefix gives an upper bound and the right one is tight. ``budget >= 0``; rows without any
    masked user get ``mu = budget``.
    """
    cs = sorted_rows(c.masked_fill(~mask, 1e300))
    count = torch.arange(1, c.shape[1] + 1, dtype=c.dtype, device=c.device)
    mu = cs.cumsum_(1).add_(budget.unsqueeze(1)).div_(count).amin(1)  # (b + cumsum) / count
    return torch.where(mask.any(1), mu, budget)


def waterfill_paper(
    b: torch.Tensor,
    a: torch.Tensor,
    p0: torch.Tensor,
    p_rem: torch.Tensor,
    cap: float,
    mask: torch.Tensor,
    newton_iters: int = 12,
    with_rates: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Algorithm 1's last step, eq. (12): ``dp_k = [mu - b_k/a_k]^+`` on top of ``p0``.

    ``mu`` is the largest level with ``sum dp <= p_rem`` *and* ``sum_k R_k(b, p0 + dp) <= cap``:
    first the power-only level by sorting, then, on rows where that breaks the fronthaul cap, a
    bracketed Newton search on ``ln mu`` that always keeps a feasible lower end (returned). So under
    a binding fronthaul the heuristic leaves power unspent instead of trimming rates.
    Normalised units; returns ``dp (N, K)`` (zero off ``mask``). With ``with_rates``, also
    the rates ``rate(b, p0 + dp, a) (N, K)`` at the power-only level and the rows ``(M,)``
    whose ``dp`` the Newton search changed (None if none): elsewhere those are the rates of
    the returned ``p0 + dp``, bit for bit.
    """
    c = b / a.clamp_min(TINY)
    mu = water_level(c, p_rem.clamp_min(0.0), mask)
    maskf = mask.to(b.dtype)

    def dp_of(m: torch.Tensor, cc: torch.Tensor, mf: torch.Tensor) -> torch.Tensor:
        return (m.unsqueeze(1) - cc).clamp_min(0.0) * mf

    dp = dp_of(mu, c, maskf)
    r0 = rate(b, p0 + dp, a)
    over = r0.sum(1) > cap
    if not bool(over.any()):
        return (dp, r0, None) if with_rates else dp
    idx = over.nonzero().squeeze(1)
    bs, as_, ps, cs, mf = (t.index_select(0, idx) for t in (b, a, p0, c, maskf))
    base_ok = rate(bs, ps, as_).sum(1) <= cap  # if even p0 breaks the cap, add nothing
    # Search x = ln mu: the sum rate is close to linear in ln mu at high SNR. Below the
    # smallest b/a no power is added (feasible end), at the power-only level it is too much.
    lo = torch.log(torch.where(mf > 0, cs, torch.full_like(cs, 1e300)).amin(1).clamp_min(TINY))
    hi = torch.log(mu.index_select(0, idx).clamp_min(TINY))
    x = hi.clone()
    target = cap * (1.0 - 1e-11)
    for _ in range(newton_iters):
        m = torch.exp(x)
        pk = ps + dp_of(m, cs, mf)
        total = rate(bs, pk, as_).sum(1)
        f = total - target  # aim a hair below C_f so that the root itself is feasible
        on = ((m.unsqueeze(1) > cs) & (mf > 0)).to(b.dtype)
        df = m * (on * bs * as_ / (LN2 * (bs + as_ * pk).clamp_min(TINY))).sum(1)
        feas = total <= cap
        lo = torch.where(feas, x, lo)
        hi = torch.where(feas, hi, x)
        newton = x - f / df.clamp_min(TINY)
        inside = (newton >= lo) & (newton <= hi)
        x = torch.where(inside, newton, 0.5 * (lo + hi))
    lo = torch.where(base_ok, torch.exp(lo), torch.zeros_like(lo))
    dp = dp.index_copy(0, idx, dp_of(lo, cs, mf))
    return (dp, r0, idx) if with_rates else dp


# ----------------------------------------------------------------------------------------
# Slack and the constraint checker
# ----------------------------------------------------------------------------------------
def slack_and_feasible(
    r: torch.Tensor, prob: Problem, rel_tol: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor]:
    """Honest slack ``s = min(R_min/10, [R_min - r]^+)`` and ``feasible (N,)``: every active user
    has ``r >= R_min - s`` (relative tolerance ``rel_tol``). Normalised units."""
    short = torch.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0)
    short.neg_().add_(prob.rate_min).clamp_min_(0.0).mul_(prob.actf)  # R_min - r, in place
    s = short.clamp(max=prob.slack_max)
    bad = short.sub_(s).gt_(rel_tol * max(prob.rate_min, 1e-30)).bool()
    return s, ~(bad & prob.act).any(1)


def check_allocation(
    alloc: Allocation,
    gain_hz_per_w: torch.Tensor,
    active: torch.Tensor,
    budget: Budget,
    tol: float = 1e-6,
) -> dict[str, float]:
    """Constraint violations of ``alloc`` (P2, SPEC.md section 4), worst over all rows.

    Every entry is a relative violation (bandwidth and power against their budgets, rates
    against ``max(R_min, 1e-9 B_max)``, ``achievable`` against the achievable rate); only entries larger than ``tol`` are returned, so an
    empty dict means the allocation is valid. Keys: ``non_finite``, ``shape``, ``negative``,
    ``bandwidth``, ``power``, ``fronthaul``, ``slack_range``, ``inactive``, ``achievable``
    (delivered rate above ``b log2(1 + a p / b)``), ``qos`` (in rows flagged feasible).
    """
    n, k = gain_hz_per_w.shape
    fields = {
        "b": alloc.bandwidth_hz,
        "p": alloc.power_w,
        "s": alloc.slack_bps,
        "r": alloc.rate_bps,
    }
    if any(tuple(t.shape) != (n, k) for t in fields.values()) or tuple(alloc.feasible.shape) != (
        n,
    ):
        return {"shape": 1.0}
    f64 = {name: t.detach().to(torch.float64).cpu() for name, t in fields.items()}
    if not all(bool(torch.isfinite(t).all()) for t in f64.values()):
        return {"non_finite": 1.0}
    if n == 0 or k == 0:  # no cells or no users: nothing to violate (min() of nothing fails)
        return {}
    b, p, s, r = f64["b"], f64["p"], f64["s"], f64["r"]
    bw, pw = float(budget.bandwidth_hz), float(budget.power_w)
    rmin, smax, cap = (
        float(budget.rate_min_bps),
        float(budget.slack_max_bps),
        float(budget.fronthaul_bps),
    )
    rscale = max(rmin, 1e-9 * bw)
    act = active.detach().to(torch.bool).cpu().expand(n, k)
    a = torch.nan_to_num(gain_hz_per_w.detach().to(torch.float64).cpu(), nan=0.0).clamp_min(0.0)
    feas = alloc.feasible.detach().to(torch.bool).cpu()
    phys = rate(b, p, a).clamp_min(0.0)
    zero = torch.zeros(())

    def worst(x: torch.Tensor) -> float:
        return float(x.max()) if x.numel() else 0.0

    out = {
        "negative": worst(
            torch.stack([-b.min() / bw, -p.min() / pw, -s.min() / rscale, -r.min() / rscale])
        ),
        "bandwidth": worst((b.sum(1) - bw) / bw),
        "power": worst((p.sum(1) - pw) / pw),
        "fronthaul": worst((r.sum(1) - cap) / max(cap, rscale)),
        "slack_range": worst((s - smax) / rscale),
        "inactive": worst(
            torch.stack([b.abs() / bw, p.abs() / pw, s.abs() / rscale, r.abs() / rscale]).amax(0)[
                ~act
            ]
            if (~act).any()
            else zero
        ),
        "achievable": worst(((r - phys) / phys.clamp_min(rscale))[act] if act.any() else zero),
        "qos": worst(
            ((rmin - s - r) / rscale)[act & feas.unsqueeze(1)]
            if (act & feas.unsqueeze(1)).any()
            else zero
        ),
    }
    return {name: v for name, v in out.items() if v > tol}
