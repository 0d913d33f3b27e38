"""Path loss and small-scale fading of the paper (Section II-B, eq. (5); SPEC section 3).

- Large scale: ``beta_k = beta_0 / d_k^alpha`` with the 3-D distance ``d_k = ||q - w_k||``
  (the user's height is taken from ``user_xyz_m``; for ground users this is the paper's
  ``sqrt(||q - w_k||^2 + H^2)``), ``alpha = alpha_los`` or ``alpha_nlos``. ``d`` is clamped to
  ``min_distance_m`` (1 m, the reference distance of ``beta_0``) so the gain stays finite when a
  UAV is right at a user's antenna; at H = 100 m the clamp never binds.
- Small scale: LoS ``g ~ CN(sqrt(kappa/(kappa+1)) e^{j phi}, 1/(kappa+1))`` (Rician, K-factor
  ``kappa``), NLoS ``g ~ CN(0, 1)`` (Rayleigh); ``E|g|^2 = 1`` for both, redrawn every slot.

Only ``|g|^2`` is returned, and ``|mu e^{j phi} + n|^2`` has the same law for every phase ``phi``
(``n`` is circularly symmetric), so the LoS phase is not drawn: ``phi = 0``. Two uniforms per
link and slot (stream ``channel.fading``) make one complex Gaussian ``x + j y``, ``x, y ~
N(0, 1)``, by Box-Muller: ``e = -ln u1 ~ Exp(1)``, ``x = sqrt(2e) cos(2 pi u2)``,
``x^2 + y^2 = 2e``. Then

    NLoS: ``|g|^2 = (x^2 + y^2) / 2 = e``                                   (Exp(1))
    LoS:  ``|g|^2 = (mu + s x)^2 + (s y)^2 = mu^2 + 2 mu s x + 2 s^2 e``,
          ``mu^2 = kappa / (kappa + 1)``, ``s^2 = 1 / (2 (kappa + 1))``       (noncentral chi^2)

so the LoS and NLoS draws of a link are coupled (same ``u1, u2``), which changes nothing: a
link is either one or the other in a slot.
"""

from __future__ import annotations

import math

import torch
from pydantic import Field

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, ChannelSample, PluginParams


