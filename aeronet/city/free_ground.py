"""The ground a city leaves free for users, and the check that enough is left.

Users (group reference points and individuals) are placed by rejection sampling: uniform
candidates in the area, the first one outside every building taken. With a free share ``f`` of
the area, all 256 candidates of the hybrid mobility model miss with probability ``(1 - f)^256``:
about 2e-6 at the 5 % floor below, so a run of thousands of resets still never fails there, while
a city that leaves (almost) nothing free fails at load time with the free area named, instead of
deep inside the first reset with a traceback.
"""

from __future__ import annotations

from collections.abc import Sequence

from shapely.geometry import box
from shapely.ops import unary_union

from aeronet.interfaces import Building

#: The least share of the area that must stay outside buildings.
MIN_FREE_SHARE = 0.05


def free_ground_m2(buildings: Sequence[Building], area_m: tuple[float, float]) -> float:
    """Area of ``[0, x_max] x [0, y_max]`` outside every footprint [m^2]."""
    area = box(0.0, 0.0, float(area_m[0]), float(area_m[1]))
    if not buildings:
        return float(area.area)
    covered = unary_union([b.footprint for b in buildings]).intersection(area).area
    return max(float(area.area - covered), 0.0)


def check_free_ground(
    buildings: Sequence[Building],
    area_m: tuple[float, float],
    min_share: float = MIN_FREE_SHARE,
) -> None:
    """Raise ValueError (one line, naming the free area left) if too little ground is free."""
    total = float(area_m[0]) * float(area_m[1])
    free = free_ground_m2(buildings, area_m)
    if free < min_share * total:
        raise ValueError(
            f"the buildings cover {100.0 * (1.0 - free / total):.1f}% of the "
            f"{area_m[0]:g} x {area_m[1]:g} m area: only {free:.1f} m^2 "
            f"({100.0 * free / total:.2f}%) of free ground is left, and users need at least "
            f"{100.0 * min_share:g}% ({min_share * total:.0f} m^2) to be placed outside buildings"
        )
