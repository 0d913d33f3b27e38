"""The paper's per-slot reward, eq. (14), as a plugin.

    r[n] = sum_k log(eps + R_k) - lambda sum_k [R_min - R_k]^+
           - eta [sum_k R_k - C_f]^+ - mu ||a||^2

with rates in Mbps and the displacement in metres. The paper writes the QoS penalty as
``[R_min + s_k - R_k]^+``; ``penalty_form: literal`` keeps that form.

With several UAVs the task is cooperative, and ``cooperation`` says what each UAV is paid:

- ``team`` (default): the sum over all UAVs, the same for every UAV (the shared reward of
  cooperative MARL benchmarks such as MPE spread and VMAS);
- ``own``: eq. (14) over the users the UAV serves. It pays a UAV for shedding weak users to
  the others (measured: PPO UAVs flee to the corners of the area);
- ``difference``: the UAV's marginal contribution ``G - G_{-u}`` (Wolpert and Tumer), with the
  counterfactual ``G_{-u}`` = the team reward had UAV u been absent and its users unserved:
  ``own_u + n_u * (lambda * R_min - log(eps))``, ``n_u`` the users it serves. Each served user
  is worth what an unserved one would cost, so shedding users never pays.

With one UAV all three equal ``own`` up to the constant ``K * (lambda R_min - log eps)`` of
``difference``.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import Field

from aeronet.interfaces import BuildContext, PluginParams, SlotOutcome


class PaperReward:
    """Eq. (14): proportional-fair log term minus QoS, fronthaul and action penalties."""

    class Params(PluginParams):
        epsilon_mbps: float = Field(0.01, gt=0, description="eps inside the log [Mbps]")
        qos_weight: float = Field(1.0, ge=0, description="lambda, per Mbps of QoS shortfall")
        fronthaul_weight: float = Field(1.0, ge=0, description="eta, per Mbps above C_f")
        action_weight: float = Field(1e-3, ge=0, description="mu, per m^2 of displacement")
        penalty_form: Literal["shortfall", "literal"] = Field(
            "shortfall", description="[R_min - R]^+ (default) or the paper's [R_min + s - R]^+"
        )
        scale: float = Field(
            1.0, gt=0, description="multiplies the whole reward (PPO is happier near unit scale)"
        )
        terminate_on_infeasible: bool = Field(
            False, description="end the episode on an infeasible slot (the paper's rule)"
        )
        infeasible_penalty: float = Field(
            100.0, ge=0, description="finite stand-in for the paper's -inf, before scaling"
        )
        cooperation: Literal["team", "own", "difference"] = Field(
            "team",
            description="multi-UAV: team = every UAV gets the sum over UAVs; own = its own "
            "users only; difference = its marginal contribution G - G_{-u}",
        )

    def __init__(self, params: Params | None = None, ctx: BuildContext | None = None) -> None:
        self.params = params or self.Params()

    def __call__(self, outcome: SlotOutcome) -> torch.Tensor:
        """``(E, U)`` reward of each UAV; finite for any finite input."""
        p = self.params
        served = outcome.served.to(outcome.rate_bps.dtype)  # (E,U,K)
        rate = outcome.rate_bps * 1e-6 * served
        r_min = outcome.budget.rate_min_bps * 1e-6
        target = torch.full_like(rate, r_min)
        if p.penalty_form == "literal":
            target = target + outcome.slack_bps * 1e-6
        log_term = (torch.log(p.epsilon_mbps + rate) * served).sum(-1)
        shortfall = ((target - rate).clamp(min=0) * served).sum(-1)
        excess = (rate.sum(-1) - outcome.budget.fronthaul_bps * 1e-6).clamp(min=0)
        action = (outcome.displacement_m**2).sum(-1)
        reward = log_term - p.qos_weight * shortfall - p.fronthaul_weight * excess
        reward = reward - p.action_weight * action
        if p.terminate_on_infeasible:
            reward = reward - p.infeasible_penalty * (~outcome.feasible).to(reward.dtype)
        if p.cooperation == "team":
            reward = reward.sum(-1, keepdim=True).expand_as(reward)
        elif p.cooperation == "difference":
            # G - G_{-u}: an absent UAV's users would each score log(eps) - lambda * R_min.
            null_user = math.log(p.epsilon_mbps) - p.qos_weight * r_min
            reward = reward - null_user * served.sum(-1)
        return p.scale * reward

    def terminates(self, outcome: SlotOutcome) -> torch.Tensor:
        """``(E,)`` bool: the episode ends on this slot (only with terminate_on_infeasible)."""
        if not self.params.terminate_on_infeasible:
            return torch.zeros(
                outcome.feasible.shape[0], dtype=torch.bool, device=outcome.feasible.device
            )
        return ~outcome.feasible.all(-1)


class FlyToPoint:
    """A sanity task, not the paper's: ``-||q - target|| / diagonal`` per UAV and slot.

    The first rung of the learning ladder: a PPO policy that observes its own position must
    learn to fly to a fixed point within a few dozen iterations. If it cannot, the learner's
    plumbing (observations, actions, rewards, bootstrapping) is broken, whatever the radio.
    """

    class Params(PluginParams):
        target_m: tuple[float, float] = Field((250.0, 250.0), description="target (x, y) [m]")
        scale: float = Field(1.0, gt=0, description="multiplies the reward")

    def __init__(self, params: Params | None = None, ctx: BuildContext | None = None) -> None:
        self.params = params or self.Params()
        area = ctx.world.area_m if ctx is not None else (300.0, 300.0)
        self.diagonal_m = math.hypot(*area)

    def __call__(self, outcome: SlotOutcome) -> torch.Tensor:
        """``(E, U)`` in ``[-scale, 0]``."""
        if outcome.uav_xy_m is None:
            raise ValueError("fly_to_point needs outcome.uav_xy_m (the UAV positions)")
        target = torch.tensor(
            self.params.target_m, dtype=outcome.uav_xy_m.dtype, device=outcome.uav_xy_m.device
        )
        d = (outcome.uav_xy_m - target).norm(dim=-1)
        return -self.params.scale * d / self.diagonal_m

    def terminates(self, outcome: SlotOutcome) -> torch.Tensor:
        return torch.zeros(
            outcome.feasible.shape[0], dtype=torch.bool, device=outcome.feasible.device
        )
