"""``exact``: the true optimum of P2 by its KKT conditions (SPEC.md section 4).

P2 in convex form: ``max sum r_k`` s.t. ``r_k <= b_k log2(1 + a_k p_k / b_k)``, ``sum r <= C_f``,
``r_k >= R_min - s_k``, ``0 <= s_k <= R_min/10``, ``sum b <= B``, ``sum p <= P``, solved
lexicographically: least total slack first, then the largest sum rate.

Structure used (normalised units of :mod:`aeronet.allocation.common`, users sorted by gain):

* Rate is jointly concave and homogeneous of degree 1 in ``(b, p)``. With prices ``(1, theta)``
  on (bandwidth, power) every user's cheapest SNR solves ``h(gamma_k) = a_k / theta``
  (``h(g) = (1+g) ln(1+g) - g``); its bandwidth and power per bit are ``1/log2(1+gamma_k)`` and
  ``gamma_k / (a_k log2(1+gamma_k))``, both decreasing in ``a_k``. A stronger user dominates a
  weaker one, so slack goes to the weakest users first and spare resources to the strongest.
* Stage 2 (QoS met): all users but the strongest sit exactly at their target; the strongest
  takes the remaining ``(B_rem, P_rem)``, and optimality asks its SNR to be the one its price
  implies: ``a_0 P_rem = gamma_0 B_rem``. A bracketed Newton search on ``x = ln gamma_0`` solves
  this 1-D equation (``newton_iters``); the stationary point makes the sum-rate error quadratic
  in the residual. If the remainders go negative the slot needs slack.
* Stage 1 (least slack): slack ``sigma`` is spread weakest-first (each up to ``R_min/10``). At a
  price ``theta`` the slack that makes the bandwidth (power) fit, ``sigma_B`` (``sigma_P``), is a
  closed-form inversion of a piecewise-linear chain; ``sigma_B`` rises and ``sigma_P`` falls with
  ``theta``, so the least slack ``min_theta max(sigma_B, sigma_P)`` is at their crossing. The
  fronthaul adds ``sigma >= K R_min - C_f``.
* Infeasible slots (``sigma > K R_min/10``): every slack is ``R_min/10``; the strongest ``m``
  users are served at ``0.9 R_min`` with ``m`` the largest count that fits (a crossing search on a
  strongest-first chain), and the others share what is left at one common, largest rate
  (max-min, again a crossing search). Users whose whole-budget rate is below ``1e-6 R_min`` are
  left out of the max-min (they get nothing). ``feasible=False``.
* Every price search (:func:`root_search`) brackets the root around a guess, runs ``search_iters``
  Illinois (regula falsi) steps on table-interpolated costs and ends with an exact secant step;
  the crossings are found as "power used at the slack (count, level) that just fits the
  bandwidth = 1", which stays smooth where the marginal user is a strong one.
* Fronthaul: delivered rates are ``min(C_f, optimum)`` in total, trimmed from the top
  (:func:`~aeronet.allocation.common.cap_rates`); a trimmed user's power is lowered to what its
  delivered rate needs, so the returned ``rate_bps`` is always achievable by ``(b, p)``.

Tolerance: the QoS rates and the budgets are met exactly by construction (to float64 rounding,
then the cast), whatever the search accuracy; with the defaults the sum rate is within ~1e-12
relative of the optimum and the least slack within ~1e-12 R_min on realistic slots (tests check
1e-4 against cvxpy/Clarabel, which itself agrees to ~1e-8). Internally float64; output in the
caller's dtype.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from pydantic import Field

from aeronet.allocation.common import (
    LN2,
    TINY,
    Problem,
    cap_rates,
    costs_log,
    finish,
    h,
    normalize,
    power_for_rate,
    rate,
)
from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams
from aeronet.native import exact as native_exact

_BIG = 1e250
_LN_H3 = math.log(float(h(torch.tensor(3.0, dtype=torch.float64))))  # price guess: SNR 3


@dataclass
class Sorted:
    """A problem in gain-sorted coordinates (strongest first, inactive last)."""

    a: torch.Tensor  # (N, K) a_bar, descending
    lna: torch.Tensor  # (N, K) ln a_bar (-1e3 where a_bar = 0)
    inv_a: torch.Tensor  # (N, K) 1 / a_bar (clamped)
    actf: torch.Tensor  # (N, K) 1 for the n_act leading users
    n: torch.Tensor  # (N,) number of active users
    order: torch.Tensor  # (N, K) int64: sorted position -> original user
    pos: torch.Tensor  # (1, K) 0..K-1 as float64

    def unsort(self, x: torch.Tensor) -> torch.Tensor:
        return torch.empty_like(x).scatter_(1, self.order, x)

    def take(self, idx: torch.Tensor) -> Sorted:
        def sel(x: torch.Tensor) -> torch.Tensor:
            return x.index_select(0, idx)

        return Sorted(
            *(sel(x) for x in (self.a, self.lna, self.inv_a, self.actf, self.n, self.order)),
            self.pos,
        )


def sort_problem(prob: Problem) -> Sorted:
    key = torch.where(prob.act, prob.a, torch.full_like(prob.a, -1.0))
    order = key.sort(dim=1, descending=True, stable=True).indices  # ties keep the user order
    a = prob.a.gather(1, order)
    lna = torch.log(a.clamp_min(1e-300)).clamp_min(-1e3)
    actf = prob.actf.gather(1, order)
    pos = torch.arange(a.shape[1], dtype=a.dtype, device=a.device).unsqueeze(0)
    inv_a = 1.0 / a.clamp_min(1e-300)
    return Sorted(a, lna, inv_a.clamp(max=1e300), actf, prob.n_act, order, pos)


@dataclass
class _Stage:
    """Scalars and masks of a stage (normalised units)."""

    rate_min: float
    smax: float
    cap: float
    n: torch.Tensor
    actf: torch.Tensor


def chain_slack(
    total: torch.Tensor, smax: float, n: torch.Tensor, pos: torch.Tensor, actf: torch.Tensor
) -> torch.Tensor:
    """Per-user slack when total slack ``total (N,)`` is spread weakest-first, ``smax`` each."""
    rank_from_weak = (n.unsqueeze(1) - 1.0 - pos).clamp_min(0.0)
    return (total.unsqueeze(1) - smax * rank_from_weak).clamp(0.0, smax) * actf


def price_costs(
    s: Sorted, u: torch.Tensor, mask: torch.Tensor, accurate: bool = False
) -> torch.Tensor:
    """Per-bit bandwidth and power ``(2, N, K)`` of every user at the price ``theta = e^{-u}``."""
    uu = u.unsqueeze(-1)
    y = s.a * torch.exp(uu.clamp(max=575.0)) if accurate else None
    bw, pw = costs_log(s.lna + uu, s.inv_a, accurate, y)
    return torch.stack([bw, pw]) * mask


def _invert_weak_chain(c: torch.Tensor, sv: _Stage) -> torch.Tensor:
    """Least total slack (weakest-first chain) making ``sum_k (R_min - s_k) c_k = 1``.

    ``c (2, N, K)``: per-bit usage of bandwidth and of power; returns ``(2, N)``. Beyond the
    chain ends the map continues linearly (uniform change of all targets), so it is continuous
    and monotone for the crossing search.
    """
    smax, n = sv.smax, sv.n
    total = c.sum(-1)
    need = sv.rate_min * total - 1.0
    suffix = smax * c.flip(-1).cumsum(-1).flip(-1)  # reduction when users i.. are fully slacked
    count = ((suffix >= need.unsqueeze(-1)) & (sv.actf > 0)).sum(-1)
    i_star = (count - 1).clamp_min(0).unsqueeze(-1)
    after = torch.cat([suffix[..., 1:], torch.zeros_like(suffix[..., :1])], -1).gather(-1, i_star)
    ci = c.gather(-1, i_star).squeeze(-1).clamp_min(TINY)
    inside = smax * (n - 1.0 - i_star.squeeze(-1).to(c.dtype)) + (need - after.squeeze(-1)) / ci
    slope = n / total.clamp_min(TINY)
    sigma = torch.where(need <= 0, need * slope, inside)
    return torch.where(count == 0, smax * n + (need - suffix[..., 0]) * slope, sigma)


def _weak_usage(c: torch.Tensor, sigma: torch.Tensor, sv: _Stage) -> torch.Tensor:
    """``sum_k (R_min - s_k(sigma)) c_k`` on the weakest-first chain, continued as in
    :func:`_invert_weak_chain` (uniform target change below 0 and past full slack)."""
    n = sv.n
    inside = sigma.clamp(torch.zeros_like(n), sv.smax * n)
    pos = torch.arange(c.shape[-1], dtype=c.dtype, device=c.device)
    s_k = chain_slack(inside, sv.smax, n, pos.unsqueeze(0), sv.actf)
    extra = (sigma - inside) / n.clamp_min(1.0)
    return ((sv.rate_min - s_k) * c).sum(-1) - extra * c.sum(-1)


def _strong_usage(
    c: torch.Tensor, tau: torch.Tensor, level: float, n_r: torch.Tensor, pos: torch.Tensor
) -> torch.Tensor:
    """``level sum_k clamp(tau - k, 0, 1) c_k`` (strongest first), continued linearly past the
    last reachable user as in :func:`_invert_strong_chain`."""
    inside = tau.clamp(torch.zeros_like(n_r), n_r)
    use = level * ((inside.unsqueeze(-1) - pos).clamp(0.0, 1.0) * c).sum(-1)
    return use + level * c.sum(-1) * (tau - inside) / n_r.clamp_min(1.0)


def _invert_strong_chain(c: torch.Tensor, level: float, n_r: torch.Tensor) -> torch.Tensor:
    """Largest ``tau (2, N)`` with the strongest ``tau`` users (fractional last) at ``level``
    fitting ``sum level c_k <= 1``; continued linearly past the last reachable user."""
    prefix = level * c.cumsum(-1)
    m = ((prefix <= 1.0) & (c > 0)).sum(-1)
    mi = m.clamp(max=c.shape[-1] - 1).unsqueeze(-1)
    before = torch.cat([torch.zeros_like(prefix[..., :1]), prefix[..., :-1]], -1).gather(-1, mi)
    cm = c.gather(-1, mi).squeeze(-1).clamp_min(TINY)
    tau = m.to(c.dtype) + (1.0 - before.squeeze(-1)) / (level * cm)
    total = prefix[..., -1].clamp_min(TINY)
    return torch.where(m.to(c.dtype) >= n_r, n_r + (1.0 - total) * n_r / total, tau)


Fn = Callable[[torch.Tensor, bool], tuple[torch.Tensor, torch.Tensor]]


def root_search(
    fn: Fn, u0: torch.Tensor, width: float, iters: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Root of a continuous increasing ``fn(u, accurate) -> (f (N,), c)`` near ``u0`` (per row).

    The bracket ``u0 +- width`` is widened fourfold, towards the sign change, until it holds
    the root (at most 6 times, about 6000 in ``ln theta``); then regula falsi with the Illinois
    modification (superlinear, never leaves the bracket; secant points outside the open bracket
    fall back to the midpoint), on table-interpolated costs. A final secant step on exact
    evaluations removes the table's error. Returns ``(u, c)`` at the best exact point.
    """

    def f_of(u: torch.Tensor) -> torch.Tensor:
        return fn(u, False)[0]

    lo, hi = u0 - width, u0 + width
    f_lo, f_hi = f_of(lo), f_of(hi)
    w = width
    for _ in range(6):
        up, down = f_hi < 0, f_lo > 0
        if not bool((up | down).any()):
            break
        w *= 4.0
        new = torch.where(up, hi + w, lo - w)
        f_new = f_of(new)
        lo, f_lo, hi, f_hi = (
            torch.where(up, hi, torch.where(down, new, lo)),
            torch.where(up, f_hi, torch.where(down, f_new, f_lo)),
            torch.where(up, new, torch.where(down, lo, hi)),
            torch.where(up, f_new, torch.where(down, f_lo, f_hi)),
        )
    side = torch.zeros_like(lo)

    def secant() -> torch.Tensor:
        u = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        bad = ~torch.isfinite(u) | (u <= lo) | (u >= hi)
        return torch.where(bad, 0.5 * (lo + hi), u)

    for _ in range(iters):
        u = secant()
        f = f_of(u)
        to_lo = f < 0
        f_hi = torch.where(to_lo & (side < 0), 0.5 * f_hi, f_hi)
        f_lo = torch.where(~to_lo & (side > 0), 0.5 * f_lo, f_lo)
        lo, f_lo = torch.where(to_lo, u, lo), torch.where(to_lo, f, f_lo)
        hi, f_hi = torch.where(to_lo, hi, u), torch.where(to_lo, f_hi, f)
        side = torch.where(to_lo, -1.0, 1.0)
    u1 = secant()
    d = 1e-6
    f1, c1 = fn(u1, True)
    f2, _ = fn(u1 + d, True)
    step = -f1 * d / (f2 - f1)
    ok = torch.isfinite(step) & (f2 > f1) & (step.abs() < 1e-3)
    u3 = torch.where(ok, u1 + step, u1)
    f3, c3 = fn(u3, True)
    better = f3.abs() < f1.abs()
    return torch.where(better, u3, u1), torch.where(better.unsqueeze(-1), c3, c1)


