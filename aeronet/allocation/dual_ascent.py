"""``dual_ascent``: Lagrangian dual (sub)gradient ascent, the paper's "optimal benchmark" (Yan et
al., IEEE TWC 2024), batched, with primal recovery and a duality-gap stopping rule.

Lagrangian of P2 (normalised units of :mod:`aeronet.allocation.common`; QoS ``R_k >= R_min``,
delivered rates capped at ``C_f``)::

    L = sum_k w_k R_k(b_k, p_k) - lam_B (sum b - 1) - lam_P (sum p - 1) - R_min sum nu + eta C_f,
    w_k = 1 + nu_k - eta.

**Why the textbook iteration fails here.** ``R_k`` is homogeneous of degree 1 in ``(b_k, p_k)``,
so at fixed prices each user's Lagrangian is linear along rays: its maximiser is 0, unbounded, or
(on the boundary ``w_k = c_k(lam)``, ``c_k`` the least cost per bit) any point of one ray. The
two block steps -- power by water-filling at fixed bandwidth, ``p = b [w/(lam_P ln2) - 1/a]^+``,
and bandwidth by Lambert W at fixed power -- therefore only agree on an SNR where
``w_k = c_k``, and alternating them at fixed prices multiplies ``b_k`` by the ratio of their two
SNRs every sweep: the iterates drift or oscillate. Measured on the paper's slots, this module's
previous version (one sweep per price update, 200 iterations, averaged iterate) missed QoS in
57-59 % (mean CSI) and 87-89 % (instantaneous) of the slots ``exact`` serves; iterating the
pair for one user at fixed prices with ``R_k = R_min`` pinned never settles (``a/theta = 0.5``)
or blows up (``a/theta >= 3``).

**What this module does instead** (per row, all rows at once):

* *Dual domain.* The dual function is finite only where no user's weight exceeds its cost per
  bit, ``w_k <= c_k(lam_B, lam_P) = lam_B cost_k(theta)``, ``theta = lam_P / lam_B``,
  ``cost_k = (1 + theta gamma_k / a_k) / log2(1 + gamma_k)`` at the SNR where both block steps
  agree, ``h(gamma_k) = a_k / theta`` (:func:`~aeronet.allocation.common.costs_log`). Every
  iterate is projected onto that domain: the strongest user (cheapest bits at any ``theta``) is
  left unpriced, ``nu_0 = 0`` and ``lam_B = (1 - eta) / cost_0``, and the QoS prices are pushed to
  the boundary, ``nu_k = lam_B cost_k - (1 - eta)`` (the largest value the domain allows: the
  dual objective falls with every ``nu_k``).
* *Primal response* (a maximiser of the Lagrangian at the projected prices, picked by
  complementary slackness): every priced user exactly at ``R_min`` on its ray; the power step
  (QoS-priced water-filling with the power budget binding) gives the unpriced user the power
  left, ``P_rem``; the Lambert-W bandwidth step at that power gives its bandwidth
  ``b_0 = a_0 P_rem / gamma_0`` with ``gamma_0`` from ``lam_B ln2 / w_0``
  (:func:`~aeronet.allocation.dual_ascent_steps.snr_at_bandwidth_price`).
* *Projected subgradient step.* At that response the QoS, power and fronthaul residuals vanish
  by construction (or set ``eta``: the dual is linear in it, so its projected step lands on
  ``[0, 1]``'s ends, ``eta = 1`` iff the bound exceeds ``C_f``); the bandwidth residual
  ``sum b - 1`` is the subgradient left. It moves ``ln(lam_P/lam_B)`` (an exponentiated step:
  prices stay positive) against the residual, with an adaptive step (x1.5 while the residual
  keeps its sign, x0.5 when it flips), then the projection above runs again.
* *Primal recovery* from the prices: priced users at ``R_min`` at their price's SNR, the
  unpriced user takes both remainders (feasible whenever both are >= 0); rates capped at ``C_f``
  from the top (a trimmed user's power lowered to match).
* *Stopping rule.* The projected dual value ``D = min(C_f, (1+theta)/cost_0 - R_min sum_k
  (cost_k/cost_0 - 1))`` bounds the optimum from above (weak duality) and the recovered point
  from below; a row stops when ``D_best - R_best <= gap_tol R_best`` (certified relative gap), or
  at ``iterations`` (the cap). ``D < n R_min`` certifies that QoS cannot be met without slack.
* *Slack* (rows so certified, or ``C_f < n R_min``): the same iteration on the least-slack
  problem: slack goes weakest-first (the dearest bits), its least total making the bandwidth
  fit, ``sigma_B(theta)``, and the power fit, ``sigma_P(theta)``, are balanced
  (residual ``sigma_B - sigma_P``, stopping at ``gap_tol R_min``); everyone at its reduced target,
  the strongest takes the remainders. Total slack above ``n R_min / 10``: the slot is
  infeasible; a third run of the iteration balances how many of the strongest users fit at
  ``0.9 R_min`` on each budget, those are served at ``0.9 R_min`` and the others share the rest at
  one common rate (max-min, as ``exact``); users whose whole-budget rate is below
  ``1e-6 R_min`` get nothing.

After the projection the multipliers depend on ``theta`` (and ``eta``) alone, so the method is in
effect a projected dual subgradient search in one variable, the price ratio: that is why it
converges in a handful of iterations where the free four-multiplier iteration did not.

Slack and ``feasible`` are computed honestly from the delivered rates
(:func:`~aeronet.allocation.common.slack_and_feasible`). Rows stop independently, so a row's
result does not depend on the batch. Float64 inside, the caller's dtype outside.
:meth:`DualAscent.solve` also returns the iterations, the certified gap and the final prices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from pydantic import Field

from aeronet.allocation.common import (
    LN2,
    TINY,
    cap_rates,
    finish,
    normalize,
    power_for_rate,
    rate,
    slack_and_feasible,
)
from aeronet.allocation.dual_ascent_steps import (
    Sorted,
    chain_slack,
    lambertw0,
    least_chain_slack,
    least_violating,
    per_bit,
    snr_at_bandwidth_price,
    sort_users,
    strongest_count,
)
from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams

__all__ = ["DualAscent", "DualInfo", "lambertw0"]


@dataclass(frozen=True)
class DualInfo:
    """Diagnostics of one :meth:`DualAscent.solve` call (normalised units, ``(N,)`` or ``(N,K)``).

    ``iterations``: dual iterations each row ran (both phases); ``converged``: stopped by the
    tolerance (not by the cap); ``gap``: certified relative duality gap of zero-slack rows
    (``inf`` where no bound applies: slack or infeasible rows); ``lam_b, lam_p, nu, eta``: the
    final projected prices (``nu`` per user, original order).
    """

    iterations: torch.Tensor
    converged: torch.Tensor
    gap: torch.Tensor
    lam_b: torch.Tensor
    lam_p: torch.Tensor
    nu: torch.Tensor
    eta: torch.Tensor


class _Search:
    """Sign-adaptive projected steps on ``x = ln theta``, one per row; a row stops for good when
    its ``stop`` flag is raised (or its step underflows), so the iterations only touch live rows."""

    def __init__(self, x0: torch.Tensor, step0: float, done: torch.Tensor | None = None) -> None:
        self.x = x0.clone()
        self.step = torch.full_like(x0, step0)
        self.prev = torch.zeros_like(x0)
        self.done = torch.zeros_like(x0, dtype=torch.bool) if done is None else done.clone()
        self.iters = torch.zeros_like(x0)
        self.stalled = torch.zeros_like(self.done)

    def live(self) -> torch.Tensor:
        return (~self.done).nonzero().squeeze(1)

    def advance(self, idx: torch.Tensor, residual: torch.Tensor, stop: torch.Tensor) -> None:
        """Rows ``idx``: ``residual > 0`` means the bandwidth is overused (``theta`` down)."""
        x, step, prev = self.x[idx], self.step[idx], self.prev[idx]
        self.iters[idx] += 1.0
        stall = ~stop & (step < 1e-13)
        grow = torch.where(torch.sign(residual) == torch.sign(prev), 1.5, 0.5)
        step = torch.where(prev == 0, step, step * grow)
        moved = x - step * torch.asinh(residual)
        halt = stop | stall
        self.x[idx] = torch.where(halt, x, moved)
        self.step[idx] = step
        self.prev[idx] = residual
        self.done[idx] = halt
        self.stalled[idx] = stall


def _take(s: Sorted, idx: torch.Tensor) -> Sorted:
    return Sorted(*(x.index_select(0, idx) for x in (s.a, s.lna, s.inv_a, s.reach, s.n, s.order)))


def _start_price(s: Sorted) -> torch.Tensor:
    """``ln theta`` of the equal split's mean marginal rates per unit power / bandwidth."""
    snr = s.a  # equal split: a p / b = a
    d_b = (torch.log1p(snr) - snr / (1.0 + snr)) * s.reach
    d_p = s.a / (1.0 + snr) * s.reach
    ratio = d_p.sum(1) / d_b.sum(1).clamp_min(TINY)
    return torch.log(ratio.clamp(1e-200, 1e200))


