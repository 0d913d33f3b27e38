"""An explicit list of buildings written in the scenario YAML.

Each building is a vertical prism given either by a rectangle ``rect: [xmin, ymin, xmax, ymax]``
or by a footprint ``footprint: [[x, y], ...]`` (any simple polygon with >= 3 vertices, concave
allowed, either orientation, the closing vertex optional), and a roof height ``height_m > 0``.
Coordinates are metres in the scenario frame (the area is ``[0, x_max] x [0, y_max]``).

Example::

    city:
      name: explicit
      params:
        buildings:
          - {rect: [20, 20, 60, 50], height_m: 30}
          - {footprint: [[100, 100], [160, 100], [160, 120], [120, 120], [120, 160], [100, 160]],
             height_m: 45}
"""

from __future__ import annotations

from typing import Any

import shapely
from pydantic import BaseModel, ConfigDict, Field, model_validator
from shapely.geometry import Polygon, box

from aeronet.city.free_ground import check_free_ground
from aeronet.interfaces import BuildContext, Building, PluginParams

#: Slack [m] on the inside-the-area check, so that a building flush with the edge passes.
_EDGE_TOL_M = 1e-9


class BuildingSpec(BaseModel):
    """One building: exactly one of ``rect`` and ``footprint``, and a height."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rect: tuple[float, float, float, float] | None = Field(
        None, description="axis-aligned footprint [xmin, ymin, xmax, ymax] [m]"
    )
    footprint: tuple[tuple[float, float], ...] | None = Field(
        None, description="simple polygon vertices [[x, y], ...] [m]"
    )
    height_m: float = Field(gt=0, description="roof height [m]")

    @model_validator(mode="after")
    def _one_shape(self) -> BuildingSpec:
        if (self.rect is None) == (self.footprint is None):
            raise ValueError("give exactly one of 'rect' and 'footprint'")
        if self.rect is not None:
            x0, y0, x1, y1 = self.rect
            if not (x1 > x0 and y1 > y0):
                raise ValueError(
                    f"rect must have xmin < xmax and ymin < ymax, got {list(self.rect)}"
                )
        else:
            _polygon_of(self.footprint)  # raises ValueError with the reason
        return self

    def polygon(self) -> Polygon:
        """The footprint as a shapely polygon (metres)."""
        if self.rect is not None:
            return box(*self.rect)
        return _polygon_of(self.footprint)


def _polygon_of(vertices: Any) -> Polygon:
    pts = [tuple(map(float, v)) for v in vertices]
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(pts) < 3:
        raise ValueError(f"footprint needs >= 3 distinct vertices, got {len(pts)}")
    poly = Polygon(pts)
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        raise ValueError(
            f"footprint is not a simple polygon ({reason}; collinear or crossing edges?)"
        )
    if poly.area <= 0:
        raise ValueError("footprint has zero area")
    return poly


class ExplicitCity:
    """Buildings listed one by one in the scenario."""

    class Params(PluginParams):
        buildings: tuple[BuildingSpec, ...] = Field(
            default_factory=tuple, description="the buildings (rect or footprint, height_m)"
        )

    def __init__(self, params: Params, ctx: BuildContext | None = None) -> None:
        self.params = params
        self.ctx = ctx

    @staticmethod
    def outside_area(params: Params, area_m: tuple[float, float]) -> list[str]:
        """One message per building that is not inside ``[0, x_max] x [0, y_max]``."""
        x_max, y_max = area_m
        lines = []
        for i, spec in enumerate(params.buildings):
            x0, y0, x1, y1 = spec.polygon().bounds
            t = _EDGE_TOL_M
            if x0 < -t or y0 < -t or x1 > x_max + t or y1 > y_max + t:
                lines.append(
                    f"buildings[{i}] (bounds [{x0:g}, {y0:g}, {x1:g}, {y1:g}] m) is not inside "
                    f"the area [0, {x_max:g}] x [0, {y_max:g}] m"
                )
        return lines

    @classmethod
    def check_scenario(cls, params: Params, scenario: Any) -> None:
        area_m = tuple(scenario.world.area_m)
        lines = cls.outside_area(params, area_m)
        if lines:
            raise ValueError("; ".join(lines))
        check_free_ground(cls(params).buildings(area_m), area_m)

    def buildings(self, area_m: tuple[float, float]) -> list[Building]:
        """The listed buildings; raises ValueError if one is outside the area."""
        lines = self.outside_area(self.params, area_m)
        if lines:
            raise ValueError("; ".join(lines))
        return [Building(footprint=s.polygon(), height_m=s.height_m) for s in self.params.buildings]
