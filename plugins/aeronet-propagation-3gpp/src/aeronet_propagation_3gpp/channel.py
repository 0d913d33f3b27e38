"""TR 36.777 Table B-2 channel plugins: path loss, log-normal shadowing and small-scale fading.

For every link ``(E,U,K)``: ``PL_dB`` from Table B-2 at ``(h_UT, d_3D)`` with ``h_UT`` the
UAV's height, plus shadowing ``X ~ N(0, sigma_SF^2)`` dB drawn independently per slot (no
spatial correlation), gives ``pathloss_gain = 10^(-(PL_dB + X)/10)``; the small-scale power
``|g|^2`` is Rician with K-factor ``k_factor_db`` on LoS links and Rayleigh on NLoS links,
normalised so that ``E|g|^2 = 1``, redrawn every slot.

The TR formulas fix the gain at every distance, so this plugin has no ``beta0_db``,
``alpha_los``, ``alpha_nlos`` or ``kappa_db`` (those are ``rician_rayleigh``'s parameters; giving
them here is an unknown-key error). Its K-factor is ``k_factor_db``. The noise PSD, the CSI mode
and the rate formula stay the scenario's.

The Rician K-factor: TR 36.777's aerial K-factor tables could not be verified from this
workspace, so the default is 9 dB, the mean K of TR 38.901 Table 7.5-6 for UMa LoS
(terrestrial; cross-checked in one public implementation of that table, getOcr/WiLab-plus
``para_UMa_LOS.m``; the UMi LoS mean is also 9 dB there to our knowledge, not cross-checked),
and the value is a parameter.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import torch
from pydantic import Field, field_validator

from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, ChannelSample, PluginParams
from aeronet_propagation_3gpp.tr36777 import (
    pathloss_uma_db,
    pathloss_umi_db,
    shadow_std_uma_db,
    shadow_std_umi_db,
)


def distance_3d_m(uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor) -> torch.Tensor:
    """``(E,U,3)``, ``(E,K,3)`` -> ``(E,U,K)`` 3-D distances [m] (explicit, batch-stable)."""
    return torch.linalg.vector_norm(uav_xyz_m[:, :, None, :] - user_xyz_m[:, None, :, :], dim=-1)


def rician_power(
    los: torch.Tensor, k_factor: float, rng: BatchedRNG, stream: str, dtype: torch.dtype
) -> torch.Tensor:
    """``|g|^2`` of every link ``(E,U,K)``: Rician(K) where ``los``, Rayleigh elsewhere.

    ``g = sqrt(K/(K+1)) + sqrt(1/(K+1)) CN(0, 1)`` (the LoS phase does not change ``|g|``), so
    ``E|g|^2 = K/(K+1) + 1/(K+1) = 1`` for every K, K = 0 being Rayleigh.
    """
    shape = tuple(los.shape[1:])
    k = torch.where(
        los,
        torch.full(los.shape, k_factor, dtype=dtype, device=los.device),
        torch.zeros((), dtype=dtype, device=los.device),
    )
    spec = torch.sqrt(k / (k + 1))
    sigma = torch.sqrt(0.5 / (k + 1))
    re = spec + sigma * rng.normal(stream + ".re", shape, dtype)
    im = sigma * rng.normal(stream + ".im", shape, dtype)
    return re * re + im * im


class Tr36777ChannelParams(PluginParams):
    """Parameters of the TR 36.777 channel plugins."""

    fc_ghz: float = Field(2.0, gt=0, le=100, description="carrier frequency f_c [GHz]")
    shadow_std_los_db: float | None = Field(
        None, ge=0, description="LoS shadowing std [dB]; null: Table B-2's (height dependent)"
    )
    shadow_std_nlos_db: float | None = Field(
        None, ge=0, description="NLoS shadowing std [dB]; null: Table B-2's"
    )
    k_factor_db: float = Field(
        9.0, description="Rician K of LoS links [dB] (9: TR 38.901 Table 7.5-6)"
    )
    fading: bool = Field(True, description="small-scale fading; false: |g|^2 = 1")

    @field_validator("k_factor_db", mode="before")
    @classmethod
    def _no_scenario_k(cls, v: Any) -> Any:
        if v == "scenario":
            raise ValueError(
                "k_factor_db: 'scenario' is gone (the scenario has no channel.kappa_db any "
                "more: it is a parameter of the rician_rayleigh channel); give the K-factor in dB"
            )
        return v


class _Tr36777Channel:
    """Shared body of the UMa-AV / UMi-AV channel plugins."""

    Params = Tr36777ChannelParams
    pathloss: ClassVar[Callable[..., torch.Tensor]]
    shadow_std: ClassVar[Callable[..., torch.Tensor]]
    stream: ClassVar[str]

    def __init__(
        self, params: Tr36777ChannelParams | None = None, ctx: BuildContext | None = None
    ) -> None:
        self.params = params or self.Params()
        self.k_factor = 10.0 ** (float(self.params.k_factor_db) / 10.0)

    def pathloss_db(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, los: torch.Tensor
    ) -> torch.Tensor:
        """``(E,U,K)`` mean path loss [dB] (no shadowing) of every link."""
        d3 = distance_3d_m(uav_xyz_m, user_xyz_m)
        h = uav_xyz_m[..., 2:3].expand_as(d3)
        return type(self).pathloss(h, d3, self.params.fc_ghz, los)

    def shadow_std_db(self, uav_xyz_m: torch.Tensor, los: torch.Tensor) -> torch.Tensor:
        """``(E,U,K)`` shadow-fading std [dB] (Table B-2, or the params' override)."""
        h = uav_xyz_m[..., 2:3].expand(los.shape).to(uav_xyz_m.dtype)
        sigma = type(self).shadow_std(h, los)
        p = self.params
        if p.shadow_std_los_db is not None:
            sigma = torch.where(los, torch.full_like(sigma, p.shadow_std_los_db), sigma)
        if p.shadow_std_nlos_db is not None:
            sigma = torch.where(los, sigma, torch.full_like(sigma, p.shadow_std_nlos_db))
        return sigma

    def large_scale_gain(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, los: torch.Tensor, rng: BatchedRNG
    ) -> torch.Tensor:
        """``(E,U,K)`` path loss with its shadowing draw, as a linear gain: :meth:`sample`'s
        ``pathloss_gain`` without the small-scale fading."""
        pl = self.pathloss_db(uav_xyz_m, user_xyz_m, los)
        shadow = rng.normal(self.stream + ".shadow", tuple(los.shape[1:]), uav_xyz_m.dtype)
        pl = pl + self.shadow_std_db(uav_xyz_m, los) * shadow
        return torch.pow(10.0, -pl / 10.0)

    def sample(
        self, uav_xyz_m: torch.Tensor, user_xyz_m: torch.Tensor, los: torch.Tensor, rng: BatchedRNG
    ) -> ChannelSample:
        """Gains of every link ``(E,U,K)`` for UAVs ``(E,U,3)``, users ``(E,K,3)`` [m], LoS mask."""
        dtype = uav_xyz_m.dtype
        gain = self.large_scale_gain(uav_xyz_m, user_xyz_m, los, rng)
        if self.params.fading:
            fading = rician_power(los, self.k_factor, rng, self.stream + ".fading", dtype)
        else:
            fading = torch.ones_like(gain)
        return ChannelSample(pathloss_gain=gain, fading_power=fading)


class Tr36777UmaChannel(_Tr36777Channel):
    """TR 36.777 Table B-2, UMa-AV path loss and shadowing, Rician/Rayleigh fading."""

    pathloss = staticmethod(pathloss_uma_db)
    shadow_std = staticmethod(shadow_std_uma_db)
    stream = "tr36777.uma"


class Tr36777UmiChannel(_Tr36777Channel):
    """TR 36.777 Table B-2, UMi-AV path loss and shadowing, Rician/Rayleigh fading."""

    pathloss = staticmethod(pathloss_umi_db)
    shadow_std = staticmethod(shadow_std_umi_db)
    stream = "tr36777.umi"
