"""A seeded regular-grid city from the ITU-R P.1410 urban statistics.

ITU-R P.1410 (and Al-Hourani et al., IEEE WCL 2014, who built their LoS fit on it) describe a
built-up area by three numbers:

- ``alpha``: the ratio of built-up land to total land (0 < alpha < 1);
- ``beta``: the mean number of buildings per km^2;
- ``gamma``: the scale of the Rayleigh distribution of building heights [m].

The standard realisation is a regular grid of identical square buildings of width
``W = 1000 sqrt(alpha / beta)`` m separated by streets of width ``S = 1000 / sqrt(beta) - W`` m,
so one building sits in every ``(W + S)^2`` cell (``beta`` per km^2) and covers ``alpha`` of it.

Placement (the paper and the Recommendation are silent on the phase of the grid): per axis we
place the largest number ``n = floor((L + S) / (W + S))`` of whole buildings that fit with full
streets between them, and centre that block in the area, so the margin between the area's edge
and the first building is ``(L - n W - (n - 1) S) / 2 >= 0`` on both sides. This keeps the
built-up ratio and density of the area closest to ``alpha`` and ``beta`` (for the paper's
300 m x 300 m with alpha=0.3, beta=500: W = 24.49 m, S = 20.23 m, 7 x 7 = 49 buildings, a 3.6 m
margin; built-up ratio 0.33, 544 buildings/km^2) and the city symmetric.

Heights are i.i.d. Rayleigh(gamma) from ``numpy.random.default_rng(seed)``, drawn in row-major
order (y outer, x inner), then clipped to ``[min_height_m, max_height_m]``. The default floor of
3 m (one storey) removes the ~2% of draws below it for gamma = 15 m, which would otherwise be
slabs no user could see; no ceiling by default.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import Field, model_validator
from shapely.geometry import box

from aeronet.city.free_ground import check_free_ground
from aeronet.interfaces import BuildContext, Building, PluginParams


class ItuP1410City:
    """Regular grid of square Rayleigh-height buildings (ITU-R P.1410 statistics)."""

    class Params(PluginParams):
        alpha: float = Field(0.3, gt=0, lt=1, description="built-up land ratio")
        beta: float = Field(500.0, gt=0, description="mean buildings per km^2")
        gamma_m: float = Field(15.0, gt=0, description="Rayleigh scale of building heights [m]")
        seed: int = Field(0, description="seed of the height draws (numpy Generator)")
        min_height_m: float = Field(3.0, ge=0, description="heights are clipped below at this [m]")
        max_height_m: float | None = Field(
            None, gt=0, description="heights are clipped above at this [m] (None: no ceiling)"
        )

        @model_validator(mode="after")
        def _height_range(self) -> ItuP1410City.Params:
            if self.max_height_m is not None and self.max_height_m < max(self.min_height_m, 1e-9):
                raise ValueError(
                    f"max_height_m = {self.max_height_m} must be >= min_height_m = "
                    f"{self.min_height_m} and > 0"
                )
            return self

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params
        self.ctx = ctx

    # -- the grid ------------------------------------------------------------------------
    @property
    def width_m(self) -> float:
        """Building width ``W = 1000 sqrt(alpha / beta)`` [m]."""
        return 1000.0 * math.sqrt(self.params.alpha / self.params.beta)

    @property
    def street_m(self) -> float:
        """Street width ``S = 1000 / sqrt(beta) - W`` [m] (> 0 because alpha < 1)."""
        return 1000.0 / math.sqrt(self.params.beta) - self.width_m

    def grid_origins(self, side_m: float) -> np.ndarray:
        """Lower-left coordinates of the buildings along one axis of length ``side_m`` [m]."""
        w, s = self.width_m, self.street_m
        # A tiny tolerance so that an exact fit is not lost to rounding (buildings() clips to
        # the area, so the last building never sticks out).
        n = math.floor((side_m + s) / (w + s) + 1e-9)
        if n <= 0:
            return np.zeros(0)
        margin = max(0.0, (side_m - n * w - (n - 1) * s) / 2.0)
        return margin + np.arange(n) * (w + s)

    @classmethod
    def check_scenario(cls, params: Params, scenario: Any) -> None:
        """The area must hold at least one building (else the city is silently empty) and leave
        enough free ground for the users."""
        city = cls(params)
        x_max, y_max = scenario.world.area_m
        if len(city.grid_origins(x_max)) == 0 or len(city.grid_origins(y_max)) == 0:
            raise ValueError(
                f"a building of width W = {city.width_m:.2f} m does not fit the area "
                f"{x_max} x {y_max} m (alpha={params.alpha}, beta={params.beta})"
            )
        try:
            check_free_ground(city.buildings((x_max, y_max)), (x_max, y_max))
        except ValueError as exc:
            raise ValueError(f"{exc} (alpha={params.alpha}, beta={params.beta})") from None

    def buildings(self, area_m: tuple[float, float]) -> list[Building]:
        """The grid's buildings inside ``[0, x_max] x [0, y_max]``, deterministic for a seed."""
        x_max, y_max = float(area_m[0]), float(area_m[1])
        xs, ys = self.grid_origins(x_max), self.grid_origins(y_max)
        w = self.width_m
        rng = np.random.default_rng(self.params.seed)
        heights = rng.rayleigh(scale=self.params.gamma_m, size=(len(ys), len(xs)))
        heights = np.clip(heights, self.params.min_height_m, self.params.max_height_m)
        out = []
        for j, y0 in enumerate(ys):
            for i, x0 in enumerate(xs):
                x1, y1 = min(x0 + w, x_max), min(y0 + w, y_max)
                out.append(Building(footprint=box(x0, y0, x1, y1), height_m=float(heights[j, i])))
        return out
