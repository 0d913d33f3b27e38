"""``dual_ascent``: Lagrangian dual (sub)gradient ascent, the paper's benchmark (Yan et al.,
IEEE TWC 2024), batched.

Lagrangian of P2 (normalised units of :mod:`aeronet.allocation.common`, QoS as
``R_k >= R_min``; slack is read off the result, see below):

``L = sum_k w_k R_k(b_k, p_k) - lam_B (sum b - 1) - lam_P (sum p - 1) - sum_k nu_k R_min + eta C_f``
with ``w_k = 1 + nu_k - eta``. Each iteration

1. power by water-filling for the current bandwidth:
   ``p_k = b_k [w_k / (lam_P ln 2) - 1/a_k]^+`` (maximises ``w_k R_k - lam_P p_k``);
2. bandwidth by the Lambert-W solution of ``d/db (w_k R_k - lam_B b_k) = 0`` for that power:
   ``b_k = a_k p_k u_k / (1 - u_k)``, ``u_k = -W0(-exp(-(1 + lam_B ln 2 / w_k)))``;
   users with ``w_k <= 0`` get nothing;
3. projected subgradient steps, each normalised by its constraint's scale:
   ``lam_B += alpha_t lam_B0 (sum b - 1)``, ``lam_P += alpha_t lam_P0 (sum p - 1)``,
   ``nu_k += alpha_t c_k (R_min - R_k) / R_min``, ``eta += alpha_t (sum R - C_f) / C_f``, all kept
   ``>= 0`` (the prices at ``>= 1e-6`` of their start), with ``alpha_t = step_size / sqrt(t)``.
   ``lam_B0, lam_P0`` (the start) are the mean marginal rates per unit bandwidth and power of
   the equal split, and ``c_k = 1 + lam_P0 ln2 / a_k`` (about what a bit costs user ``k`` in
   power) lets a weak user's QoS price grow as fast as it has to.

Because rate is homogeneous of degree 1 the per-user subproblem has no interior optimum at
fixed prices; the alternating updates keep the iterates finite (the water-filling sees
``b >= 1e-4 B/K`` so a user that lost its band can come back) but they oscillate around the
budgets. Primal recovery is the last iterate or the running average of the second half of the
iterates (``recovery``). The point is then scaled onto the budgets (``b`` and ``p`` each to
exactly ``B`` and ``P``: an optimum spends both, and scaling both up or down is feasible),
delivered rates are capped at ``C_f`` (trimmed from the top), and the slack and ``feasible``
are computed honestly from those rates: ``s = min(R_min/10, [R_min - R]^+)``.
Defaults: 200 iterations, ``step_size = 0.5``, ``recovery = "average"``; a plain, untuned
setting. On the paper's channels this leaves the weakest users of most slots at 0.6-0.95
``R_min`` (so those slots come out infeasible) and gives the strong users more than the exact
optimum does; at ``C_f = 200`` Mbps the fronthaul price adds to the oscillation.
Float64 inside, the caller's dtype outside.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import Field

from aeronet.allocation.common import (
    LN2,
    TINY,
    cap_rates,
    finish,
    normalize,
    rate,
    slack_and_feasible,
)
from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams

_E = math.e


def lambertw0(x: torch.Tensor, iters: int = 3) -> torch.Tensor:
    """Principal branch ``W0(x)`` for ``x >= -1/e`` (clamped there), batched, relative error ~1e-12.

    Initial guess: the branch-point series ``-1 + q - q^2/3 + 11 q^3/72`` (``q = sqrt(2(ex+1))``)
    for ``x < -0.25``, Winitzki's ``ln(1+x)(1 - ln(1+ln(1+x))/(2+ln(1+x)))`` above; then Halley.
    """
    x = x.clamp(-1.0 / _E, 1e250)
    q = torch.sqrt((2.0 * (_E * x + 1.0)).clamp_min(0.0))
    w_branch = -1.0 + q - q * q / 3.0 + 11.0 / 72.0 * q * q * q
    l1 = torch.log1p(x.clamp_min(-0.25))
    w_win = l1 * (1.0 - torch.log1p(l1) / (2.0 + l1))
    near = (x < -0.25).to(x.dtype)
    w = w_win + near * (w_branch - w_win)
    for _ in range(iters):
        ew = torch.exp(w)
        f = w * ew - x
        wp1 = (w + 1.0).clamp_min(1e-12)
        denom = ew * wp1 - (w + 2.0) * f / (2.0 * wp1)
        step = f / torch.where(denom.abs() < TINY, torch.full_like(denom, TINY), denom)
        w = (w - step).clamp_min(-1.0)
    return w


class DualAscent:
    """Dual subgradient ascent with alternating water-filling / Lambert-W primal updates."""

    class Params(PluginParams):
        iterations: int = Field(200, ge=1, le=100_000, description="dual iterations")
        step_size: float = Field(0.5, gt=0, le=100, description="alpha_0 of alpha_t = a0/sqrt(t)")
        recovery: Literal["last", "average"] = "average"

    def __init__(
        self, params: DualAscent.Params | None = None, ctx: BuildContext | None = None
    ) -> None:
        self.params = params or self.Params()

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation` (SI units)."""
        prob = normalize(gain_hz_per_w, active, budget)
        a, actf = prob.a, prob.actf
        t_min, cap = max(prob.rate_min, 1e-12), max(prob.cap, 1e-12)
        n = prob.n_act.clamp_min(1.0).unsqueeze(1)
        inv_a = (1.0 / a.clamp_min(TINY)).clamp(max=1e300)
        b = actf / n
        p = actf / n
        # Start prices: mean marginal rate per unit band / power of the equal split.
        snr = a * p / b.clamp_min(TINY)
        d_b = (torch.log1p(snr) - snr / (1.0 + snr)) / LN2
        d_p = a / ((1.0 + snr) * LN2)
        lam_b0 = ((d_b * actf).sum(1, keepdim=True) / n).clamp_min(1e-12)
        lam_p0 = ((d_p * actf).sum(1, keepdim=True) / n).clamp_min(1e-12)
        lam_b, lam_p = lam_b0.clone(), lam_p0.clone()
        nu = torch.zeros_like(a)
        # A QoS price is worth about the power a bit costs that user, lam_P ln2 / a_k: scale
        # each nu_k's steps by it so weak users' multipliers can grow as fast as they need.
        nu_scale = (1.0 + lam_p0 * LN2 * inv_a).clamp(max=1e6) * actf
        eta = torch.zeros_like(lam_b)
        b_floor = 1e-4 / n
        b_avg, p_avg = torch.zeros_like(b), torch.zeros_like(p)
        burn = self.params.iterations // 2
        for it in range(1, self.params.iterations + 1):
            w = (1.0 + nu - eta) * actf
            on = (w > 0).to(a.dtype)
            wp = w.clamp_min(TINY)
            p = torch.maximum(b, b_floor) * (wp / (lam_p * LN2) - inv_a).clamp(0.0, 1e6) * on
            x = -torch.exp(-(1.0 + lam_b * LN2 / wp))
            u = -lambertw0(x, iters=2)
            b = (a * p * u / (1.0 - u).clamp_min(1e-300)).clamp(max=1e6) * on
            r = rate(b, p, a) * actf
            alpha = self.params.step_size / it**0.5
            lam_b = (lam_b + alpha * lam_b0 * (b.sum(1, keepdim=True) - 1.0)).clamp_min(
                1e-6 * lam_b0
            )
            lam_p = (lam_p + alpha * lam_p0 * (p.sum(1, keepdim=True) - 1.0)).clamp_min(
                1e-6 * lam_p0
            )
            nu = (nu + alpha * nu_scale * (prob.rate_min - r) / t_min).clamp_min(0.0)
            eta = (eta + alpha * (r.sum(1, keepdim=True) - cap) / cap).clamp_min(0.0)
            if it > burn:  # ergodic average of the second half of the iterates
                b_avg += (b - b_avg) / (it - burn)
                p_avg += (p - p_avg) / (it - burn)
        if self.params.recovery == "average":
            b, p = b_avg, p_avg
        # Onto the budgets: an optimal point uses all of both, so scale each to its budget.
        b = torch.where(
            b.sum(1, keepdim=True) > 0, b / b.sum(1, keepdim=True).clamp_min(TINY), actf / n
        )
        p = torch.where(
            p.sum(1, keepdim=True) > 0, p / p.sum(1, keepdim=True).clamp_min(TINY), actf / n
        )
        r = cap_rates(rate(b, p, a) * actf, prob.cap)
        slack, feasible = slack_and_feasible(r, prob)
        return finish(prob, b, p, slack, r, feasible)
