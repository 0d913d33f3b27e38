"""The plugin contract as docs/plugins.md states it holds at run time (issue 12).

The minimal plugins of every kind are taken from the page itself (the code block after the
``minimal-plugins`` marker), so the page cannot drift from what the simulator calls: each one
passes its ``aeronet.testing`` check, which ends by stepping a simulator with it, and a
simulator built from all of them at once runs episodes flown by the page's planner.
"""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import torch
from shapely.geometry import box

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.interfaces import Building, PluginParams
from aeronet.registry import KINDS, registry
from aeronet.testing import check_city, check_plugin, check_reward

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"
#: The page's class of each kind.
KIND_OF = {
    "city": "OneTower",
    "mobility": "StandStill",
    "membership": "NeverChange",
    "los": "ClearSky",
    "channel": "FreeSpace",
    "association": "Strongest",
    "allocator": "EqualShares",
    "reward": "LogRate",
    "planner": "Hover",
}


def doc_plugins() -> SimpleNamespace:
    """Run the page's minimal-plugins code block; its classes by name."""
    text = DOC.read_text()
    match = re.search(r"<!-- minimal-plugins[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert match, "docs/plugins.md lost its minimal-plugins block"
    namespace: dict[str, Any] = {"__name__": "docs_plugins_md"}
    exec(compile(match.group(1), str(DOC), "exec"), namespace)
    return SimpleNamespace(**namespace)


DOCS = doc_plugins()


#: Run-level kinds: they never enter a simulator (a study builds its own); the page documents
#: them in their own section, checked by ``check_study``.
RUN_KINDS = {"study"}


def test_the_page_covers_every_kind() -> None:
    assert set(KIND_OF) == set(KINDS) - RUN_KINDS
    assert all(f"check_{kind}" in DOC.read_text() for kind in RUN_KINDS)
    for cls in KIND_OF.values():
        assert isinstance(getattr(DOCS, cls, None), type), f"docs/plugins.md lost {cls}"


@pytest.mark.parametrize("kind", sorted(KIND_OF))
def test_minimal_plugin_passes_its_check(kind: str) -> None:
    report = check_plugin(kind, getattr(DOCS, KIND_OF[kind]))
    assert "protocol" in report.checks
    if kind != "planner":  # the planner check flies its own simulator
        assert "simulator" in report.checks


def test_simulator_of_the_pages_plugins_runs() -> None:
    names = {kind: f"docs-{kind}" for kind in KIND_OF}
    for kind, name in names.items():
        registry(kind).register(name, getattr(DOCS, KIND_OF[kind]))
    try:
        scenario = load_scenario(
            {
                "world": {"area_m": [200.0, 160.0], "horizon_slots": 5},
                "city": {"name": names["city"]},
                "users": {
                    "num_users": 8,
                    "num_groups": 1,
                    "group_size": 3,
                    "mobility": {"name": names["mobility"]},
                },
                "uav": {"count": 2, "association": {"name": names["association"]}},
                "channel": {"los": {"name": names["los"]}, "model": {"name": names["channel"]}},
                "allocation": {"allocator": {"name": names["allocator"]}},
                "reward": {"name": names["reward"]},
            }
        )
        sim = Simulator(scenario, num_envs=3)
        planner = DOCS.Hover(DOCS.Hover.Params(), sim.ctx, sim)
        planner.reset(torch.ones(3, dtype=torch.bool))
        start = sim.uav_xy_m.clone()
        for _ in range(scenario.world.horizon_slots):
            out = sim.step(planner.act())
            assert out.reward.shape == (3, 2) and bool(torch.isfinite(out.reward).all())
            assert not bool(out.terminated.any())
        assert bool(out.truncated.all())  # the page's reward never ends an episode early
        assert torch.equal(sim.uav_xy_m, start)  # hovering
        assert bool((sim.record.rate_bps > 0).all())  # clear sky, free space: everyone served
    finally:
        for kind, name in names.items():
            registry(kind).unregister(name)


def test_reward_without_terminates_fails_its_check() -> None:
    """Issue 12: such a reward passed every check, then crashed in Simulator.step."""

    class NoTerminates(DOCS.LogRate):
        terminates = None

    with pytest.raises(AssertionError, match=r"failed \[protocol\]: has no method terminates"):
        check_reward(NoTerminates)


class Carpet:
    """Broken only in a simulator: one building over the whole area is a valid city (every
    building rule holds), but no user can stand anywhere."""

    class Params(PluginParams):
        pass

    def __init__(self, params: Any, ctx: Any = None) -> None:
        pass

    def buildings(self, area_m: tuple[float, float]) -> list[Building]:
        return [Building(box(0.0, 0.0, *area_m), 10.0)]


def test_a_plugin_that_only_breaks_in_the_simulator_fails_there() -> None:
    with pytest.raises(AssertionError, match=r"failed \[simulator\]: as city of a Simulator"):
        check_city(Carpet)
