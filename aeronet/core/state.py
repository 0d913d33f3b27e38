"""The simulator's persistent tensors. Every tensor's first dimension is the environment E.

The simulator writes into these tensors in place (``copy_``), never rebinding them, so that
views handed out (the PettingZoo env, the rsl-rl adapter) stay valid and rsl-rl's
``torch.inference_mode()`` rollouts can update them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class SlotRecord:
    """What happened in each environment's last slot.

    Attributes (``E`` envs, ``U`` UAVs, ``K`` users):
        los: ``(E,U,K)`` bool, True = line of sight.
        pathloss_gain: ``(E,U,K)`` beta_k (linear).
        fading_power: ``(E,U,K)`` |g_k|^2.
        serving_uav: ``(E,K)`` int64 index of the UAV serving each user.
        bandwidth_hz, power_w, slack_bps, rate_bps: ``(E,K)`` allocation of each user by its
            serving UAV; ``rate_bps`` is the delivered rate.
        planned_rate_bps: ``(E,K)`` the allocator's rate (= ``rate_bps`` except under
            ``statistical`` CSI, where ``rate_bps = min(planned, rate on |g|^2)``).
        outage: ``(E,K)`` bool, the plan met the user's QoS target and the delivery did not
            (only under ``statistical`` CSI).
        feasible: ``(E,U)`` bool, every served user of the UAV met ``R >= R_min - s``.
        reward: ``(E,U)`` reward of the slot.
        displacement_m: ``(E,U,2)`` the UAV move actually made (after all motion rules).
    """

    los: torch.Tensor
    pathloss_gain: torch.Tensor
    fading_power: torch.Tensor
    serving_uav: torch.Tensor
    bandwidth_hz: torch.Tensor
    power_w: torch.Tensor
    slack_bps: torch.Tensor
    rate_bps: torch.Tensor
    planned_rate_bps: torch.Tensor
    outage: torch.Tensor
    feasible: torch.Tensor
    reward: torch.Tensor
    displacement_m: torch.Tensor

    @classmethod
    def zeros(
        cls, num_envs: int, num_uavs: int, num_users: int, device: torch.device, dtype: torch.dtype
    ) -> SlotRecord:
        e, u, k = num_envs, num_uavs, num_users

        def z(*shape: int, dt: torch.dtype = dtype) -> torch.Tensor:
            return torch.zeros(shape, dtype=dt, device=device)

        return cls(
            los=z(e, u, k, dt=torch.bool),
            pathloss_gain=z(e, u, k),
            fading_power=z(e, u, k),
            serving_uav=z(e, k, dt=torch.int64),
            bandwidth_hz=z(e, k),
            power_w=z(e, k),
            slack_bps=z(e, k),
            rate_bps=z(e, k),
            planned_rate_bps=z(e, k),
            outage=z(e, k, dt=torch.bool),
            feasible=torch.ones((e, u), dtype=torch.bool, device=device),
            reward=z(e, u),
            displacement_m=z(e, u, 2),
        )

    def assign(self, other: SlotRecord, mask: torch.Tensor | None = None) -> None:
        """Copy ``other`` into ``self`` in place (only rows in ``mask (E,)`` if given)."""
        for f in fields(self):
            dst, src = getattr(self, f.name), getattr(other, f.name)
            if mask is None:
                dst.copy_(src)
            else:
                m = mask.reshape((-1,) + (1,) * (dst.dim() - 1))
                dst.copy_(torch.where(m, src.to(dst.dtype), dst))

    def as_dict(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}
