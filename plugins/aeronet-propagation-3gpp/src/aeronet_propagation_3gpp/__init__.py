"""3GPP TR 36.777 (Release 15, "Enhanced LTE support for aerial vehicles") Annex B models.

- :mod:`.tr36777`: the formulas, as batched torch functions of the UAV height ``h_UT`` and
  the 2-D / 3-D link distance (Table B-1 LoS probability, Table B-2 path loss and shadow
  fading), for the urban macro (UMa-AV) and urban micro (UMi-AV) scenarios.
- :mod:`.los`: ``tr36777_uma`` / ``tr36777_umi`` LoS plugins (Bernoulli draws per slot).
- :mod:`.channel`: ``tr36777_uma`` / ``tr36777_umi`` channel plugins (path loss, log-normal
  shadowing, Rician/Rayleigh fading).

The TR models an aerial *UE* served by a ground base station; AeroNet's UAV is the base station
and the ground users are the UEs. The link is reciprocal, so the TR's ``h_UT`` is the UAV
height and the ground user takes the BS's place (its height enters only ``d_3D``).
"""

from __future__ import annotations

__version__ = "0.1.0"
