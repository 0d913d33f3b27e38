"""Greedy one-step look-ahead: try candidate moves, keep the one with the best expected reward.

Candidates are the hover point plus ``num_directions`` headings at each of ``step_fractions``
of ``v_max * dt``. Each candidate is scored with the scenario's own LoS model, allocator and
reward, mean CSI (``E|g|^2 = 1``) and the users held at their current positions (their next
move is unknown to the planner). With several UAVs, each UAV scores its candidates with the
others held still, on the sum of all UAVs' rewards, and all move at once.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from pydantic import Field

from aeronet.interfaces import BuildContext, PluginParams


class Greedy:
    """One-step look-ahead on the expected reward."""

    class Params(PluginParams):
        num_directions: int = Field(8, ge=1, le=64)
        step_fractions: tuple[float, ...] = Field((1.0, 0.5))

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim, self.params = sim, params
        angles = torch.arange(params.num_directions, dtype=sim.dtype) * (
            2 * math.pi / params.num_directions
        )
        unit = torch.stack([torch.cos(angles), torch.sin(angles)], -1)  # (D,2)
        offsets = [torch.zeros(1, 2, dtype=sim.dtype)]
        offsets += [unit * f * sim.step_max_m for f in params.step_fractions]
        self.offsets = torch.cat(offsets, 0).to(sim.device)  # (C,2)

    def reset(self, mask: torch.Tensor) -> None:
        pass

    def act(self) -> torch.Tensor:
        sim = self.sim
        e, u, k = sim.num_envs, sim.num_uavs, sim.num_users
        c = self.offsets.shape[0]
        base = sim.uav_xy_m  # (E,U,2)
        # Candidate worlds: (E, U_moving, C, U, 2): UAV j moved by offset c, the others still.
        cand = base[:, None, None].expand(e, u, c, u, 2).clone()
        eye = torch.eye(u, dtype=torch.bool, device=sim.device)[None, :, None, :, None]
        moved = base[:, :, None, None, :] + self.offsets[None, None, :, None, :]
        cand = torch.where(eye, moved.expand(e, u, c, u, 2), cand)
        area = torch.tensor(sim.area_m, dtype=sim.dtype, device=sim.device)
        cand = torch.minimum(torch.maximum(cand, torch.zeros_like(area)), area)
        rows = e * u * c
        users = sim.mob.user_xy_m[:, None, None].expand(e, u, c, k, 2).reshape(rows, k, 2)
        # A salted fork: a statistical LoS draw in the look-ahead must not peek at the world's.
        rng = sim.rng.fork(0x6EED, repeats=u * c)
        radio = sim.radio(cand.reshape(rows, u, 2), users, rng, csi="mean")
        disp = cand.reshape(rows, u, 2) - base.repeat_interleave(u * c, 0)
        score = sim.reward_model(sim.outcome(radio, disp)).sum(-1).reshape(e, u, c)
        # A candidate that flies into a tall building is not reachable: rule it out.
        blocked = sim.city.segment_blocked(
            base.repeat_interleave(c, 1).reshape(e, u * c, 2),
            (base[:, :, None] + self.offsets[None, None]).reshape(e, u * c, 2),
            sim.world.altitude_m,
        ).reshape(e, u, c)
        score = torch.where(blocked, torch.full_like(score, -float("inf")), score)
        best = score.argmax(-1)  # (E,U)
        return self.offsets[best]
