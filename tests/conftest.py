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
