"""3GPP TR 36.777 Annex B formulas for aerial UEs, batched (any broadcastable shapes).

Symbols: ``h`` = ``h_UT``, the aerial vehicle's height [m] (here: the UAV's); ``d2`` = ``d_2D``
horizontal distance [m]; ``d3`` = ``d_3D`` [m]; ``fc`` carrier frequency [GHz]. All functions
return tensors of the broadcast shape in the inputs' dtype.

Sources and verification (SPEC.md asks every table to be checked before it ships):

- **Table B-1 (LoS probability)**, UMa-AV and UMi-AV. For ``1.5 m <= h <= 22.5 m`` the TR
  refers to TR 38.901 Table 7.4.2-1 (terrestrial UMa / UMi street canyon, outdoor users).
  UMa-AV, ``22.5 m < h <= 100 m``: ``P = 1`` if ``d2 <= d1``, else
  ``d1/d2 + exp(-d2/p1)(1 - d1/d2)`` with ``p1 = 4300 log10(h) - 3800``,
  ``d1 = max(460 log10(h) - 700, 18)``; ``100 m < h <= 300 m``: ``P = 1``.
  UMi-AV, ``22.5 m < h <= 300 m``: same form with ``p1 = 233.98 log10(h) - 0.95``,
  ``d1 = max(294.05 log10(h) - 432.94, 18)``.
  The primary document (3GPP TR 36.777 V15.0.0) was not reachable from this workspace; the
  coefficients were cross-checked in two independent public implementations that cite Table
  B-1 (a MATLAB course project, ardihikaru/ai-wireless-spring-2020 ``Pr_LoS.m``, and a Python
  simulator, gnrad5 ``compute_los_probability``), which agree on every coefficient above and
  with the 38.901 terrestrial forms. Status: **cross-checked, not verified against the TR**.
- **Table B-2 (path loss, shadow fading std)**, ``22.5 m < h <= 300 m``:
  UMa-AV LoS ``28.0 + 22 log10(d3) + 20 log10(fc)``, ``sigma_SF = 4.64 exp(-0.0066 h)``;
  UMa-AV NLoS ``-17.5 + (46 - 7 log10(h)) log10(d3) + 20 log10(40 pi fc / 3)``, ``sigma = 6``;
  UMi-AV LoS ``max(PL_FSPL, 30.9 + (22.25 - 0.5 log10(h)) log10(d3) + 20 log10(fc))``,
  ``sigma_SF = max(5 exp(-0.01 h), 2)``;
  UMi-AV NLoS ``max(PL_LoS, 32.4 + (43.2 - 7.6 log10(h)) log10(d3) + 20 log10(fc))``,
  ``sigma = 8``. Same two sources (one of them drops the ``log10(d3)`` factor of the UMi-AV
  NLoS slope, an evident typo the other does not have). ``PL_FSPL`` is the free-space loss
  ``20 log10(4 pi d3 fc / c)`` (one source writes it with a constant for MHz; ours is exact).
  Status: **cross-checked, not verified against the TR**.
- For ``h <= 22.5 m`` Table B-2 refers to TR 38.901 Table 7.4.1-1: UMa LoS ``PL1 = 28.0 +
  22 log10(d3) + 20 log10(fc)``, NLoS ``max(PL_LoS, 13.54 + 39.08 log10(d3) + 20 log10(fc) -
  0.6 (h - 1.5))``, ``sigma = 4 / 6``; UMi LoS ``PL1 = 32.4 + 21 log10(d3) + 20 log10(fc)``,
  NLoS ``max(PL_LoS, 35.3 log10(d3) + 22.4 + 21.3 log10(fc) - 0.3 (h - 1.5))``,
  ``sigma = 4 / 7.82`` (these 38.901 forms and sigmas agree with several public
  implementations). **Deviation**: 38.901's second LoS slope beyond the breakpoint
  ``d'_BP = 4 h'_BS h'_UT fc / c`` is not modelled (it is defined for a BS mast; with the
  ground user as the "BS" it degenerates), so the single-slope ``PL1`` is used.

Ranges: heights are clamped into the TR's ``[1.5, 300]`` m, distances ``d3`` below 1 m to 1 m
(the formulas are fitted for tens of metres and more; the clamp only avoids ``log10(0)``). The
TR's distance limits (``d2 <= 4 km`` for the aerial forms) are not enforced.
"""

