"""What a UAV's policy sees: eq. (13), optionally extended with what a base station can compute.

An :class:`Observer` turns a simulator's current state into ``(E, U, D)`` float observations,
one row per UAV. The simulator owns one for its scenario's ``observation`` section; a planner
may own another (the eq. (13)-only PPO row evaluated in a world whose scenario asks for more).
"""

from __future__ import annotations

from typing import Any

import torch

from aeronet.config import ObservationConfig, PluginSpec
from aeronet.core.lookahead import Lookahead, candidate_offsets
from aeronet.registry import registry


class Observer:
    """Builds observations of ``sim`` as ``cfg`` says.

    Layout of row u (each part present only when enabled):

    1. UAV u's position / area side, in [0, 1];
    2. the other UAVs' positions (index order), absolute or relative to UAV u;
    3. every user's position, absolute in [0, 1] or relative to UAV u in [-1, 1];
    4. ``channel``: per user, the last slot's LoS flag and log10(beta) mapped from [-16, -6]
       to [0, 1]; then with ``time`` the elapsed fraction of the episode, slot / horizon;
    5. ``lookahead``: the one-step look-ahead map (:mod:`aeronet.core.lookahead`), each moving
       candidate's expected reward minus hovering's (unbounded; the policy's normaliser
       scales it), then with ``best_move`` the map's best reachable move / (v_max dt).
    """

    def __init__(self, sim: Any, cfg: ObservationConfig) -> None:
        self.sim, self.cfg = sim, cfg
        self.lookahead: Lookahead | None = None
        #: ``(E, U, 2)`` the look-ahead's best reachable move / (v_max dt) of the state of the
        #: latest call (None before it, or without a look-ahead): the base of residual actions.
        self.last_best_move: torch.Tensor | None = None
        la = cfg.lookahead
        if la.enabled:
            allocator = None
            if la.allocator is not None:
                allocator = registry("allocator").build(PluginSpec(name=la.allocator), sim.ctx)
            offsets = candidate_offsets(
                la.num_directions, la.step_fractions, sim.step_max_m, sim.dtype, sim.device
            )
            self.lookahead = Lookahead(sim, offsets, allocator=allocator)

    @property
    def bounded_dim(self) -> int:
        """Entries 1-4 and the time (bounded, in [-1, 1])."""
        sim = self.sim
        extra = 2 * sim.num_users if self.cfg.channel else 0
        extra += 1 if self.cfg.time else 0
        return 2 * sim.num_uavs + 2 * sim.num_users + extra

    @property
    def dim(self) -> int:
        extra = 0
        if self.lookahead is not None:
            extra = self.lookahead.num_candidates - 1 + (2 if self.cfg.lookahead.best_move else 0)
        return self.bounded_dim + extra

    @property
    def low(self) -> float:
        """Lower bound of the bounded entries."""
        return -1.0 if self.cfg.frame == "relative" else 0.0

    def __call__(self) -> torch.Tensor:
        """``(E, U, dim)`` observations of the simulator's current state."""
        sim = self.sim
        e, u = sim.num_envs, sim.num_uavs
        scale = torch.tensor(sim.area_m, dtype=sim.dtype, device=sim.device)
        uav = sim.uav_xy_m / scale  # (E,U,2)
        users = (sim.mob.user_xy_m / scale)[:, None]  # (E,1,K,2)
        relative = self.cfg.frame == "relative"
        if relative:
            users = users - uav[:, :, None]  # (E,U,K,2)
        users = users.expand(-1, u, -1, -1).reshape(e, u, -1)
        parts = [uav]
        if u > 1:
            # Others of UAV i in index order: row i of the (U, U-1) table below.
            idx = torch.tensor(
                [[j for j in range(u) if j != i] for i in range(u)], device=sim.device
            )
            others = uav[:, idx]  # (E,U,U-1,2)
            if relative:
                others = others - uav[:, :, None]
            parts.append(others.reshape(e, u, -1))
        parts.append(users)
        if self.cfg.channel:
            parts.append(self._channel_features())
        if self.cfg.time:
            elapsed = (sim.slot.to(sim.dtype) / sim.horizon).clamp(0.0, 1.0)  # (E,)
            parts.append(elapsed[:, None, None].expand(e, u, 1))
        if self.lookahead is not None:
            score, blocked = self.lookahead.scores()
            parts.append(self.lookahead.map_features(score, blocked).to(sim.dtype))
            self.last_best_move = self.lookahead.best_move(
                score, blocked, pursue_far=self.cfg.lookahead.pursue_far
            ).to(sim.dtype)
            if self.cfg.lookahead.best_move:
                parts.append(self.last_best_move)
        return torch.cat(parts, -1)

    def _channel_features(self) -> torch.Tensor:
        """``(E, U, 2K)``: per user, LoS of the last slot and log10(beta) mapped from
        [-16, -6] to [0, 1] (zeros before the first slot of an episode)."""
        sim = self.sim
        los = sim.record.los.to(sim.dtype)
        gain = sim.record.pathloss_gain.clamp(min=1e-30).log10()
        gain = ((gain + 16.0) / 10.0).clamp(0.0, 1.0) * (sim.slot > 0)[:, None, None]
        return torch.stack([los, gain], -1).reshape(sim.num_envs, sim.num_uavs, -1)