@dataclass
class _Phase0:
    """Zero-slack search state per row: bounds, best prices, whether slack is certified."""

    search: _Search
    lb: torch.Tensor  # best recovered sum rate (-inf: none yet)
    ub: torch.Tensor  # best dual bound
    x_best: torch.Tensor  # ln theta of the best recovered point
    needs_slack: torch.Tensor  # certified: QoS cannot hold without slack


def _phase0(s: Sorted, t: float, cap: float, p: DualAscent.Params) -> _Phase0:
    """Projected dual subgradient at zero slack until the certified gap is below ``gap_tol``."""
    n = s.n
    needs_slack = n * t > cap  # the fronthaul alone forces slack
    st = _Phase0(
        _Search(_start_price(s), p.step_size, (n == 0) | needs_slack),
        torch.full_like(n, -math.inf),
        torch.full_like(n, math.inf),
        torch.zeros_like(n),
        needs_slack,
    )
    st.x_best = st.search.x.clone()
    for _ in range(p.iterations):
        idx = st.search.live()
        if idx.numel() == 0:
            break
        ss, x = _take(s, idx), st.search.x[idx]
        theta = torch.exp(x)
        bw, pw = per_bit(ss, x)
        priced = ss.reach.clone()
        priced[:, 0] = 0.0  # the strongest user is the unpriced one
        b_q, p_q = t * (bw * priced).sum(1), t * (pw * priced).sum(1)
        cost = bw + theta.unsqueeze(1) * pw
        cost0 = cost[:, 0].clamp_min(TINY)
        # Primal response: the power left goes to the unpriced user, its bandwidth by Lambert W.
        p_rem = 1.0 - p_q
        gamma0 = snr_at_bandwidth_price(LN2 / cost0)
        b0 = ss.a[:, 0] * p_rem.clamp_min(0.0) / gamma0.clamp_min(TINY)
        resid = torch.where(p_rem > 0, b_q + b0 - 1.0, -p_q)
        # Dual bound at the projected prices (weak duality) and the recovered primal value.
        bound = (1.0 + theta) / cost0 - t * ((cost / cost0.unsqueeze(1) - 1.0) * priced).sum(1)
        ub = torch.minimum(st.ub[idx], bound.clamp(max=cap))
        r0 = rate((1.0 - b_q).clamp_min(0.0), p_rem.clamp_min(0.0), ss.a[:, 0])
        ok = (b_q < 1.0) & (p_rem > 0) & (r0 >= t)
        val = (t * (ss.n - 1.0) + r0).clamp(max=cap)
        lb = st.lb[idx]
        better = ok & (val > lb)
        lb = torch.where(better, val, lb)
        st.x_best[idx] = torch.where(better, x, st.x_best[idx])
        st.lb[idx], st.ub[idx] = lb, ub
        certified = torch.isfinite(lb) & (ub - lb <= p.gap_tol * lb.abs())
        hopeless = bound < ss.n * t * (1.0 - 1e-12)  # dual unbounded below: slack needed
        st.needs_slack[idx] = st.needs_slack[idx] | hopeless
        st.search.advance(idx, resid, certified | hopeless)
    return st