class RicianRayleighChannel:
    """``beta_0 / d^alpha`` path loss, Rician (LoS) / Rayleigh (NLoS) block fading per slot.

    Every constant is a ``Params`` field (YAML ``channel.model.params``); the paper's values are
    the defaults. The context is not read.
    """

    #: ``large_scale_gain`` draws nothing from the RNG (candidate worlds may share columns)
    large_scale_draws = False

    class Params(PluginParams):
        beta0_db: float = Field(-50.0, description="channel power gain at 1 m [dB]")
        alpha_los: float = Field(2.2, gt=0, description="LoS path-loss exponent")
        alpha_nlos: float = Field(3.5, gt=0, description="NLoS path-loss exponent")
        kappa_db: float = Field(10.0, description="Rician K-factor of LoS links [dB]")
        min_distance_m: float = Field(
            1.0, gt=0, description="3-D distance clamp [m] (the reference distance of beta_0)"
        )

    stream = "channel.fading"

    def __init__(self, params: Params | None = None, ctx: BuildContext | None = None) -> None:
        self.params = params = params if params is not None else self.Params()
        self.beta0_db = float(params.beta0_db)
        self.alpha_los = float(params.alpha_los)
        self.alpha_nlos = float(params.alpha_nlos)
        self.kappa = 10.0 ** (float(params.kappa_db) / 10.0)
        self._ln_beta0 = self.beta0_db / 10.0 * math.log(10.0)

    def pathloss_gain(self, distance_m: torch.Tensor, los: torch.Tensor) -> torch.Tensor:
        """``beta_0 / max(d, d_min)^alpha``: ``distance_m`` and ``los`` of any common shape."""
        return self._gain_from_squared(distance_m * distance_m, los)

    def _gain_from_squared(self, d2: torch.Tensor, los: torch.Tensor) -> torch.Tensor:
        # beta_0 d^-alpha = exp(ln beta_0 - (alpha / 2) ln d^2): no square root needed.
        ln_d2 = torch.log(d2.clamp(min=self.params.min_distance_m**2))
        step = 0.5 * (self.alpha_los - self.alpha_nlos)
        half_alpha = los.to(d2.dtype).mul_(step).add_(0.5 * self.alpha_nlos)  # in d2's precision
        return torch.exp(self._ln_beta0 - half_alpha * ln_d2)

    def _uniforms(
        self, rng: BatchedRNG, shape: tuple[int, ...], dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Two independent uniforms in (0, 1) per link, ``(E, *shape)`` each.

        float64: two 53-bit draws (indices 0 and 1 of the stream). Otherwise one 64-bit hash
        gives two disjoint 24-bit fields (bits 40-63 and 16-39): half the hashing, and 24 bits
        is all a float32 uniform holds anyway.
        """
        if dtype == torch.float64:
            return (
                rng.uniform(self.stream, shape, dtype, 0),
                rng.uniform(self.stream, shape, dtype, 1),
            )
        u1, u2 = rng.uniform_fields24(self.stream, shape)
        return u1.to(dtype), u2.to(dtype)

    def fading_power(self, los: torch.Tensor, rng: BatchedRNG, dtype: torch.dtype) -> torch.Tensor:
        """``|g|^2 (E, U, K)`` for the LoS mask ``los (E, U, K)``; ``E|g|^2 = 1``."""
        u1, u2 = self._uniforms(rng, tuple(los.shape[1:]), dtype)
        e = -torch.log(u1)  # Exp(1) = (x^2 + y^2) / 2
        x = torch.sqrt(2.0 * e) * torch.cos((2.0 * math.pi) * u2)
        mu = math.sqrt(self.kappa / (self.kappa + 1.0))
        s2 = 0.5 / (self.kappa + 1.0)
        rician = (mu * mu) + (2.0 * mu * math.sqrt(s2)) * x + (2.0 * s2) * e
        # rician * 1 + e * 0 (or the converse) is exact and ~3x cheaper than torch.where here
        on = los.to(dtype)
        return rician.mul_(on).add_(e.mul_(1.0 - on))

    def sample(
        self,
        uav_xyz_m: torch.Tensor,
        user_xyz_m: torch.Tensor,
        los: torch.Tensor,
        rng: BatchedRNG,
    ) -> ChannelSample:
        """Gains of every link: ``uav_xyz_m (E,U,3)``, ``user_xyz_m (E,K,3)`` [m], ``los (E,U,K)``.

        Returns ``pathloss_gain`` ``beta (E,U,K)`` and ``fading_power`` ``|g|^2 (E,U,K)``
        (dimensionless linear power ratios).
        """
        return ChannelSample(
            pathloss_gain=self.large_scale_gain(uav_xyz_m, user_xyz_m, los),
            fading_power=self.fading_power(los, rng, uav_xyz_m.dtype),
        )

    def large_scale_gain(
        self,
        uav_xyz_m: torch.Tensor,
        user_xyz_m: torch.Tensor,
        los: torch.Tensor,
        rng: BatchedRNG | None = None,
    ) -> torch.Tensor:
        """``beta (E,U,K)``, the ``pathloss_gain`` of :meth:`sample`, without the fading draw
        (deterministic: ``rng`` is not used)."""
        # Squared distance component by component on (E,U,K): the same sums, in the same
        # order, as a reduction over a trailing axis of 3, which is slow in torch.
        d2 = None
        for c in range(3):
            dc = uav_xyz_m[:, :, None, c] - user_xyz_m[:, None, :, c]
            d2 = dc.mul_(dc) if d2 is None else d2.add_(dc.mul_(dc))
        return self._gain_from_squared(d2, los)