def max_rate_stage(s: Sorted, targets: torch.Tensor, iters: int) -> tuple[torch.Tensor, ...]:
    """Stage 2: users ``1..`` at ``targets``, user 0 takes the rest at its KKT SNR.

    Returns ``(b, p, ok, u)`` in sorted coordinates; ``ok (N,)`` is False where the targets do
    not fit (then ``b, p`` are meaningless) and ``u = ln(1/theta)`` is the last price tried.
    """
    a0 = s.a[:, 0].clamp_min(TINY)
    others = s.actf.clone()
    others[:, 0] = 0.0
    tq = targets * others
    x = torch.log(a0)  # ln gamma_0: start from user 0's whole-budget SNR
    lo = torch.full_like(x, -_BIG)
    hi = torch.full_like(x, _BIG)
    for it in range(iters + 1):
        g0 = torch.exp(x)
        h0 = h(g0).clamp_min(TINY)
        u = torch.log(h0) - s.lna[:, 0]
        y = s.a * (h0 / a0).unsqueeze(1) if it == iters else None
        bw, pw = costs_log(s.lna + u.unsqueeze(1), s.inv_a, it == iters, y)
        b, p = tq * bw, tq * pw
        b_rem, p_rem = 1.0 - b.sum(1), 1.0 - p.sum(1)
        if it == iters:
            break
        # psi = P_rem - B_rem gamma_0 / a_0 is smooth in x and decreasing wherever B_rem > 0
        # (B_rem <= 0 means x is too low); user 0's KKT condition is psi = 0.
        l0 = torch.log1p(g0)
        lg = (LN2 / bw).clamp_min(TINY)
        gamma = pw * s.a / bw
        dgamma = (g0 * l0 / h0).unsqueeze(1) * ((1.0 + gamma) - gamma / lg) * others  # d gamma/dx
        db = -(b / (lg * (1.0 + gamma)) * dgamma).sum(1)  # d sum b / dx < 0
        dp = ((b / s.a.clamp_min(TINY)) * (1.0 - gamma / (lg * (1.0 + gamma))) * dgamma).sum(1)
        ratio = g0 / a0
        psi = p_rem - b_rem * ratio
        dpsi = (-dp - ratio * (b_rem - db)).clamp(max=-1e-300)
        up = (psi > 0) | (b_rem <= 0)
        lo = torch.where(up, x, lo)
        hi = torch.where(up | (psi == 0), hi, x)
        newton = torch.where(b_rem > 0, x - psi / dpsi, x + 4.0)
        cand = newton.clamp(x - 4.0, x + 4.0)
        outside = (cand < lo) | (cand > hi)
        x = torch.where(outside & (lo > -_BIG) & (hi < _BIG), 0.5 * (lo + hi), cand)
    b0, p0 = b_rem.clamp_min(0.0), p_rem.clamp_min(0.0)
    ok = (b_rem > 0) & (p_rem >= 0) & (rate(b0, p0, a0) >= targets[:, 0] * (1.0 - 1e-12))
    b = torch.cat([b0.unsqueeze(1), b[:, 1:]], 1) * s.actf
    p = torch.cat([p0.unsqueeze(1), p[:, 1:]], 1) * s.actf
    return b, p, ok | (s.n == 0), u