from __future__ import annotations

import math

import torch

#: Validity range of ``h_UT`` in TR 36.777 Annex B [m].
H_MIN_M, H_MAX_M = 1.5, 300.0
#: Above this height the aerial (``-AV``) forms apply; at or below it, TR 38.901's [m].
H_AERIAL_M = 22.5
#: Speed of light [m/s].
C_MPS = 299_792_458.0


def _clamp_h(h: torch.Tensor) -> torch.Tensor:
    return h.clamp(H_MIN_M, H_MAX_M)


def _aerial_plos(d2: torch.Tensor, d1: torch.Tensor, p1: torch.Tensor) -> torch.Tensor:
    """Table B-1's aerial form: 1 within ``d1``, then ``d1/d + exp(-d/p1) (1 - d1/d)``."""
    d = d2.clamp(min=1e-3)  # only the d > d1 >= 18 m branch divides
    far = d1 / d + torch.exp(-d / p1) * (1 - d1 / d)
    return torch.where(d2 <= d1, torch.ones_like(far), far)


def los_probability_uma(h: torch.Tensor, d2: torch.Tensor) -> torch.Tensor:
    """UMa-AV LoS probability, Table B-1 (38.901 Table 7.4.2-1 UMa for ``h <= 22.5 m``)."""
    h = _clamp_h(h)
    d = d2.clamp(min=1e-3)
    c_h = torch.where(h <= 13.0, torch.zeros_like(h), ((h - 13.0) / 10.0).clamp(min=0) ** 1.5)
    base = 18.0 / d + torch.exp(-d / 63.0) * (1 - 18.0 / d)
    terrestrial = base * (1 + c_h * 1.25 * (d / 100.0) ** 3 * torch.exp(-d / 150.0))
    terrestrial = torch.where(d2 <= 18.0, torch.ones_like(terrestrial), terrestrial)
    lh = torch.log10(h.clamp(min=H_AERIAL_M))  # the aerial coefficients only where they apply
    d1 = (460.0 * lh - 700.0).clamp(min=18.0)
    p1 = 4300.0 * lh - 3800.0
    aerial = _aerial_plos(d2, d1, p1)
    p = torch.where(
        h <= H_AERIAL_M, terrestrial, torch.where(h <= 100.0, aerial, torch.ones_like(aerial))
    )
    return p.clamp(0.0, 1.0)


def los_probability_umi(h: torch.Tensor, d2: torch.Tensor) -> torch.Tensor:
    """UMi-AV LoS probability, Table B-1 (38.901 Table 7.4.2-1 UMi for ``h <= 22.5 m``)."""
    h = _clamp_h(h)
    d = d2.clamp(min=1e-3)
    terrestrial = 18.0 / d + torch.exp(-d / 36.0) * (1 - 18.0 / d)
    terrestrial = torch.where(d2 <= 18.0, torch.ones_like(terrestrial), terrestrial)
    lh = torch.log10(h.clamp(min=H_AERIAL_M))
    d1 = (294.05 * lh - 432.94).clamp(min=18.0)
    p1 = 233.98 * lh - 0.95
    aerial = _aerial_plos(d2, d1, p1)
    return torch.where(h <= H_AERIAL_M, terrestrial, aerial).clamp(0.0, 1.0)


def free_space_db(d3: torch.Tensor, fc_ghz: float) -> torch.Tensor:
    """``20 log10(4 pi d3 fc / c)`` [dB]: ``32.45 + 20 log10(fc/GHz) + 20 log10(d3/m)``."""
    return 20.0 * torch.log10(d3.clamp(min=1.0)) + 20.0 * math.log10(
        4 * math.pi * fc_ghz * 1e9 / C_MPS
    )


