"""Small kinematic helpers shared by the simulator, the views and the planners."""

from __future__ import annotations

import torch


def clip_to_disc(displacement_m: torch.Tensor, radius_m: float) -> torch.Tensor:
    """Scale each ``(..., 2)`` vector down to length ``<= radius_m`` (direction kept)."""
    norm = displacement_m.norm(dim=-1, keepdim=True)
    scale = torch.where(norm > radius_m, radius_m / norm.clamp(min=1e-12), torch.ones_like(norm))
    return displacement_m * scale
