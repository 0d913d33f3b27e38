"""The learned planner: a trained PPO policy (TorchScript export) flying every UAV."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from pydantic import Field

from aeronet.envs.actions import action_to_displacement
from aeronet.interfaces import BuildContext, PluginParams


class PPOPlanner:
    """Deterministic (mean) actions of a policy exported by :mod:`aeronet.train`."""

    class Params(PluginParams):
        policy_path: str | None = Field(
            None, description="policy.pt of a training run (the main job fills it in)"
        )

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim = sim
        if params.policy_path is None:
            raise ValueError("planner 'ppo' needs params.policy_path (a trained policy.pt)")
        path = Path(params.policy_path)
        if not path.is_file():
            raise FileNotFoundError(f"planner 'ppo': policy file not found: {path}")
        self.policy = torch.jit.load(str(path), map_location=str(sim.device))
        self.policy.eval()

    def reset(self, mask: torch.Tensor) -> None:
        pass

    @torch.no_grad()
    def act(self) -> torch.Tensor:
        sim = self.sim
        obs = sim.observations().reshape(sim.num_envs * sim.num_uavs, -1).to(torch.float32)
        raw = self.policy(obs).reshape(sim.num_envs, sim.num_uavs, 2).to(sim.dtype)
        return action_to_displacement(raw, sim.step_max_m)
