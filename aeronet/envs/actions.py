"""The action mapping shared by every view: raw policy output -> UAV displacement in metres."""

from __future__ import annotations

from typing import Any

import torch

from aeronet.core.kinematics import clip_to_disc


def unit_disc(action: torch.Tensor) -> torch.Tensor:
    """Raw actions ``(..., 2)`` read in units of ``v_max * dt``: non-finite entries as zero (a
    diverged policy hovers instead of poisoning the world), then clipped radially to the unit
    disc."""
    return clip_to_disc(torch.nan_to_num(action, nan=0.0, posinf=0.0, neginf=0.0), 1.0)


def action_to_displacement(
    action: torch.Tensor,
    step_max_m: float,
    deadzone: float = 0.0,
    base_unit: torch.Tensor | None = None,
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

    ``base_unit`` ``(..., 2)`` (``action.mode: residual``): a move in units of ``step_max_m``
    that the (dead-zoned, unit-disc) action is added to, the sum clipped to the unit disc again;
    with the look-ahead's best move as the base, a zero action flies the look-ahead's decision.
    """
    unit = unit_disc(action)
    if deadzone > 0.0:
        r = unit.norm(dim=-1, keepdim=True)
        scale = ((r - deadzone) / (1.0 - deadzone)).clamp(min=0.0) / r.clamp(min=1e-12)
        unit = unit * scale
    if base_unit is not None:
        unit = clip_to_disc(unit + base_unit.to(unit.dtype), 1.0)
    return unit * step_max_m


def policy_displacement(raw: torch.Tensor, sim: Any, action: Any, observer: Any) -> torch.Tensor:
    """``(E, U, 2)`` raw policy actions -> displacements [m] as the action config says.

    ``action`` is an :class:`~aeronet.config.ActionConfig`; ``observer`` the
    :class:`~aeronet.core.observation.Observer` whose latest call produced the policy's input
    (in residual mode its best move of that state is the base of the action).
    """
    base = None
    if action.mode == "residual":
        base = observer.last_best_move
        if base is None:
            raise RuntimeError(
                "action.mode 'residual': the observer has no look-ahead best move; observe "
                "the state (with observation.lookahead.enabled) before acting on it"
            )
    return action_to_displacement(raw, sim.step_max_m, action.deadzone, base_unit=base)
