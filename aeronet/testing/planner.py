"""Contract check of planner (agent) plugins: they fly a real :class:`Simulator`.

A planner is built as ``cls(params, ctx, sim)`` and reads the simulator's state, so this check
needs the whole simulator (and the built-in plugins of the scenario it loads). When one of them
does not import, :class:`DependencyMissing` says which, rather than blaming the planner.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from pydantic import BaseModel

from aeronet.errors import ConfigError, RegistryError
from aeronet.testing.common import Checker, CheckReport, DependencyMissing, check_params, resolve
from aeronet.testing.fixtures import BIG_SEEDS, PERMUTED_ROWS, SEEDS

#: The scenario planners are checked in: the paper's, with two UAVs and a short horizon.
DEFAULT_OVERRIDES: tuple[str, ...] = ("uav.count=2", "world.horizon_slots=12")
#: Actions of one env may differ this much [m] between batch layouts.
_BATCH_ATOL_M = 1e-3


def default_scenario_path() -> Path:
    """``scenarios/paper.yaml`` of the source tree this package was imported from."""
    return Path(__file__).resolve().parents[2] / "scenarios" / "paper.yaml"


def _missing(exc: BaseException) -> bool:
    text = str(exc)
    return (
        isinstance(exc, ImportError) or "could not be loaded" in text or "No module named" in text
    )


def build_simulator(
    num_envs: int,
    scenario: Any = None,
    overrides: Sequence[str] = DEFAULT_OVERRIDES,
    seeds: Sequence[int] | None = None,
) -> Any:
    """A :class:`~aeronet.core.simulator.Simulator` of ``scenario`` (default: the paper's).

    Raises:
        DependencyMissing: the simulator or a plugin of the scenario does not import.
    """
    try:
        from aeronet.config import load_scenario
        from aeronet.core.simulator import Simulator
    except ImportError as exc:
        raise DependencyMissing(f"the simulator does not import yet: {exc}") from exc
    source = scenario if scenario is not None else default_scenario_path()
    if isinstance(source, Path) and not source.is_file():
        raise DependencyMissing(f"scenario file not found: {source} (pass scenario=...)")
    try:
        scn = load_scenario(source, list(overrides))
        sim = Simulator(scn, num_envs=num_envs)
    except (ConfigError, RegistryError, ImportError) as exc:
        if _missing(exc):
            raise DependencyMissing(
                f"a plugin of the planner-check scenario does not import yet: {exc}"
            ) from exc
        raise
    if seeds is not None:
        sim.reset(seeds=torch.tensor(list(seeds), dtype=torch.int64, device=sim.device))
    return sim


def _restart(sim: Any, seeds: Sequence[int]) -> None:
    """Start new episodes in every env of ``sim`` with ``seeds``."""
    sim.reset(seeds=torch.tensor(list(seeds), dtype=torch.int64, device=sim.device))


def _snapshot(sim: Any) -> dict[str, torch.Tensor]:
    return {
        "uav_xy_m": sim.uav_xy_m.clone(),
        "user_xy_m": sim.mob.user_xy_m.clone(),
        "slot": sim.slot.clone(),
        "rng.key": sim.rng.key.clone(),
        "rng.counter": sim.rng.counter.clone(),
    }


def _fly(
    chk: Checker, cls: type, p: BaseModel, sim: Any, num_slots: int, check_rules: bool
) -> list[torch.Tensor]:
    planner = cls(p, sim.ctx, sim)
    planner.reset(torch.ones(sim.num_envs, dtype=torch.bool, device=sim.device))
    actions = []
    for t in range(num_slots):
        before = _snapshot(sim)
        a = planner.act()
        if check_rules:
            when = f"slot {t + 1}: act()"
            chk.tensor(
                a, "output", when, (sim.num_envs, sim.num_uavs, 2), floating=True, device=sim.device
            )
            chk.finite(a, "finite", when)
            for name, v in _snapshot(sim).items():
                chk.close(v, before[name], "act-pure", f"{when} changed the simulator's {name}")
        actions.append(a.detach().clone())
        sim.step(a)
    return actions


def check_planner(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    *,
    scenario: Any = None,
    overrides: Sequence[str] = DEFAULT_OVERRIDES,
    num_slots: int = 3,
) -> CheckReport:
    """Check a planner plugin against :class:`~aeronet.interfaces.Planner` in a real simulator.

    Checks: Params rules; ``act()`` returns finite ``(E,U,2)`` floating displacements on the
    simulator's device and leaves the simulator's state (positions, slot, RNG) untouched; the
    simulator steps with them; reproducible (same seeds -> bitwise same actions); batch
    independence (3 envs vs. the same seeds permuted inside 5); ``reset(mask)`` forgets the
    masked envs' memory (a re-seeded env acts as in a fresh simulator).

    Args:
        scenario: a path, mapping or Scenario (default ``scenarios/paper.yaml``).
        overrides: applied to the scenario (default: two UAVs, 12 slots).

    Raises:
        AssertionError: naming the plugin, the failed check and the offending values.
        DependencyMissing: the simulator or the scenario's other plugins do not import.
    """
    cls, label = resolve("planner", cls_or_name)
    chk = Checker("planner", label)
    p = check_params(chk, cls, params)
    # Two simulators (building one costs ~1 s): 3 envs and 5 envs; episodes restart by reset.
    try:
        from aeronet.config import load_scenario

        scn = load_scenario(
            scenario if scenario is not None else default_scenario_path(), list(overrides)
        )
    except (ConfigError, RegistryError, ImportError) as exc:
        if _missing(exc):
            raise DependencyMissing(
                f"a plugin of the planner-check scenario does not import yet: {exc}"
            ) from exc
        raise
    sim = build_simulator(len(SEEDS), scn, (), SEEDS)
    sim5 = build_simulator(len(BIG_SEEDS), scn, (), BIG_SEEDS)
    for method in ("reset", "act"):
        chk.expect(callable(getattr(cls, method, None)), "protocol", f"has no method {method}()")
    chk.ok("protocol")
    base = _fly(chk, cls, p, sim, num_slots, check_rules=True)
    for name in ("output", "finite", "act-pure"):
        chk.ok(name)
    _restart(sim, SEEDS)
    again = _fly(chk, cls, p, sim, num_slots, False)
    for t, (a, b) in enumerate(zip(base, again)):
        chk.close(
            b, a, "reproducible", f"slot {t + 1}: actions of a second episode with the same seeds"
        )
    chk.ok("reproducible")
    big = _fly(chk, cls, p, sim5, num_slots, False)
    rows = list(PERMUTED_ROWS)
    for t, (a, b) in enumerate(zip(base, big)):
        chk.close(
            b[rows],
            a,
            "batch-independence",
            f"slot {t + 1}: actions of envs {rows} vs [0, 1, 2]",
            atol=_BATCH_ATOL_M,
        )
    chk.ok("batch-independence")

    # Masked reset: env 0 starts a new episode mid-way; it must act as a fresh episode does.
    _restart(sim, SEEDS)
    planner = cls(p, sim.ctx, sim)
    planner.reset(torch.ones(sim.num_envs, dtype=torch.bool, device=sim.device))
    for _ in range(2):
        sim.step(planner.act())
    mask = torch.tensor([True, False, False], device=sim.device)
    sim.reset(mask, seeds=torch.tensor([77, 0, 0], dtype=torch.int64, device=sim.device))
    planner.reset(mask)
    _restart(sim5, (77, *BIG_SEEDS[1:]))
    fresh_planner = cls(p, sim5.ctx, sim5)
    fresh_planner.reset(torch.ones(sim5.num_envs, dtype=torch.bool, device=sim5.device))
    for t in range(2):
        a, b = planner.act(), fresh_planner.act()
        chk.close(
            a[:1],
            b[:1],
            "masked-reset",
            f"slot {t + 1} after reset(mask): actions of the re-seeded env 0",
            atol=_BATCH_ATOL_M,
        )
        sim.step(a)
        sim5.step(b)
    chk.ok("masked-reset")
    return chk.report
