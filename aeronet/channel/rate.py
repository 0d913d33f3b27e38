"""Shannon rate of eq. (6) and the allocator's per-user gain ``a_k`` (SPEC sections 3, 4).

``R_k = b_k log2(1 + a_k p_k / b_k)`` with ``a_k = beta_k |g_k|^2 / N0`` [Hz/W]: the rate is
jointly concave and homogeneous of degree 1 in ``(b_k, p_k)``. At ``b_k = 0`` the rate is 0
(its limit), computed without a 0/0.

The CSI modes (SPEC section 4) are applied here and nowhere else: :func:`gain_hz_per_w` is the
gain the allocator plans with, :func:`delivered_rate_bps` what the user then receives and
:func:`outage` the users the plan served but the channel did not.

The one rate function: the simulator's gain (:func:`gain_hz_per_w`), every allocator
(:mod:`aeronet.allocation.common` re-exports :func:`rate_bps` as ``rate``, used in normalised
units, which the formula does not care about) and the tests all use these two functions.
"""

from __future__ import annotations

import math

import torch

from aeronet.interfaces import CSI_MODES, CsiMode

_LN2 = math.log(2.0)
#: Bandwidths below this are divided as if they were this (b = 0 gives rate 0, not 0/0).
_B_TINY = 1e-300
#: Above any finite log1p (float64: 710): only an infinite ``a p / b`` is clamped (so ``0 * log`` stays 0).
_LOG_MAX = 1e4


def rate_bps(
    bandwidth_hz: torch.Tensor, power_w: torch.Tensor, gain_hz_per_w: torch.Tensor
) -> torch.Tensor:
    """``b log2(1 + a p / b)`` [bit/s] elementwise (broadcasting); 0 where ``b = 0``, no NaN.

    Any consistent units (SI, or the allocators' normalised ones). Hot in the allocators'
    loops, so three elementwise passes and no ``where``: the division uses
    ``max(b, 1e-300)`` and an infinite quotient is clamped, so ``b = 0`` gives exactly 0 (and a
    finite gradient). ``b < 0`` is not a bandwidth (the result is then not a rate).

    Args:
        bandwidth_hz: ``b >= 0`` [Hz].
        power_w: ``p >= 0`` [W].
        gain_hz_per_w: ``a = beta |g|^2 / N0`` [Hz/W].
    """
    b = torch.as_tensor(bandwidth_hz)
    q = gain_hz_per_w * power_w / b.clamp_min(_B_TINY)
    return b * torch.log1p(q).clamp_max(_LOG_MAX) / _LN2


def _check_csi(csi: str) -> None:
    if csi not in CSI_MODES:
        raise ValueError(f"csi must be one of {', '.join(CSI_MODES)}, got {csi!r}")


def gain_hz_per_w(
    pathloss_gain: torch.Tensor,
    fading_power: torch.Tensor,
    noise_psd_w_per_hz: float,
    csi: CsiMode = "mean",
) -> torch.Tensor:
    """The allocator's (planning) gain ``a_k = beta_k |g|^2 / N0`` [Hz/W].

    ``csi="instantaneous"``: the slot's ``|g_k|^2``; ``"mean"`` and ``"statistical"``: its mean
    ``g-bar = E|g|^2 = 1`` (the paper's P2). With ``"statistical"`` the user then receives
    :func:`delivered_rate_bps`. The one place a CSI mode (:data:`aeronet.interfaces.CSI_MODES`)
    is applied, with :func:`delivered_rate_bps`: the simulator, the planners' look-ahead and the
    studies all get the allocator's gain from here.

    Args:
        pathloss_gain: ``beta_k``, any shape.
        fading_power: ``|g_k|^2``, same shape (ignored for ``csi="mean"``).
        noise_psd_w_per_hz: ``N0`` [W/Hz] (-170 dBm/Hz = 1e-20 W/Hz).
    """
    if noise_psd_w_per_hz <= 0:
        raise ValueError(f"noise_psd_w_per_hz must be > 0, got {noise_psd_w_per_hz}")
    _check_csi(csi)
    if csi in ("mean", "statistical"):
        return pathloss_gain / noise_psd_w_per_hz
    return pathloss_gain * fading_power / noise_psd_w_per_hz


def delivered_rate_bps(
    planned_rate_bps: torch.Tensor,
    bandwidth_hz: torch.Tensor,
    power_w: torch.Tensor,
    pathloss_gain: torch.Tensor,
    fading_power: torch.Tensor,
    noise_psd_w_per_hz: float,
    csi: CsiMode,
) -> torch.Tensor:
    """What the user receives of the allocator's ``planned_rate_bps`` [bit/s] (same shapes).

    ``mean`` and ``instantaneous``: the plan is delivered (the allocator saw the channel the
    rate is computed on). ``statistical``: the plan was made on ``g-bar`` and the slot's channel
    carries ``min(planned, b log2(1 + p beta |g|^2 / (b N0)))`` (SPEC section 4).
    """
    _check_csi(csi)
    if csi != "statistical":
        return planned_rate_bps
    true_gain = pathloss_gain * fading_power / noise_psd_w_per_hz
    carried = rate_bps(bandwidth_hz, power_w, true_gain).to(planned_rate_bps.dtype)
    return torch.minimum(planned_rate_bps, carried)


def outage(
    planned_rate_bps: torch.Tensor,
    delivered_rate_bps: torch.Tensor,
    slack_bps: torch.Tensor,
    served: torch.Tensor,
    rate_min_bps: float,
    rel_tol: float = 1e-4,
) -> torch.Tensor:
    """Bool, same shape: a served user whose plan met its QoS target ``R_min - s_k`` but whose
    delivered rate misses it (with ``s_k = 0``: delivered < R_min although the plan met it).

    ``rel_tol`` is the tolerance of the QoS test everywhere (``R >= target (1 - 1e-4)``). Only
    ``statistical`` CSI can give an outage (elsewhere delivered = planned).
    """
    target = (rate_min_bps - slack_bps) * (1.0 - rel_tol)
    return served & (planned_rate_bps >= target) & (delivered_rate_bps < target)
