"""The learned planners: trained PPO policies (TorchScript exports) flying every UAV.

``ppo`` observes what the scenario's ``observation`` section says (by default eq. (13) plus
the one-step look-ahead map); ``ppo_eq13`` observes eq. (13) alone, the paper's state, and
stays in every comparison as its own row.

The policy runs on blocks of exactly ``block_rows`` observations (the last block padded with
zeros), so a row's action does not depend on how many environments fly beside it: a BLAS or
cuBLAS kernel is chosen by the matrix shape, and on this CPU a float32 matmul of 1-3 rows
rounds differently from one of 4 or more (``docs/architecture.md``, session 9). One seed then
flies the same trajectory whether it is evaluated alone or in a batch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from pydantic import Field

from aeronet.config import ActionConfig, ObservationConfig
from aeronet.core.observation import Observer
from aeronet.envs.actions import policy_displacement
from aeronet.interfaces import BuildContext, PluginParams

#: The paper's state, eq. (13): positions only, absolute frame.
EQ13 = ObservationConfig(frame="absolute", channel=False, lookahead={"enabled": False})
#: The scenario overrides that make a scenario's observation eq. (13) (to train ``ppo_eq13``).
EQ13_OVERRIDES = (
    "observation.frame=absolute",
    "observation.channel=false",
    "observation.lookahead.enabled=false",
    "action.mode=displacement",
    "action.deadzone=0.0",
)


class PPOPlanner:
    """Deterministic (mean) actions of a policy exported by :mod:`aeronet.train`."""

    class Params(PluginParams):
        policy_path: str | None = Field(
            None, description="policy.pt of a training run (the main job fills it in)"
        )
        observation: ObservationConfig | None = Field(
            None,
            description="what the policy was trained to observe; null = the scenario's own "
            "observation section",
        )
        action: ActionConfig | None = Field(
            None,
            description="how the policy's actions were mapped to moves in training; null = the "
            "scenario's own action section",
        )
        block_rows: int | None = Field(
            64,
            ge=1,
            le=1_000_000,
            description="the policy is called on blocks of exactly this many rows (the last "
            "padded), so an environment's actions do not depend on the batch size; null: one "
            "call on the whole batch (faster on very large GPU batches, but a trajectory may "
            "then depend on the batch)",
        )

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim = sim
        if params.policy_path is None:
            raise ValueError(
                f"planner {type(self).__name__}: needs params.policy_path (a trained policy.pt)"
            )
        path = Path(params.policy_path)
        if not path.is_file():
            raise FileNotFoundError(f"planner 'ppo': policy file not found: {path}")
        self.policy = torch.jit.load(str(path), map_location=str(sim.device))
        self.policy.eval()
        self.block_rows = params.block_rows
        cfg = params.observation
        self.observer = sim.observer if cfg is None else Observer(sim, cfg)
        self.action = sim.scenario.action if params.action is None else params.action
        if self.action.mode == "residual" and self.observer.lookahead is None:
            raise ValueError(
                f"planner {type(self).__name__}: action.mode 'residual' needs an observation "
                "with the look-ahead enabled"
            )

    def reset(self, mask: torch.Tensor) -> None:
        pass

    @torch.no_grad()
    def act(self) -> torch.Tensor:
        sim = self.sim
        obs = self.observer().reshape(sim.num_envs * sim.num_uavs, -1).to(torch.float32)
        raw = self._forward(obs).reshape(sim.num_envs, sim.num_uavs, 2).to(sim.dtype)
        return policy_displacement(raw, sim, self.action, self.observer)

    def _forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs (R, D)`` float32 -> raw actions ``(R, 2)``, in blocks of ``block_rows`` rows."""
        b = self.block_rows
        n = obs.shape[0]
        if b is None or n == 0:
            return self.policy(obs)
        if n % b:  # pad to whole blocks: every call has the same shape, so the same kernel
            obs = torch.cat((obs, obs.new_zeros(b - n % b, obs.shape[1])))
        return torch.cat([self.policy(block) for block in obs.split(b)])[:n]


class PPOEq13Planner(PPOPlanner):
    """A PPO policy that observes eq. (13) only (the paper's state): own and other UAVs'
    positions and every user's, normalised by the area."""

    class Params(PPOPlanner.Params):
        observation: ObservationConfig | None = Field(
            EQ13, description="eq. (13): positions only (do not change for this row)"
        )
        action: ActionConfig | None = Field(
            ActionConfig(mode="displacement", deadzone=0.0),
            description="eq. (13) has no look-ahead: the raw action is the move itself (as "
            "EQ13_OVERRIDES trains it)",
        )
