"""Building blocks of ``dual_ascent``: batched Lambert W and the Lambert-W bandwidth step, the
gain-sorted view, per-bit costs at a price ratio, the weakest-first slack chain and the
least-violating targets (normalised units of :mod:`aeronet.allocation.common`; ``(N, K)``
tensors, users sorted strongest first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from aeronet.allocation.common import TINY, costs_log

_E = math.e


def lambertw0(x: torch.Tensor, iters: int = 4) -> torch.Tensor:
    """Principal branch ``W0(x)`` of ``w e^w = x`` for ``x >= -1/e`` (clamped there), float64.

    Initial guess: the branch-point series ``-1 + q - q^2/3 + 11 q^3/72`` (``q = sqrt(2(ex+1))``)
    below ``x = -0.25``, Winitzki's ``l (1 - ln(1+l)/(2+l))`` with ``l = ln(1+x)`` above (both
    within a few per cent); then Halley steps (cubic), relative error ~1e-15 with 4 steps on
    ``[-1/e, 1e250]``. ``W0(-1/e) = -1``, ``W0(0) = 0``; finite everywhere.
    """
    x = torch.nan_to_num(x.to(torch.float64), nan=0.0, posinf=1e250).clamp(-1.0 / _E, 1e250)
    q = torch.sqrt((2.0 * (_E * x + 1.0)).clamp_min(0.0))
    w_branch = -1.0 + q - q * q / 3.0 + 11.0 / 72.0 * q * q * q
    l1 = torch.log1p(x.clamp_min(-0.25))
    w_win = l1 * (1.0 - torch.log1p(l1) / (2.0 + l1))
    w = torch.where(x < -0.25, w_branch, w_win)
    for _ in range(iters):
        ew = torch.exp(w)
        f = w * ew - x
        wp1 = w + 1.0
        # Halley: w -= f / (e^w (w+1) - (w+2) f / (2 (w+1))); at the branch point f = 0.
        denom = ew * wp1 - (w + 2.0) * f / (2.0 * wp1.clamp_min(1e-150))
        step = torch.where(denom.abs() > TINY, f / denom, torch.zeros_like(f))
        w = (w - step).clamp_min(-1.0)
    return w


def snr_at_bandwidth_price(kappa: torch.Tensor) -> torch.Tensor:
    """Lambert-W bandwidth update: the SNR ``gamma`` where a user's marginal rate per unit
    bandwidth, ``ln(1+gamma) - gamma/(1+gamma)`` nats, equals ``kappa = lam_B ln2 / w``.

    With ``y = 1/(1+gamma)``: ``y - ln y = 1 + kappa``, so ``-y = W0(-exp(-1-kappa))`` and
    ``gamma = -1/W0(-exp(-1-kappa)) - 1``. (Given the power ``p`` the update is then
    ``b = a p / gamma``.) ``kappa`` is clamped to ``[0, 700]``.
    """
    k = kappa.clamp(0.0, 700.0)
    w = lambertw0(-torch.exp(-1.0 - k))
    return (-1.0 / w.clamp(max=-1e-300) - 1.0).clamp_min(0.0)


@dataclass
class Sorted:
    """The problem in gain-sorted coordinates: strongest first, inactive (and unreachable) last."""

    a: torch.Tensor  # (N, K) a_bar, descending
    lna: torch.Tensor  # (N, K)
    inv_a: torch.Tensor  # (N, K)
    reach: torch.Tensor  # (N, K) float 0/1: active users that can be served at all
    n: torch.Tensor  # (N,) number of reachable users
    order: torch.Tensor  # (N, K) int64 sorted position -> user

    def unsort(self, x: torch.Tensor) -> torch.Tensor:
        return torch.empty_like(x).scatter_(1, self.order, x)


def sort_users(a: torch.Tensor, reach: torch.Tensor) -> Sorted:
    key = torch.where(reach > 0, a, torch.full_like(a, -1.0))
    order = key.sort(dim=1, descending=True, stable=True).indices
    a_s = a.gather(1, order)
    r_s = reach.gather(1, order)
    lna = torch.log(a_s.clamp_min(1e-300)).clamp_min(-1e3)
    inv_a = (1.0 / a_s.clamp_min(1e-300)).clamp(max=1e300)
    return Sorted(a_s, lna, inv_a, r_s, r_s.sum(1), order)


def per_bit(s: Sorted, log_theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-bit bandwidth and power ``(N, K)`` of each user's cheapest SNR at the price ratio
    ``theta = lam_P / lam_B``: the SNR where the water-filling step and the Lambert-W step agree,
    ``h(gamma) = a / theta`` (:func:`aeronet.allocation.common.costs_log`). Zero off ``reach``."""
    v = s.lna - log_theta.unsqueeze(1)
    bw, pw = costs_log(v, s.inv_a, accurate=True)
    return bw * s.reach, pw * s.reach


