"""The PettingZoo ``ParallelEnv``: an E = 1 view of the batched simulator.

Agents are ``uav_0 ... uav_{U-1}`` (the paper: one). Each observes eq. (13) normalised to
[0, 1] (its own position, the other UAVs', every user's) and acts with a 2-D displacement in
``[-1, 1]^2`` read in units of ``v_max * dt`` and mapped onto that disc. Episodes end after
``horizon_slots`` slots (truncation) or, with ``terminate_on_infeasible``, on an infeasible
slot (termination).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from aeronet.config import Scenario, load_scenario
from aeronet.core.simulator import Simulator
from aeronet.envs.actions import policy_displacement


class AeroNetParallelEnv(ParallelEnv):
    """PettingZoo parallel env of one AeroNet world."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "name": "aeronet_v0",
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario,
        render_mode: str | None = None,
        device: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario = scenario
        self.render_mode = render_mode
        self.sim = Simulator(scenario, num_envs=1, device=device)
        self.possible_agents = [f"uav_{i}" for i in range(self.sim.num_uavs)]
        self.agents: list[str] = []
        self._obs_dim = self.sim.obs_dim
        # Positions and channel features are bounded; the look-ahead map (if any) is not.
        observer = self.sim.observer
        low = np.full(self._obs_dim, -np.inf, dtype=np.float32)
        high = np.full(self._obs_dim, np.inf, dtype=np.float32)
        low[: observer.bounded_dim], high[: observer.bounded_dim] = observer.low, 1.0
        self._obs_low, self._obs_high = low, high
        self._obs_space = spaces.Box(low, high, (self._obs_dim,), dtype=np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.state_space = spaces.Box(
            0.0, 1.0, (2 * self.sim.num_uavs + 2 * self.sim.num_users,), dtype=np.float32
        )
        self._seeded_next: int | None = None

    @classmethod
    def from_scenario(
        cls, scenario: Scenario | str | Path | dict, overrides: tuple[str, ...] = (), **kwargs: Any
    ) -> AeroNetParallelEnv:
        return cls(load_scenario(scenario, overrides), **kwargs)

    # PettingZoo asks for the same space object every time.
    @functools.cache  # noqa: B019 - one entry per agent
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    # -- episode ---------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self.sim.reset(seeds=torch.tensor([seed], dtype=torch.int64))
        else:
            self.sim.reset()
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        raw = torch.zeros((1, self.sim.num_uavs, 2), dtype=self.sim.dtype)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions and actions[agent] is not None:
                raw[0, i] = torch.as_tensor(np.asarray(actions[agent], dtype=np.float32))
        res = self.sim.step(
            policy_displacement(
                raw.to(self.sim.device), self.sim, self.scenario.action, self.sim.observer
            )
        )
        obs = self._observations()
        reward = res.reward[0].cpu().numpy()
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        metrics = {k: float(v[0]) for k, v in self.sim.metrics().items()}
        rewards = {a: float(reward[i]) for i, a in enumerate(self.possible_agents)}
        terminations = {a: term for a in self.possible_agents}
        truncations = {a: trunc for a in self.possible_agents}
        infos = {a: dict(metrics) for a in self.possible_agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.ndarray]:
        o = self.sim.observations()[0].detach().cpu().numpy().astype(np.float32)
        return {
            a: np.clip(o[i], self._obs_low, self._obs_high)
            for i, a in enumerate(self.possible_agents)
        }

    def state(self) -> np.ndarray:
        """The global state: every UAV's then every user's position, normalised to [0, 1]."""
        scale = np.asarray(self.sim.area_m, dtype=np.float32)
        uav = self.sim.uav_xy_m[0].cpu().numpy() / scale
        users = self.sim.mob.user_xy_m[0].cpu().numpy() / scale
        return np.clip(np.concatenate([uav.ravel(), users.ravel()]).astype(np.float32), 0.0, 1.0)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        from aeronet.render import render_frame

        return render_frame(self.sim, env_index=0)

    def close(self) -> None:
        pass
