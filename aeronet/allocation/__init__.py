"""Per-slot bandwidth/power allocators of problem P2 (SPEC.md section 4).

Built-ins (registered by name in :mod:`aeronet.registry`, imported lazily):

- ``qos_heuristic`` -- :class:`aeronet.allocation.qos_heuristic.QoSHeuristic`, Algorithm 1;
- ``dual_ascent`` -- :class:`aeronet.allocation.dual_ascent.DualAscent`, the Lagrangian benchmark;
- ``exact`` -- :class:`aeronet.allocation.exact.ExactAllocator`, the KKT optimum of P2;
- ``equal`` -- :class:`aeronet.allocation.equal.EqualAllocator`, equal split;
- ``proportional_fair`` -- :class:`aeronet.allocation.proportional_fair.ProportionalFair`.

Shared math (rates, the SNR-price map, the fronthaul cap, the constraint checker) lives in
:mod:`aeronet.allocation.common`. Nothing heavy is imported here.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "QoSHeuristic": "aeronet.allocation.qos_heuristic",
    "DualAscent": "aeronet.allocation.dual_ascent",
    "ExactAllocator": "aeronet.allocation.exact",
    "EqualAllocator": "aeronet.allocation.equal",
    "ProportionalFair": "aeronet.allocation.proportional_fair",
    "check_allocation": "aeronet.allocation.common",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'aeronet.allocation' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