def pathloss_uma_db(
    h: torch.Tensor, d3: torch.Tensor, fc_ghz: float, los: torch.Tensor
) -> torch.Tensor:
    """UMa-AV path loss [dB] without shadowing, Table B-2 (38.901 UMa for ``h <= 22.5 m``)."""
    h = _clamp_h(h)
    ld = torch.log10(d3.clamp(min=1.0))
    lf = 20.0 * math.log10(fc_ghz)
    pl_los = 28.0 + 22.0 * ld + lf  # the same form above and below 22.5 m
    nlos_aerial = (
        -17.5 + (46.0 - 7.0 * torch.log10(h)) * ld + 20.0 * math.log10(40 * math.pi * fc_ghz / 3)
    )
    nlos_terrestrial = torch.maximum(pl_los, 13.54 + 39.08 * ld + lf - 0.6 * (h - 1.5))
    pl_nlos = torch.where(h > H_AERIAL_M, nlos_aerial, nlos_terrestrial)
    return torch.where(los, pl_los, pl_nlos)


def pathloss_umi_db(
    h: torch.Tensor, d3: torch.Tensor, fc_ghz: float, los: torch.Tensor
) -> torch.Tensor:
    """UMi-AV path loss [dB] without shadowing, Table B-2 (38.901 UMi for ``h <= 22.5 m``)."""
    h = _clamp_h(h)
    ld = torch.log10(d3.clamp(min=1.0))
    lf = 20.0 * math.log10(fc_ghz)
    lh = torch.log10(h)
    los_aerial = torch.maximum(free_space_db(d3, fc_ghz), 30.9 + (22.25 - 0.5 * lh) * ld + lf)
    nlos_aerial = torch.maximum(los_aerial, 32.4 + (43.2 - 7.6 * lh) * ld + lf)
    los_terrestrial = 32.4 + 21.0 * ld + lf
    nlos_terrestrial = torch.maximum(
        los_terrestrial, 35.3 * ld + 22.4 + 21.3 * math.log10(fc_ghz) - 0.3 * (h - 1.5)
    )
    aerial = h > H_AERIAL_M
    pl_los = torch.where(aerial, los_aerial, los_terrestrial)
    pl_nlos = torch.where(aerial, nlos_aerial, nlos_terrestrial)
    return torch.where(los, pl_los, pl_nlos)


def shadow_std_uma_db(h: torch.Tensor, los: torch.Tensor) -> torch.Tensor:
    """UMa-AV shadow-fading std [dB]: LoS ``4.64 exp(-0.0066 h)`` (4 below 22.5 m), NLoS 6."""
    h = _clamp_h(h)
    s_los = torch.where(h > H_AERIAL_M, 4.64 * torch.exp(-0.0066 * h), torch.full_like(h, 4.0))
    return torch.where(los, s_los, torch.full_like(s_los, 6.0))


def shadow_std_umi_db(h: torch.Tensor, los: torch.Tensor) -> torch.Tensor:
    """UMi-AV shadow-fading std [dB]: LoS ``max(5 exp(-0.01 h), 2)`` (4 below 22.5 m), NLoS 8
    (7.82 below 22.5 m)."""
    h = _clamp_h(h)
    aerial = h > H_AERIAL_M
    s_los = torch.where(
        aerial, (5.0 * torch.exp(-0.01 * h)).clamp(min=2.0), torch.full_like(h, 4.0)
    )
    s_nlos = torch.where(aerial, torch.full_like(h, 8.0), torch.full_like(h, 7.82))
    return torch.where(los, s_los, s_nlos)


#: The formulas of each scenario, by name.
SCENARIOS = {
    "uma": (los_probability_uma, pathloss_uma_db, shadow_std_uma_db),
    "umi": (los_probability_umi, pathloss_umi_db, shadow_std_umi_db),
}
