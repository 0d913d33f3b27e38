"""The action mapping shared by every view: raw policy output -> UAV displacement in metres."""

from __future__ import annotations

import torch

from aeronet.core.kinematics import clip_to_disc


def action_to_displacement(action: torch.Tensor, step_max_m: float) -> torch.Tensor:
    """Map raw actions ``(..., 2)`` onto the disc of radius ``step_max_m = v_max * dt``.

    The raw action is read in units of ``step_max_m`` and clipped radially to the unit disc, so
    every direction reaches full speed, the mapping is the identity inside the disc (PPO's
    Gaussian keeps useful gradients), and ``||a|| <= v_max * dt`` always holds. Non-finite
    entries are treated as zero (a diverged policy hovers instead of poisoning the world).
    """
    action = torch.nan_to_num(action, nan=0.0, posinf=0.0, neginf=0.0)
    return clip_to_disc(action, 1.0) * step_max_m
