"""Greedy one-step look-ahead: try candidate moves, keep the one with the best expected reward.

Candidates are the hover point plus ``num_directions`` headings at each of ``step_fractions``
of ``v_max * dt``. Each candidate is scored with the scenario's own LoS model, allocator and
reward, mean CSI (``E|g|^2 = 1``) and the users held at their current positions (their next
move is unknown to the planner). With several UAVs, each UAV scores its candidates with the
others held still, on the sum of all UAVs' rewards, and all move at once.
"""

from __future__ import annotations

from typing import Any

import torch
from pydantic import Field

from aeronet.core.lookahead import Lookahead, candidate_offsets
from aeronet.interfaces import BuildContext, PluginParams


class Greedy:
    """One-step look-ahead on the expected reward (:mod:`aeronet.core.lookahead`)."""

    class Params(PluginParams):
        num_directions: int = Field(8, ge=1, le=64)
        step_fractions: tuple[float, ...] = Field((1.0, 0.5))

    def __init__(self, params: Params, ctx: BuildContext, sim: Any) -> None:
        self.sim, self.params = sim, params
        offsets = candidate_offsets(
            params.num_directions, params.step_fractions, sim.step_max_m, sim.dtype, sim.device
        )
        self.offsets = offsets  # (C,2)
        self.lookahead = Lookahead(sim, offsets)

    def reset(self, mask: torch.Tensor) -> None:
        pass

    def act(self) -> torch.Tensor:
        score, blocked = self.lookahead.scores()
        # A candidate that flies into a tall building is not reachable: rule it out. A
        # candidate beyond one step is flown toward (the simulator clips the move to the disc).
        return self.offsets[self.lookahead.best_index(score, blocked)]


class GreedyFar(Greedy):
    """Greedy with a view beyond one slot: candidates up to 4 x ``v_max dt`` away, the best
    pursued at full speed along its open chord. The base of ``ppo``'s residual action when
    ``observation.lookahead.pursue_far`` is on (a zero correction flies this planner)."""

    class Params(Greedy.Params):
        step_fractions: tuple[float, ...] = Field((0.5, 1.0, 2.0, 4.0))
