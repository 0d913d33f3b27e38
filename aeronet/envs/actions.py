"""The action mapping shared by every view: raw policy output -> UAV displacement in metres."""

from __future__ import annotations

import torch

from aeronet.core.kinematics import clip_to_disc


def action_to_displacement(
    action: torch.Tensor, step_max_m: float, deadzone: float = 0.0
) -> torch.Tensor:
    """Map raw actions ``(..., 2)`` onto the disc of radius ``step_max_m = v_max * dt``.

    The raw action is read in units of ``step_max_m`` and clipped radially to the unit disc, so
    every direction reaches full speed, the mapping is the identity inside the disc (PPO's
    Gaussian keeps useful gradients), and ``||a|| <= v_max * dt`` always holds. Non-finite
    entries are treated as zero (a diverged policy hovers instead of poisoning the world).

    ``deadzone`` (a fraction of the unit disc, ``action.deadzone`` in a scenario): a raw action
    shorter than it hovers exactly, a longer one is rescaled radially by
    ``(r - deadzone) / (1 - deadzone)``, so the map stays continuous, reaches full speed at
    ``r = 1`` and a Gaussian policy can hold still without a zero-variance mean.
    """
    action = torch.nan_to_num(action, nan=0.0, posinf=0.0, neginf=0.0)
    unit = clip_to_disc(action, 1.0)
    if deadzone > 0.0:
        r = unit.norm(dim=-1, keepdim=True)
        scale = ((r - deadzone) / (1.0 - deadzone)).clamp(min=0.0) / r.clamp(min=1e-12)
        unit = unit * scale
    return unit * step_max_m
