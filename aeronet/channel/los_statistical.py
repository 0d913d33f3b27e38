"""Statistical line-of-sight models (beyond the paper): LoS is a Bernoulli draw per link and slot.

Each model computes ``P_LoS (E, U, K)`` from the link geometry and draws ``u < P_LoS`` with one
uniform per link from the environment's counter-based RNG (its own stream name), so a link's
state is redrawn every slot, is reproducible for a seed, and does not depend on the batch size.

References (formulas checked against the sources named; see each class):

- A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP Altitude for Maximum Coverage", IEEE
  Wireless Commun. Lett. 3(6):569-572, 2014 (doi:10.1109/LWC.2014.2342736): the sigmoid
  ``P_LoS = 1 / (1 + a exp(-b (theta - a)))``, ``theta`` the elevation angle in degrees, with the
  S-curve parameters of its Table I for the four ITU-R environments.
- Recommendation ITU-R P.1410 (-5, 02/2012), "Propagation data and prediction methods for the
  design of terrestrial broadband radio access systems ...", Annex 1, Section 2.1.5 (the
  statistical LoS model of built-up areas described by ``alpha``, ``beta``, ``gamma``).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import Field, model_validator

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, PluginParams

#: Al-Hourani et al. 2014, Table I: (a, b) of the sigmoid fit per ITU-R environment. The same
#: numbers appear in many independent implementations (checked); the letter's own PDF was not
#: at hand here.
AL_HOURANI_AB: dict[str, tuple[float, float]] = {
    "suburban": (4.88, 0.43),
    "urban": (9.61, 0.16),
    "dense_urban": (12.08, 0.11),
    "highrise": (27.23, 0.08),
}


def _geometry(uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Ground distance ``r (E,U,K)`` [m], UAV and user heights ``(E,U,1)``, ``(E,1,K)`` [m]."""
    dxy = uav_xyz_m[:, :, None, :2] - user_xyz_m[:, None, :, :2]
    r = torch.sqrt((dxy * dxy).sum(-1))
    return r, uav_xyz_m[:, :, None, 2], user_xyz_m[:, None, :, 2]


def _bernoulli(p_los: torch.Tensor, rng: BatchedRNG, stream: str) -> torch.Tensor:
    """``u < P_LoS`` with one uniform in (0, 1) per link: P(LoS) = P_LoS exactly (u is open)."""
    u = rng.uniform(stream, tuple(p_los.shape[1:]), p_los.dtype)
    return u < p_los


class AlHouraniLoS:
    """Al-Hourani's sigmoid in the elevation angle (degrees), per environment or explicit (a, b).

    ``theta = atan2(z_uav - z_user, r)`` in degrees (90 deg straight above the user).
    """

    class Params(PluginParams):
        environment: Literal["suburban", "urban", "dense_urban", "highrise"] = Field(
            "urban", description="ITU-R environment of Table I (ignored when a and b are given)"
        )
        a: float | None = Field(None, gt=0, description="explicit sigmoid parameter a")
        b: float | None = Field(None, gt=0, description="explicit sigmoid parameter b [1/deg]")

        @model_validator(mode="after")
        def _both_or_neither(self) -> AlHouraniLoS.Params:
            if (self.a is None) != (self.b is None):
                raise ValueError("give both 'a' and 'b', or neither (then 'environment' is used)")
            return self

    stream = "channel.los.al_hourani"

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params
        if params.a is not None and params.b is not None:
            self.a, self.b = float(params.a), float(params.b)
        else:
            self.a, self.b = AL_HOURANI_AB[params.environment]

    def probability(self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor) -> torch.Tensor:
        """``(E, U, K)`` P_LoS for ``uav_xyz_m (E, U, 3)``, ``user_xyz_m (E, K, 3)`` [m]."""
        r, h_uav, h_user = _geometry(uav_xyz_m, user_xyz_m)
        theta_deg = torch.rad2deg(torch.atan2(h_uav - h_user, r))
        return torch.sigmoid(self.b * (theta_deg - self.a) - math.log(self.a))

    def los(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, rng: BatchedRNG
    ) -> torch.Tensor:
        """``(E, U, K)`` bool, True = LoS, drawn from :meth:`probability`."""
        return _bernoulli(self.probability(uav_xyz_m, user_xyz_m), rng, self.stream)


class ItuP1410LoS:
    """ITU-R P.1410 statistical LoS over a Rayleigh-height city crossed by the ground path.

    Over ground distance ``r`` the path crosses ``m = floor(r_km sqrt(alpha beta))`` buildings;
    the ray's height above the ``j``-th (at ``(j + 1/2) r / m`` from the transmitter) is
    ``h_j = h_tx - (j + 1/2)(h_tx - h_rx) / m``, a building is lower than that with probability
    ``1 - exp(-h_j^2 / (2 gamma^2))`` (Rayleigh CDF), and

        ``P_LoS = prod_{j=0}^{m-1} [1 - exp(-h_j^2 / (2 gamma^2))]``  (1 when m = 0),

    with ``h_tx`` the UAV's and ``h_rx`` the user's height. The defaults are the paper city's
    urban statistics, so this is the statistical twin of the geometric model on that city.
    """

    class Params(PluginParams):
        alpha: float = Field(0.3, gt=0, lt=1, description="built-up land ratio")
        beta: float = Field(500.0, gt=0, description="mean buildings per km^2")
        gamma_m: float = Field(15.0, gt=0, description="Rayleigh scale of building heights [m]")

    stream = "channel.los.itu_p1410"

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params

    def probability(self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor) -> torch.Tensor:
        """``(E, U, K)`` P_LoS for ``uav_xyz_m (E, U, 3)``, ``user_xyz_m (E, K, 3)`` [m]."""
        p = self.params
        r, h_tx, h_rx = _geometry(uav_xyz_m, user_xyz_m)
        m = torch.floor(r * (math.sqrt(p.alpha * p.beta) / 1000.0))  # buildings crossed
        m_max = int(m.max()) if m.numel() else 0
        if m_max == 0:
            return torch.ones_like(r)
        j = torch.arange(m_max, dtype=r.dtype, device=r.device) + 0.5  # (J,)
        h_j = h_tx[..., None] - j * ((h_tx - h_rx) / m.clamp(min=1.0))[..., None]  # (E,U,K,J)
        below = -torch.expm1(-(h_j * h_j) / (2.0 * p.gamma_m**2))
        below = torch.where(j < m[..., None], below, torch.ones_like(below))
        return below.prod(-1)

    def los(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, rng: BatchedRNG
    ) -> torch.Tensor:
        """``(E, U, K)`` bool, True = LoS, drawn from :meth:`probability`."""
        return _bernoulli(self.probability(uav_xyz_m, user_xyz_m), rng, self.stream)


class AlwaysLoS:
    """Every link is LoS (free space over the city; a bound and a debugging aid)."""

    #: ``los`` draws nothing from the RNG
    draws = False

    class Params(PluginParams):
        """No parameters."""

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params

    def los(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, rng: BatchedRNG | None = None
    ) -> torch.Tensor:
        """``(E, U, K)`` all True."""
        e, u = uav_xyz_m.shape[:2]
        return torch.ones(e, u, user_xyz_m.shape[1], dtype=torch.bool, device=uav_xyz_m.device)