def chain_slack(total: torch.Tensor, smax: float, s: Sorted) -> torch.Tensor:
    """Per-user slack when ``total (N,)`` is spread weakest-first, at most ``smax`` each."""
    pos = torch.arange(s.a.shape[1], dtype=s.a.dtype, device=s.a.device).unsqueeze(0)
    rank_from_weak = (s.n.unsqueeze(1) - 1.0 - pos).clamp_min(0.0)
    return (total.unsqueeze(1) - smax * rank_from_weak).clamp(0.0, smax) * s.reach


def least_chain_slack(c: torch.Tensor, t: float, smax: float, s: Sorted) -> torch.Tensor:
    """Least total weakest-first slack ``sigma (N,)`` with ``sum_k (t - s_k) c_k <= 1``.

    ``c (N, K)``: per-bit use of one resource (sorted coordinates, zero off ``reach``). The use
    is piecewise linear in ``sigma`` with a kink at every multiple of ``smax`` (one more user
    fully slacked), so the root is read off the weakest-first cumulative sums in closed form.
    Past ``n smax`` (every user at full slack) the map continues linearly, so the result stays
    monotone and finite: ``> n smax`` means the resource cannot fit even with full slack.
    """
    k = c.shape[1]
    need = t * c.sum(1) - 1.0  # excess use at zero slack
    cw = c.flip(1)  # weakest first; unreachable users (c = 0) lead
    saved = smax * cw.cumsum(1)  # saving once all users up to this one are fully slacked
    j = torch.arange(k, device=c.device).unsqueeze(0)
    first = (k - s.n).to(torch.int64).unsqueeze(1)  # index of the weakest reachable user
    real = j >= first
    m = ((saved < need.unsqueeze(1)) & real).sum(1, keepdim=True)  # users fully slacked
    jm = (first + m).clamp(max=k - 1)
    before = torch.where(
        m > 0, saved.gather(1, (jm - 1).clamp_min(0)), torch.zeros_like(need).unsqueeze(1)
    )
    cm = cw.gather(1, jm).clamp_min(TINY)
    inside = m.squeeze(1).to(c.dtype) * smax + ((need.unsqueeze(1) - before) / cm).squeeze(1)
    full = s.n * smax + (need - saved[:, -1]) / c.sum(1).clamp_min(TINY)
    sigma = torch.where(m.squeeze(1).to(c.dtype) >= s.n, full, inside)
    return torch.where(need <= 0, torch.zeros_like(need), sigma)


def least_violating(
    bw: torch.Tensor, pw: torch.Tensor, low: float, cap: float, s: Sorted
) -> torch.Tensor:
    """Targets ``(N, K)`` of a slot that cannot give everyone ``low = 0.9 R_min``, at the given
    per-bit costs: the strongest ``m`` users at ``low`` (the largest ``m`` whose bits fit both
    budgets and the fronthaul), every other reachable user at one common rate, the largest the
    leftovers allow (max-min over the users that cannot be served; SPEC.md section 4)."""
    k = bw.shape[1]
    pos = torch.arange(k, dtype=bw.dtype, device=bw.device).unsqueeze(0)
    fit_b = (low * bw.cumsum(1) <= 1.0) & (s.reach > 0)
    fit_p = (low * pw.cumsum(1) <= 1.0) & (s.reach > 0)
    m = torch.minimum(fit_b.sum(1), fit_p.sum(1)).to(bw.dtype)
    m = torch.minimum(m, torch.floor(torch.full_like(m, cap / max(low, TINY)) * (1.0 + 1e-12)))
    served = (pos < m.unsqueeze(1)).to(bw.dtype) * s.reach
    rest = s.reach - served
    level = torch.minimum(
        (1.0 - low * (served * bw).sum(1)) / (rest * bw).sum(1).clamp_min(TINY),
        (1.0 - low * (served * pw).sum(1)) / (rest * pw).sum(1).clamp_min(TINY),
    )
    level = torch.minimum(level, (cap - m * low) / rest.sum(1).clamp_min(1.0)).clamp(0.0, low)
    return low * served + level.unsqueeze(1) * rest


def strongest_count(c: torch.Tensor, low: float, s: Sorted) -> torch.Tensor:
    """How many of the strongest users fit one resource at rate ``low`` each, fractional
    (``(N,)``; the last one counted by the share of its bits that still fit)."""
    used = low * c.cumsum(1)
    whole = ((used <= 1.0) & (s.reach > 0)).sum(1, keepdim=True)
    j = whole.clamp(max=c.shape[1] - 1)
    before = torch.where(
        whole > 0, used.gather(1, (j - 1).clamp_min(0)), torch.zeros_like(used[:, :1])
    )
    part = ((1.0 - before) / (low * c.gather(1, j)).clamp_min(TINY)).clamp(0.0, 1.0)
    part = torch.where(whole.squeeze(1).to(c.dtype) >= s.n, 0.0, part.squeeze(1))
    return whole.squeeze(1).to(c.dtype) + part
