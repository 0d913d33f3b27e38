"""``equal``: equal bandwidth and equal power over a cell's active users (a naive baseline).

Every active user gets ``B_max / K_active`` and ``P_max / K_active``; its rate is
``b log2(1 + a p / b)``; the delivered rates are capped so their sum is at most ``C_f``
(trimmed from the largest rate down, :func:`~aeronet.allocation.common.cap_rates`). Slack is
honest, ``s_k = min(R_min/10, [R_min - R_k]^+)``, and a row is feasible iff every active user
has ``R_k >= R_min - s_k``. Computed in float64, returned in the input's dtype.
"""

from __future__ import annotations

import torch

from aeronet.allocation.common import cap_rates, finish, normalize, rate, slack_and_feasible
from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams


class EqualAllocator:
    """Equal split of band and power; see the module docstring."""

    class Params(PluginParams):
        """No parameters."""

    def __init__(
        self, params: EqualAllocator.Params | None = None, ctx: BuildContext | None = None
    ) -> None:
        self.params = params or self.Params()

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation` (SI units)."""
        prob = normalize(gain_hz_per_w, active, budget)
        share = prob.actf / prob.n_act.clamp_min(1.0).unsqueeze(1)
        r = cap_rates(rate(share, share, prob.a), prob.cap)
        s, feasible = slack_and_feasible(r, prob)
        return finish(prob, share, share, s, r, feasible)