def _phase1(
    s: Sorted, x0: torch.Tensor, t: float, smax: float, cap: float, p: DualAscent.Params
) -> tuple[torch.Tensor, torch.Tensor, _Search]:
    """Least weakest-first slack: balance ``sigma_B(theta)`` and ``sigma_P(theta)``.

    Returns the least total slack found ``(N,)`` (at least what the fronthaul forces), its
    ``ln theta`` and the search (iterations, stalls)."""
    sigma_f = (s.n * t - cap).clamp_min(0.0)
    srch = _Search(x0, p.step_size)
    best = torch.full_like(x0, math.inf)
    x_best = x0.clone()
    for _ in range(p.iterations):
        idx = srch.live()
        if idx.numel() == 0:
            break
        ss, x, sf = _take(s, idx), srch.x[idx], sigma_f[idx]
        bw, pw = per_bit(ss, x)
        sig_b = least_chain_slack(bw, t, smax, ss)
        sig_p = least_chain_slack(pw, t, smax, ss)
        sig = torch.maximum(torch.maximum(sig_b, sig_p), sf)
        better = sig < best[idx]
        best[idx] = torch.where(better, sig, best[idx])
        x_best[idx] = torch.where(better, x, x_best[idx])
        balanced = ((sig_b - sig_p).abs() <= p.gap_tol * t) | (torch.maximum(sig_b, sig_p) <= sf)
        srch.advance(idx, (sig_b - sig_p) / max(t, TINY), balanced)
    return best, x_best, srch


