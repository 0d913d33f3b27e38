"""Contract checks for AeroNet plugins, shipped like ``pettingzoo.test``.

A plugin author runs the check of their plugin's kind in their own test suite::

    from aeronet.testing import check_allocator

    def test_contract():
        check_allocator(MyAllocator)              # a class ...
        check_allocator("my_alloc", {"iters": 5})  # ... or a registered name, with params

Each ``check_<kind>(cls_or_name, params=None, ctx=None, ...)`` builds the small standard world
of :mod:`aeronet.testing.fixtures` when no context is given, runs every rule of the kind's
contract (``aeronet.interfaces``: Params, shapes, dtypes, device, batch independence, seeded
reproducibility, masked resets, units and bounds), then steps a small
:class:`~aeronet.core.simulator.Simulator` with the plugin in place (``[simulator]``,
:mod:`aeronet.testing.simulate`), so every method the simulator calls is exercised the way it
calls it, and returns a :class:`CheckReport` of what passed. A broken rule raises ``AssertionError`` naming the plugin, the check and the values.
:func:`check_plugin` dispatches by kind; ``python -m aeronet.plugins check KIND NAME`` runs it
from the shell.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from aeronet.registry import KIND_ALIASES, KINDS
from aeronet.testing.allocation import check_allocator
from aeronet.testing.channel import check_channel, check_los
from aeronet.testing.common import CheckReport, DependencyMissing
from aeronet.testing.membership import check_membership
from aeronet.testing.misc import check_association, check_city, check_reward
from aeronet.testing.mobility import check_mobility
from aeronet.testing.planner import check_planner
from aeronet.testing.study import check_study

__all__ = [
    "CHECKS",
    "CheckReport",
    "DependencyMissing",
    "check_allocator",
    "check_association",
    "check_channel",
    "check_city",
    "check_los",
    "check_membership",
    "check_mobility",
    "check_planner",
    "check_plugin",
    "check_reward",
    "check_study",
]

#: The check of every plugin kind.
CHECKS: dict[str, Callable[..., CheckReport]] = {
    "city": check_city,
    "mobility": check_mobility,
    "membership": check_membership,
    "los": check_los,
    "channel": check_channel,
    "association": check_association,
    "allocator": check_allocator,
    "planner": check_planner,
    "reward": check_reward,
    "study": check_study,
}
assert set(CHECKS) == set(KINDS), "every registry kind needs a contract check"


def check_plugin(
    kind: str, cls_or_name: Any, params: Mapping[str, Any] | None = None, **kwargs: Any
) -> CheckReport:
    """Run the contract check of ``kind`` (``agent`` = ``planner``) on a plugin class or name."""
    kind = KIND_ALIASES.get(kind, kind)
    if kind not in CHECKS:
        raise ValueError(f"unknown plugin kind {kind!r}; known: {', '.join(KINDS)}")
    return CHECKS[kind](cls_or_name, params, **kwargs)
