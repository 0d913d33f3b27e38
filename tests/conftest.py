"""Shared fixtures: deterministic torch, the repository paths."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hypothesis import settings

# Property tests are part of a deterministic suite: fixed example generation and no example
# database. A saved failing example would otherwise be replayed by every later run (in a
# mutation run, by every later mutant, each then counted as killed).
settings.register_profile("aeronet", derandomize=True, database=None, print_blob=True)
settings.load_profile("aeronet")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))


@pytest.fixture(autouse=True)
def _deterministic_torch() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)


@pytest.fixture
def paper_yaml() -> Path:
    return ROOT / "scenarios" / "paper.yaml"


def require_plugin_package(dist: str) -> None:
    """The repository's plugin packages (``plugins/``) are part of the README's set-up, so a
    test that needs one *fails* when it is missing: a deleted or uninstalled package must not
    turn into a quiet skip. ``AERONET_ALLOW_MISSING_PLUGINS=1`` downgrades that to a skip for a
    partial install (``pip install -e .`` only)."""
    import os
    from importlib import metadata

    try:
        metadata.distribution(dist)
    except metadata.PackageNotFoundError:
        why = (
            f"distribution {dist!r} is not installed, so its entry points do not exist: "
            f"pip install -e plugins/{dist} (the README's set-up and .ci/run do this)"
        )
        if os.environ.get("AERONET_ALLOW_MISSING_PLUGINS") == "1":
            pytest.skip(why)
        pytest.fail(why)


class ZeroPolicy(torch.nn.Module):
    """A TorchScript-able policy whose every action is zero (a residual policy's "no
    correction")."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros(x.shape[0], 2, dtype=x.dtype)


@pytest.fixture
def zero_policy(tmp_path: Path) -> Path:
    """``policy.pt`` of :class:`ZeroPolicy`."""
    path = tmp_path / "zero.pt"
    torch.jit.script(ZeroPolicy()).save(str(path))
    return path


def fly(scenario, planner: str, num_envs: int, slots: int, **params) -> torch.Tensor:
    """``(slots, E, U, 2)`` UAV positions [m] after each slot of ``planner`` flying
    ``scenario`` (a :class:`~aeronet.config.Scenario`) from its first seeds."""
    from aeronet.core.simulator import Simulator
    from aeronet.planners.base import make_planner

    sim = Simulator(scenario, num_envs=num_envs)
    agent = make_planner(planner, sim, **params)
    xs = []
    for _ in range(slots):
        sim.step(agent.act())
        xs.append(sim.uav_xy_m.clone())
    return torch.stack(xs)


@pytest.fixture(scope="module")
def lookahead_tails() -> list[tuple]:
    """Transfer tails as the look-ahead of ``paper.yaml`` hands them over (E = 16, a UAV that
    wanders from the users: tails of a few rows to a few dozen that end at different
    iterations, by fitting or in a cycle)."""
    import aeronet.allocation.qos_heuristic as qh
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator

    root = Path(__file__).resolve().parents[1]
    sim = Simulator(load_scenario(root / "scenarios" / "paper.yaml"), num_envs=16)
    sim.reset()
    tails: list[tuple] = []
    tail = qh._transfer_tail

    def spy(*args: object) -> torch.Tensor:
        tails.append(tuple(x.clone() if isinstance(x, torch.Tensor) else x for x in args))
        return tail(*args)

    gen = torch.Generator().manual_seed(3)
    qh._transfer_tail, native = spy, qh._NATIVE
    qh._NATIVE = False  # the numpy tail, spied on
    try:
        for _ in range(30):
            step = (torch.rand(16, 1, 2, generator=gen) * 2 - 1) * sim.step_max_m
            sim.step(step.to(sim.dtype))
            sim.observer.lookahead.scores()
    finally:
        qh._transfer_tail, qh._NATIVE = tail, native
    big = [t for t in tails if t[0].shape[0] >= 4]
    assert len(big) >= 5
    return big[-6:]