def _phase2(s: Sorted, x0: torch.Tensor, low: float, p: DualAscent.Params) -> _Search:
    """Infeasible rows: balance how many of the strongest users fit at ``low`` on each budget."""
    srch = _Search(x0, p.step_size)
    for _ in range(p.iterations):
        idx = srch.live()
        if idx.numel() == 0:
            break
        ss = _take(s, idx)
        bw, pw = per_bit(ss, srch.x[idx])
        diff = strongest_count(pw, low, ss) - strongest_count(bw, low, ss)
        srch.advance(idx, diff, diff.abs() <= 1e-9)
    return srch


class DualAscent:
    """Projected dual subgradient ascent with primal recovery and a duality-gap stop."""

    class Params(PluginParams):
        iterations: int = Field(200, ge=1, le=100_000, description="cap on dual iterations")
        gap_tol: float = Field(
            1e-6, gt=0, le=0.1, description="relative duality gap (and slack residual) to stop at"
        )
        step_size: float = Field(1.0, gt=0, le=100, description="first step on ln(lam_P/lam_B)")

    def __init__(
        self, params: DualAscent.Params | None = None, ctx: BuildContext | None = None
    ) -> None:
        self.params = params or self.Params()

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation` (SI units)."""
        return self.solve(gain_hz_per_w, active, budget)[0]

    def solve(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> tuple[Allocation, DualInfo]:
        """:meth:`allocate` plus the :class:`DualInfo` diagnostics."""
        prob = normalize(gain_hz_per_w, active, budget)
        n_rows, k = prob.a.shape
        t, smax, cap = prob.rate_min, prob.slack_max, prob.cap
        reach = prob.actf * (torch.log2(1.0 + prob.a) >= 1e-6 * t).to(prob.a.dtype)
        s = sort_users(prob.a, reach)
        if k == 0 or n_rows == 0:
            z, zn = prob.a, torch.zeros(n_rows, dtype=prob.a.dtype, device=prob.a.device)
            info = DualInfo(zn, torch.ones_like(zn, dtype=torch.bool), zn, zn, zn, z, zn)
            return finish(prob, z, z, z, z, torch.ones(n_rows, dtype=torch.bool)), info
        p = self.params
        n = s.n
        free = torch.zeros_like(s.a)
        free[:, 0] = 1.0
        free = free * s.reach
        priced = s.reach - free

        st = _phase0(s, t, cap, p)
        lb, ub, x_best, iters = st.lb, st.ub, st.x_best, st.search.iters.clone()
        zero_slack = torch.isfinite(lb) & ~st.needs_slack
        converged = zero_slack & (ub - lb <= p.gap_tol * lb.abs()) | (n == 0)
        needs_slack = ~zero_slack & (n > 0)
        gap = torch.where(zero_slack, (ub - lb) / lb.clamp_min(TINY), torch.full_like(n, math.inf))
        sigma = torch.zeros_like(n)
        if bool(needs_slack.any()):
            idx = needs_slack.nonzero().squeeze(1)
            sig, xb, srch = _phase1(_take(s, idx), st.search.x[idx], t, smax, cap, p)
            converged[idx] = ~srch.stalled & srch.done
            iters[idx] += srch.iters
            sigma[idx], x_best[idx] = sig, xb
        fits = sigma <= smax * n * (1.0 + 1e-12)
        lv = ~fits & needs_slack
        if bool(lv.any()):
            idx = lv.nonzero().squeeze(1)
            srch = _phase2(_take(s, idx), x_best[idx], t - smax, p)
            iters[idx] += srch.iters
            x_best[idx] = srch.x

        # ---- primal recovery at the best prices ---------------------------------------------
        bw, pw = per_bit(s, x_best)
        slack_k = chain_slack(torch.where(fits, sigma, torch.zeros_like(sigma)), smax, s)
        targets = (t - slack_k) * s.reach
        targets = torch.where(zero_slack.unsqueeze(1), t * s.reach, targets)
        targets = torch.where(lv.unsqueeze(1), least_violating(bw, pw, t - smax, cap, s), targets)
        b, pp = targets * bw, targets * pw
        # The strongest user takes both remainders (its own target included).
        b_rest = (1.0 - (b * (1.0 - free)).sum(1, keepdim=True)).clamp_min(0.0)
        p_rest = (1.0 - (pp * (1.0 - free)).sum(1, keepdim=True)).clamp_min(0.0)
        b = torch.where(free > 0, b_rest, b)
        pp = torch.where(free > 0, p_rest, pp)
        b = b / b.sum(1, keepdim=True).clamp_min(1.0)
        pp = pp / pp.sum(1, keepdim=True).clamp_min(1.0)
        phys = rate(b, pp, s.a)
        r = cap_rates(phys, cap)
        trimmed = r < phys
        if bool(trimmed.any()):
            pp = torch.where(trimmed, power_for_rate(b, r, s.a), pp)
            r = torch.minimum(r, rate(b, pp, s.a))
        u = s.unsort
        b, pp, r = u(b), u(pp), u(r)
        slack, feasible = slack_and_feasible(r, prob)

        # ---- final projected prices (reported) ---------------------------------------------
        theta = torch.exp(x_best)
        cost = bw + theta.unsqueeze(1) * pw
        eta = (ub > cap * (1.0 - 1e-12)).to(n.dtype) * zero_slack.to(n.dtype)
        lam_b = (1.0 - eta) / cost[:, 0].clamp_min(TINY)
        nu = u(((lam_b.unsqueeze(1) * cost - (1.0 - eta).unsqueeze(1)) * priced).clamp_min(0.0))
        info = DualInfo(iters, converged, gap, lam_b, lam_b * theta, nu, eta)
        return finish(prob, b, pp, slack, r, feasible), info
