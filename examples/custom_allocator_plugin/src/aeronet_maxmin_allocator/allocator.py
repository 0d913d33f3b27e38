"""A max-min fair allocator for problem P2: equal bandwidth, channel-inversion power.

Every active user of a cell gets the same band ``b = B_max / n`` and the power that gives all of
them the same rate ``r``. With ``R_k = b log2(1 + p_k a_k / b)`` equal for all k and
``sum_k p_k = P_max``, the power is ``p_k = P_max (1/a_k) / sum_j (1/a_j)`` and

    r = b log2(1 + P_max / (b sum_j 1/a_j)),

the largest common rate with equal bands. If ``n r`` exceeds the fronthaul ``C_f`` the common
rate is lowered to ``C_f / n`` and the power scaled down to what that rate needs. A user short
of ``R_min`` takes slack up to ``R_min / 10``; a cell whose common rate stays below
``0.9 R_min`` is infeasible (max-min fairness: one hopeless user drags the whole cell down).
"""

from __future__ import annotations

import math

import torch
from pydantic import Field

from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams


class MaxMinAllocator:
    """Equal band, equal rate: the max-min fair point with equal bandwidth shares."""

    class Params(PluginParams):
        rate_tolerance: float = Field(
            1e-6, ge=0, le=1e-2, description="relative slack on the QoS test (rounding) []"
        )

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` ``a_k`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation`.

        Every operation is a batched tensor operation over the N cells (rows): no loop.
        """
        act = active.to(gain_hz_per_w.dtype)
        tiny = torch.finfo(gain_hz_per_w.dtype).tiny
        n = act.sum(-1, keepdim=True).clamp(min=1)  # (N,1) active users per cell (>= 1)
        share = budget.bandwidth_hz / n  # (N,1) each active user's band [Hz]
        inv = torch.where(active, 1.0 / gain_hz_per_w, torch.zeros_like(gain_hz_per_w))
        inv_sum = inv.sum(-1, keepdim=True).clamp(min=tiny)
        # Common rate with the whole power budget, then capped by the fronthaul share.
        snr_all = budget.power_w / (share * inv_sum)
        r = torch.minimum(share * torch.log2(1 + snr_all), budget.fronthaul_bps / n)
        # The power rate r needs: the SNR 2^(r/b) - 1 instead of snr_all (never more).
        snr = torch.expm1(r * (math.log(2.0) / share))
        power = budget.power_w * inv / inv_sum * (snr / snr_all).clamp(max=1.0)
        bandwidth = share * act
        rate = bandwidth * torch.log2(1 + power * gain_hz_per_w / share)
        rate = torch.minimum(rate, budget.fronthaul_bps / n)  # rounding only
        slack = (budget.rate_min_bps - rate).clamp(0.0, budget.slack_max_bps) * act
        need = (budget.rate_min_bps - slack) * (1 - self.params.rate_tolerance)
        feasible = ((rate >= need) | ~active).all(-1)
        return Allocation(bandwidth, power, slack, rate, feasible)
