"""``proportional_fair``: maximise ``sum_k log R_k`` under the constraints of P2 (beyond the paper).

Constraints as in P2: QoS ``R_k >= R_min - s_k`` with the least total slack first (the slack and
the infeasible-slot rule are those of ``exact``), ``sum b <= B``, ``sum p <= P``, delivered
``sum R <= C_f``. Where slack is needed the QoS targets use up the resources (or the
fronthaul), so the slot's allocation *is* the exact one; proportional fairness only changes the
slots whose QoS fits with room to spare. There (normalised units, users sorted by gain):

* KKT. With prices ``(lam_B, lam_P)`` and ``theta = lam_P / lam_B`` every user's SNR is again
  ``h(gamma_k) = a_k / theta``, so a bit costs ``c_k = beta_k + theta pi_k`` band-equivalents
  (``beta, pi``: bandwidth and power per bit, ``c_k`` increasing along the gain order). The
  stationarity ``1/r_k = lam_B c_k + eta - nu_k`` gives ``r_k = max(R_min, M / (c_k + omega))``
  with ``M = 1/lam_B`` and ``omega = eta / lam_B`` (``eta`` the fronthaul price). Without a
  binding fronthaul (``omega = 0``) this is the Eisenberg-Gale/Fisher market: every user not at
  its QoS rate spends the same budget ``M``.
* Inner problem, at a fixed ``theta``: the wealth ``sum_k c_k r_k = 1 + theta`` (both budgets
  spent) fixes ``M`` in closed form (``M = min_j (1 + theta - R_min sum_{k>=j} c_k) /
  sum_{k<j} c_k / (c_k + omega)``: the users at QoS are a suffix); if the rates then exceed
  ``C_f``, an Illinois search on ``ln omega`` makes ``sum r = C_f``.
* Outer problem: ``theta`` such that bandwidth and power usage are equal (both 1), an Illinois
  search on ``ln theta`` (``search_iters``) with a final exact secant step.
* If no ``omega`` brings the rates down to ``C_f``, equal rates ``C_f / K`` are affordable at
  that price with resources to spare; they are the optimum of ``sum log r`` under ``sum r <=
  C_f`` alone, so the inner problem returns them (and the outer search then finds a price at
  which they fit both budgets, if there is one).

The budgets are then met exactly (QoS users keep their rate; rounding is taken from the others).
Tolerance: ``sum log R`` within ~1e-9 of cvxpy/Clarabel (tests check 1e-6 absolute on small
instances). Float64 inside, the caller's dtype outside.
"""

from __future__ import annotations

import torch
from pydantic import Field

from aeronet.allocation.common import TINY, cap_rates, finish, normalize, rate
from aeronet.allocation.exact import price_costs, root_search, solve_fast
from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams


def _market_rates(
    ct: torch.Tensor, wealth: torch.Tensor, t: float, actf: torch.Tensor, omega: torch.Tensor
) -> torch.Tensor:
    """``r_k = max(t, M / (c_k + omega))`` with ``sum_k c_k r_k = wealth`` (closed form in ``M``)."""
    denom = (ct + omega.unsqueeze(1)).clamp_min(TINY)  # inactive users have ct = 0
    q = ct / denom * actf
    tau = t * ct * actf
    cum_q = q.cumsum(1)
    rest = tau.sum(1, keepdim=True) - tau.cumsum(1)  # QoS spend of users after the first j
    m = ((wealth.unsqueeze(1) - rest) / cum_q.clamp_min(TINY)).masked_fill(cum_q <= 0, float("inf"))
    m = m.amin(1, keepdim=True)
    return torch.maximum(torch.full_like(ct, t), m / denom).clamp(max=1e250) * actf