def _with_remainder(
    targets: torch.Tensor, c: torch.Tensor, actf: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """Users ``1..`` get the least resources for ``targets`` (per-bit costs ``c (2,N,K)``), user 0
    what is left (>= 0)."""
    bp = targets * c
    rest = (1.0 - bp[..., 1:].sum(-1, keepdim=True)).clamp_min(0.0)
    bp = torch.cat([rest, bp[..., 1:]], -1) * actf
    return bp[0], bp[1]


def least_slack_stage(
    s: Sorted, sv: _Stage, u0: torch.Tensor, iters: int
) -> tuple[torch.Tensor, ...]:
    """Stage 1: least total slack ``sigma (N,)``, per-bit costs and price at the crossing."""

    def diff(u: torch.Tensor, accurate: bool) -> tuple[torch.Tensor, torch.Tensor]:
        # Power used once the slack just fits the bandwidth: > 1 iff sigma_P > sigma_B, and,
        # unlike sigma_P - sigma_B, smooth where a strong user is the marginal one.
        c = price_costs(s, u, s.actf, accurate)
        sig_b = _invert_weak_chain(c[:1], sv)[0]
        return torch.asinh(_weak_usage(c[1], sig_b, sv) - 1.0), c

    u, c = root_search(diff, u0, 1.5, iters)
    return _invert_weak_chain(c, sv).amax(0), c, u


def least_violating_stage(
    s: Sorted, sv: _Stage, reach: torch.Tensor, u0: torch.Tensor, iters: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Infeasible rows: the strongest ``m`` reachable users at ``0.9 R_min``, the other reachable
    ones at one common largest rate. Returns ``(targets, c)`` with per-bit costs ``c``."""
    low = sv.rate_min - sv.smax
    n_r = reach.sum(1)

    def tau_diff(u: torch.Tensor, accurate: bool) -> tuple[torch.Tensor, torch.Tensor]:
        c = price_costs(s, u, reach, accurate)  # power at the bandwidth's tau, minus 1
        tau_b = _invert_strong_chain(c[:1], low, n_r)[0]
        return torch.asinh(_strong_usage(c[1], tau_b, low, n_r, s.pos) - 1.0), c

    u, c = root_search(tau_diff, u0, 1.5, iters)
    tau = _invert_strong_chain(c, low, n_r).amin(0)
    tau = torch.minimum(tau, torch.full_like(tau, sv.cap / max(low, TINY)))
    m = torch.floor(tau * (1.0 + 1e-12)).clamp(torch.zeros_like(n_r), n_r)
    served = (s.pos < m.unsqueeze(1)).to(reach.dtype) * reach
    unserved = reach - served
    n_u = unserved.sum(1)

    def levels(c: torch.Tensor) -> torch.Tensor:  # (2, N): common rate fitting each resource
        return (1.0 - low * (served * c).sum(-1)) / (unserved * c).sum(-1).clamp_min(TINY)

    def lam_diff(u: torch.Tensor, accurate: bool) -> tuple[torch.Tensor, torch.Tensor]:
        c = price_costs(s, u, reach, accurate)  # power at the bandwidth's level, minus 1
        lam_b = levels(c[:1])[0]
        use = low * (served * c[1]).sum(-1) + lam_b * (unserved * c[1]).sum(-1)
        return torch.asinh(use - 1.0), c

    _, c = root_search(lam_diff, u, 1.0, iters)
    lam = torch.minimum(levels(c).amin(0), (sv.cap - m * low) / n_u.clamp_min(1.0)).clamp(0.0, low)
    lam = torch.where(n_u > 0, lam, torch.zeros_like(lam))
    return low * served + lam.unsqueeze(1) * unserved, c


@dataclass
class ExactSolution:
    """The exact optimum in sorted coordinates (see :func:`solve`)."""

    s: Sorted
    b: torch.Tensor
    p: torch.Tensor
    slack: torch.Tensor
    rate: torch.Tensor  # delivered
    targets: torch.Tensor  # QoS rate each user is held to (before spare resources)
    level: torch.Tensor  # (N,) 0 QoS met (maybe fronthaul slack), 1 resource slack, 2 infeasible


def solve(prob: Problem, newton_iters: int = 8, search_iters: int = 10) -> ExactSolution:
    """Lexicographic optimum of P2 for every row (normalised units, sorted coordinates)."""
    s = sort_problem(prob)
    t, smax, cap = prob.rate_min, prob.slack_max, prob.cap
    n = s.n
    sigma_f = (n * t - cap).clamp_min(0.0)
    hopeless = (s.actf > 0) & (torch.log2(1.0 + s.a) < 1e-6 * t)
    reach = s.actf * (~hopeless).to(s.actf.dtype)
    # Necessary for any service: the wideband power floor of 0.9 R_min (per bit >= ln2 / a_k).
    floor = ((t - smax) * LN2 * s.actf / s.a.clamp_min(TINY)).sum(1)
    doomed = hopeless.any(1) | (sigma_f > smax * n * (1.0 + 1e-12)) | (floor > 1.0)
    slack = chain_slack(sigma_f, smax, n, s.pos, s.actf)
    targets = (t - slack) * s.actf
    b, p, ok, u = max_rate_stage(s, targets, newton_iters)
    ok = ok & ~doomed
    level = torch.zeros_like(n, dtype=torch.int64)
    need = ~ok & ~doomed
    if bool(need.any()):
        idx = need.nonzero().squeeze(1)
        ss = s.take(idx)
        sv = _Stage(t, smax, cap, ss.n, ss.actf)
        sigma, c, u_c = least_slack_stage(ss, sv, u.index_select(0, idx), search_iters)
        sigma = torch.maximum(sigma, sigma_f.index_select(0, idx))
        fits = sigma <= smax * ss.n * (1.0 + 1e-12)
        sl = chain_slack(sigma, smax, ss.n, s.pos, ss.actf)
        tg = (t - sl) * ss.actf
        bb, pp = _with_remainder(tg, c, ss.actf)
        b, p = b.index_copy(0, idx, bb), p.index_copy(0, idx, pp)
        slack, targets = slack.index_copy(0, idx, sl), targets.index_copy(0, idx, tg)
        level = level.index_copy(0, idx, torch.where(fits, 1, 2))
        doomed = doomed.index_copy(0, idx, ~fits)
        u = u.index_copy(0, idx, u_c)
    if bool(doomed.any()):
        idx = doomed.nonzero().squeeze(1)
        ss, rs = s.take(idx), reach.index_select(0, idx)
        # Start where the median reachable user sees SNR 3 (or from stage 1's price).
        med = (ss.lna * rs).sum(1) / rs.sum(1).clamp_min(1.0)
        u0 = torch.where(need.index_select(0, idx), u.index_select(0, idx), _LN_H3 - med)
        sv = _Stage(t, smax, cap, ss.n, ss.actf)
        tg, c = least_violating_stage(ss, sv, rs, u0, search_iters)
        bb, pp = _with_remainder(tg, c, ss.actf)
        b, p = b.index_copy(0, idx, bb), p.index_copy(0, idx, pp)
        slack = slack.index_copy(0, idx, smax * ss.actf)
        targets = targets.index_copy(0, idx, tg)
        level = level.index_copy(0, idx, torch.full_like(idx, 2))
    # Rounding safety: budgets hold exactly (to float64 ulps) in every row.
    b = b / b.sum(1, keepdim=True).clamp_min(1.0)
    p = p / p.sum(1, keepdim=True).clamp_min(1.0)
    phys = rate(b, p, s.a)
    r = cap_rates(phys, cap)
    trimmed = r < phys
    if bool(trimmed.any()):
        p = torch.where(trimmed, power_for_rate(b, r, s.a), p)
        r = torch.minimum(r, rate(b, p, s.a))
    return ExactSolution(s, b, p, slack, r, targets, level)


def _solve_mismatch(lib: object) -> str | None:
    """Where the C solve's outputs differ from :func:`solve`'s on the kernel's probe cells
    (every stage reached), or None."""
    for gain, active, budget in native_exact.probe_problems():
        prob = normalize(gain, active, budget)
        ref = solve(prob)
        u = ref.s.unsort
        got = native_exact.solve(prob, 8, 10, _LN_H3, lib)  # type: ignore[arg-type]
        for name, want, c in zip(
            ("bandwidth", "power", "slack", "rate", "targets"),
            (u(ref.b), u(ref.p), u(ref.slack), u(ref.rate), u(ref.targets)),
            got,
        ):
            if not torch.equal(want, c):
                return (
                    f"the C solve's {name} differs from torch's on {int((want != c).sum())} entries"
                )
        if not torch.equal(ref.level, got[5]):
            return "the C solve's stages differ from torch's"
    return None


def native_kernel() -> object | None:
    """The C solve's library once its primitives and whole solves matched torch's (checked
    once per process), else None: then :func:`solve` runs."""
    return native_exact.checked_kernel(_solve_mismatch)


def _c_solves(prob: Problem) -> bool:
    """Whether the C solve takes ``prob``: a CPU problem and a checked kernel."""
    return prob.a.device.type == "cpu" and native_kernel() is not None


def solve_fast(prob: Problem, newton_iters: int = 8, search_iters: int = 10) -> ExactSolution:
    """:func:`solve`'s solution, the same bits, from the C solve where it runs
    (:func:`_c_solves`), else from :func:`solve` itself."""
    if not _c_solves(prob):
        return solve(prob, newton_iters, search_iters)
    s = sort_problem(prob)  # the C solve's own order: the same stable sort
    *fields, level = native_exact.solve(prob, newton_iters, search_iters, _LN_H3)
    b, p, slack, r, targets = (x.gather(1, s.order) for x in fields)
    return ExactSolution(s, b, p, slack, r, targets, level)


def native_status() -> str:
    """``"on"`` (the allocator solves in C), or why torch's :func:`solve` runs."""
    native_kernel()
    return native_exact.status()


class ExactAllocator:
    """The lexicographic optimum of P2 (least slack, then the largest sum rate); see the module
    docstring for the algorithm and its tolerance."""

    class Params(PluginParams):
        newton_iters: int = Field(8, ge=1, le=100, description="stage-2 Newton steps on ln gamma_0")
        search_iters: int = Field(10, ge=4, le=200, description="Illinois steps per price search")

    def __init__(
        self, params: ExactAllocator.Params | None = None, ctx: BuildContext | None = None
    ):
        self.params = params or self.Params()

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation` (SI units)."""
        prob = normalize(gain_hz_per_w, active, budget)
        if prob.a.shape[1] == 0:  # no users at all
            z = prob.a
            return finish(prob, z, z, z, z, torch.ones(z.shape[0], dtype=torch.bool))
        if _c_solves(prob):  # the same bits, row by row in C (aeronet/native/exact.py)
            b, p, slack, r, _, level = native_exact.solve(
                prob, self.params.newton_iters, self.params.search_iters, _LN_H3
            )
            return finish(prob, b, p, slack, r, level < 2)
        sol = solve(prob, self.params.newton_iters, self.params.search_iters)
        u = sol.s.unsort
        return finish(prob, u(sol.b), u(sol.p), u(sol.slack), u(sol.rate), sol.level < 2)
