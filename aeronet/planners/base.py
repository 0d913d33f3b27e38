"""Shared planner plumbing: construction by name and a planner-owned random generator."""

from __future__ import annotations

from typing import Any

import torch

from aeronet.config import PluginSpec
from aeronet.core.rng import BatchedRNG, salted
from aeronet.registry import registry


def make_planner(spec: PluginSpec | str, sim: Any, **params: Any) -> Any:
    """Build the planner ``spec`` (a PluginSpec or a name) for simulator ``sim``.

    Keyword ``params`` override the spec's params (e.g. ``policy_path=`` for ``ppo``).
    """
    return registry("planner").build(spec, sim.ctx, sim, **params)


class PlannerRNG:
    """A generator for planners, keyed from the simulator's episode seeds (so a planner's
    draws are reproducible per episode and never consume the world's streams)."""

    def __init__(self, sim: Any, salt: int = 0x9A77) -> None:
        self.sim = sim
        self.salt = salt
        self.rng = BatchedRNG(sim.num_envs, sim.device)
        self.reset(torch.ones(sim.num_envs, dtype=torch.bool, device=sim.device))

    def reset(self, mask: torch.Tensor) -> None:
        seeds = salted(self.sim.episode_seed, self.salt)
        self.rng.reseed(seeds, mask)

    def uniform(self, stream: str, shape: tuple[int, ...]) -> torch.Tensor:
        out = self.rng.uniform(stream, shape, self.sim.dtype)
        self.rng.advance()
        return out