def _pf_rates(
    c: torch.Tensor, u: torch.Tensor, t: float, cap: float, actf: torch.Tensor, iters: int
) -> torch.Tensor:
    """PF rates ``(N, K)`` at the price ``theta = e^{-u}`` for per-bit costs ``c (2, N, K)``."""
    theta = torch.exp(-u)
    ct = c[0] + theta.unsqueeze(1) * c[1]
    wealth = 1.0 + theta
    r = _market_rates(ct, wealth, t, actf, torch.zeros_like(u))
    over = r.sum(1) > cap
    if not bool(over.any()):
        return r
    idx = over.nonzero().squeeze(1)
    cts, ws, af = ct.index_select(0, idx), wealth.index_select(0, idx), actf.index_select(0, idx)
    scale = (cts * af).sum(1) / af.sum(1).clamp_min(1.0)

    def excess(z: torch.Tensor, _accurate: bool) -> tuple[torch.Tensor, torch.Tensor]:
        rr = _market_rates(cts, ws, t, af, scale * torch.exp(z.clamp(-60.0, 60.0)))
        return torch.asinh((cap - rr.sum(1)) / cap), rr.unsqueeze(0)

    _, rr = root_search(excess, torch.zeros_like(scale), 3.0, iters)
    rr = rr[0]
    # No omega brings the spend-everything rates down to C_f: equal rates C_f/K are affordable
    # with resources to spare, and they are the optimum of sum log r under sum r <= C_f.
    level = (cap / af.sum(1).clamp_min(1.0)).unsqueeze(1) * af
    rr = torch.where((rr.sum(1) > cap * (1.0 + 1e-12)).unsqueeze(1), level, rr)
    return r.index_copy(0, idx, rr)


class ProportionalFair:
    """Proportional-fair allocation under P2's constraints; see the module docstring."""

    class Params(PluginParams):
        search_iters: int = Field(12, ge=4, le=200, description="Illinois steps per price search")

    def __init__(
        self, params: ProportionalFair.Params | None = None, ctx: BuildContext | None = None
    ) -> None:
        self.params = params or self.Params()

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation` (SI units)."""
        prob = normalize(gain_hz_per_w, active, budget)
        if prob.a.shape[1] == 0:  # no users at all
            z = prob.a
            return finish(prob, z, z, z, z, torch.ones(z.shape[0], dtype=torch.bool))
        sol = solve_fast(prob, search_iters=self.params.search_iters)  # (in C where it runs)
        s, t, cap, iters = sol.s, prob.rate_min, prob.cap, self.params.search_iters
        b, p = sol.b, sol.p
        # Rows whose QoS fits with room to spare (no slack of any kind, two or more users).
        free = (sol.level == 0) & (s.n * t < cap) & (s.n > 1)
        if bool(free.any()):
            idx = free.nonzero().squeeze(1)
            ss = s.take(idx)

            def balance(u: torch.Tensor, accurate: bool) -> tuple[torch.Tensor, torch.Tensor]:
                c = price_costs(ss, u, ss.actf, accurate)
                r = _pf_rates(c, u, t, cap, ss.actf, iters)
                use = (r.unsqueeze(0) * c).sum(-1)
                return torch.asinh(use[1] - use[0]), torch.cat([c, r.unsqueeze(0)])

            _, cr = root_search(balance, torch.zeros_like(ss.n), 3.0, iters)
            c, r = cr[:2], cr[2]
            bb, pp = _exact_budgets(r, c, t, ss.actf)
            b, p = b.index_copy(0, idx, bb), p.index_copy(0, idx, pp)
        phys = rate(b, p, s.a) * s.actf
        r = cap_rates(phys, cap)
        return finish(
            prob, s.unsort(b), s.unsort(p), s.unsort(sol.slack), s.unsort(r), sol.level < 2
        )


def _exact_budgets(
    r: torch.Tensor, c: torch.Tensor, t: float, actf: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resources ``r * c`` trimmed to the budgets by scaling only users above their QoS rate."""
    bp = r.unsqueeze(0) * c
    above = (r > t * (1.0 + 1e-12)).to(r.dtype).unsqueeze(0) * actf
    fixed = (bp * (1.0 - above)).sum(-1, keepdim=True)
    flex = (bp * above).sum(-1, keepdim=True)
    shrink = ((1.0 - fixed) / flex.clamp_min(TINY)).clamp(0.0, 1.0)
    shrink = torch.where(fixed + flex > 1.0, shrink, torch.ones_like(shrink))
    bp = bp * (1.0 - above) + bp * above * shrink
    bp = bp / bp.sum(-1, keepdim=True).clamp_min(1.0)
    return bp[0], bp[1]
