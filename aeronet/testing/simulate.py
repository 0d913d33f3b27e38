"""The last rule of every contract check: a real :class:`Simulator` steps with the plugin.

The per-kind checks call each protocol method on crafted inputs; this one puts the plugin where
a scenario would (registered under a temporary name, the rest of the standard world left as
it is) and runs a few slots, a masked reset and another slot, so every method the simulator
(or the mobility model, for a membership rule) calls is called the way it calls it. A method
the protocol lists but the plugin lacks, a wrong shape that only the simulator's reshapes
notice, or a non-finite reward fails here as ``[simulator]`` naming the plugin, never later as
an ``AttributeError`` deep inside a run.
"""

from __future__ import annotations

import itertools
from typing import Any

import torch
from pydantic import BaseModel

from aeronet.interfaces import BuildContext
from aeronet.registry import registry
from aeronet.testing.common import Checker, DependencyMissing
from aeronet.testing.fixtures import SEEDS, standard_scenario

#: Where a plugin of each kind sits in a scenario (the keys down to its ``{name, params}``).
SCENARIO_KEYS: dict[str, tuple[str, ...]] = {
    "city": ("city",),
    "mobility": ("users", "mobility"),
    "membership": ("users", "mobility", "params", "membership"),
    "los": ("channel", "los"),
    "channel": ("channel", "model"),
    "association": ("uav", "association"),
    "allocator": ("allocation", "allocator"),
    "reward": ("reward",),
}
#: Slots stepped before and after the masked reset.
SLOTS = 3
_names = itertools.count()


def _scenario_with(kind: str, name: str, params: BaseModel, ctx: BuildContext | None) -> Any:
    from aeronet.config import Scenario

    data = standard_scenario().to_dict()
    if ctx is not None and ctx.world.dtype == torch.float64:
        data["dtype"] = "float64"
    if kind == "membership":  # a membership rule is called by the hybrid mobility model
        data["users"]["mobility"] = {"name": "hybrid_rpgm", "params": {}}
    node = data
    for key in SCENARIO_KEYS[kind][:-1]:
        node = node.setdefault(key, {})
    node[SCENARIO_KEYS[kind][-1]] = {"name": name, "params": params.model_dump()}
    return Scenario.model_validate(data)


def check_in_simulator(
    chk: Checker, kind: str, cls: type, params: BaseModel, ctx: BuildContext | None = None
) -> None:
    """Step a 2-environment standard-world :class:`Simulator` with ``cls(params)`` as its
    ``kind`` plugin: rewards ``(E, U)`` finite, flags ``(E,)`` bool, the slot's record finite.

    Raises:
        AssertionError: ``[simulator]`` with the exception the simulator hit, or the bad value.
        DependencyMissing: the simulator or a built-in of the standard world does not import.
    """
    try:
        from aeronet.core.simulator import Simulator
    except ImportError as exc:  # pragma: no cover - a partial install
        raise DependencyMissing(f"the simulator does not import: {exc}") from exc
    reg = registry(kind)
    name = f"aeronet-testing-{kind}-{next(_names)}"
    reg.register(name, cls, origin="aeronet.testing")
    where = ".".join(SCENARIO_KEYS[kind])
    try:
        scenario = _scenario_with(kind, name, params, ctx)
        device = ctx.world.device if ctx is not None else None
        num_envs = 2
        try:
            sim = Simulator(scenario, num_envs=num_envs, device=device)
            sim.reset(seeds=torch.tensor(SEEDS[:num_envs], dtype=torch.int64, device=sim.device))
            for slot in range(2 * SLOTS):
                if slot == SLOTS:  # a masked reset: env 1 starts over, env 0 goes on
                    sim.reset(mask=torch.tensor([False, True], device=sim.device))
                angle = torch.arange(num_envs * sim.num_uavs, dtype=sim.dtype) + slot
                disp = 8.0 * torch.stack((angle.cos(), angle.sin()), -1)
                out = sim.step(disp.reshape(num_envs, sim.num_uavs, 2).to(sim.device))
                _check_step(chk, sim, out, slot)
        except AssertionError:
            raise
        except DependencyMissing:
            raise
        except Exception as exc:
            chk.fail(
                "simulator",
                f"as {where} of a Simulator: {type(exc).__name__}: {exc}".rstrip(": "),
            )
    finally:
        reg.unregister(name)
    chk.ok("simulator")


def _check_step(chk: Checker, sim: Any, out: Any, slot: int) -> None:
    e, u = sim.num_envs, sim.num_uavs
    what = f"slot {slot + 1}"
    chk.tensor(out.reward, "simulator", f"{what}: reward", (e, u), floating=True)
    chk.finite(out.reward, "simulator", f"{what}: reward")
    for flag in ("terminated", "truncated"):
        chk.tensor(getattr(out, flag), "simulator", f"{what}: {flag}", (e,), dtype=torch.bool)
    for name in ("rate_bps", "bandwidth_hz", "power_w", "pathloss_gain"):
        value = getattr(sim.record, name, None)
        if isinstance(value, torch.Tensor) and value.dtype.is_floating_point:
            chk.finite(value, "simulator", f"{what}: record.{name}")
    chk.finite(sim.mob.user_xy_m, "simulator", f"{what}: user positions")
    chk.finite(sim.uav_xy_m, "simulator", f"{what}: UAV positions")
