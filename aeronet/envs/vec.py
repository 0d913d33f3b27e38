"""rsl-rl ``VecEnv`` adapter: E simulated worlds x U UAVs flattened to E*U policy rows.

Row ``e * U + u`` is UAV u of environment e (parameter sharing across UAVs). Every row's
observation is its UAV's view (eq. 13), its reward that UAV's reward; the done flags repeat
the environment's. Finished environments are reset inside :meth:`step`, as rsl-rl expects,
and ``extras["time_outs"]`` marks horizon ends so PPO bootstraps them.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from aeronet.core.simulator import Simulator
from aeronet.envs.actions import policy_displacement, unit_disc


class EpisodeTracker:
    """Running per-environment episode sums; finished episodes go into a bounded history."""

    KEYS = ("reward", "sum_rate_bps", "jain", "qos_satisfaction", "infeasible")

    def __init__(self, num_envs: int, device: torch.device, history: int = 200) -> None:
        self.sums = {
            k: torch.zeros(num_envs, dtype=torch.float64, device=device) for k in self.KEYS
        }
        self.length = torch.zeros(num_envs, dtype=torch.float64, device=device)
        # Per-slot means since the last read (training curves need a value every iteration,
        # also when no episode ended in it).
        self.window = {k: torch.zeros((), dtype=torch.float64, device=device) for k in self.KEYS}
        self.window_slots = 0
        self.finished: deque[dict[str, float]] = deque(maxlen=history)

    def add(self, values: dict[str, torch.Tensor], done: torch.Tensor) -> dict[str, float]:
        """Accumulate one slot ``(E,)`` per key; return the means of episodes ending now."""
        for k in self.KEYS:
            self.sums[k].add_(values[k].to(torch.float64))
            self.window[k].add_(values[k].to(torch.float64).mean())
        self.window_slots += 1
        self.length.add_(1.0)
        out: dict[str, float] = {}
        if bool(done.any()):
            n = self.length[done]
            ended = {
                "return": self.sums["reward"][done],
                **{f"mean_{k}": self.sums[k][done] / n for k in self.KEYS},
                "length": n,
            }
            for i in range(int(done.sum())):
                self.finished.append({k: float(v[i]) for k, v in ended.items()})
            out = {k: float(v.mean()) for k, v in ended.items()}
            for k in self.KEYS:
                self.sums[k].masked_fill_(done, 0.0)
            self.length.masked_fill_(done, 0.0)
        return out

    def pop_window(self) -> dict[str, float]:
        """Per-slot means of every key since the last call (then start a new window)."""
        n = max(self.window_slots, 1)
        out = {k: float(v) / n for k, v in self.window.items()}
        for v in self.window.values():
            v.zero_()
        self.window_slots = 0
        return out

    def recent_mean(self, key: str = "return") -> float:
        if not self.finished:
            return float("nan")
        return sum(ep[key] for ep in self.finished) / len(self.finished)


class AeroNetVecEnv(VecEnv):
    """An rsl-rl ``VecEnv`` over one :class:`Simulator`."""

    def __init__(
        self, sim: Simulator, cfg: dict[str, Any] | None = None, correction_weight: float = 0.0
    ) -> None:
        """``correction_weight``: ``train.correction_weight`` (training-only reward shaping of
        a residual action; 0, or a displacement action, gives the world's own rewards)."""
        self.sim = sim
        residual = sim.scenario.action.mode == "residual"
        self.correction_weight = float(correction_weight) if residual else 0.0
        self.num_uavs = sim.num_uavs
        self.num_envs = sim.num_envs * sim.num_uavs
        self.num_actions = 2
        self.max_episode_length = sim.horizon
        self.device = sim.device
        self.cfg = cfg or {"scenario": sim.scenario.name}
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.tracker = EpisodeTracker(sim.num_envs, self.device)
        self._obs = torch.zeros(
            (self.num_envs, sim.obs_dim), dtype=torch.float32, device=self.device
        )
        self._refresh()

    def _refresh(self) -> None:
        self._obs.copy_(self.sim.observations().reshape(self.num_envs, -1).to(torch.float32))
        self.episode_length_buf.copy_(self.sim.slot.repeat_interleave(self.num_uavs))

    def get_observations(self) -> TensorDict:
        obs = self._obs.clone()
        return TensorDict(
            {"policy": obs, "critic": obs}, batch_size=[self.num_envs], device=self.device
        )

    def reset(self) -> TensorDict:
        self.sim.reset()
        self._refresh()
        return self.get_observations()

    def advance(
        self, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """One slot of every environment, without the episode bookkeeping of :meth:`step`.

        ``actions (E*U, 2)`` raw policy outputs. Returns ``rewards (E*U,)`` float32, ``dones``
        and ``time_outs (E*U,)`` bool, the slot's :meth:`Simulator.metrics` ``(E,)`` per key
        and ``done (E,)`` bool; finished environments are then reset and the observations
        refreshed (:meth:`get_observations`). A shard of the collection workers
        (:mod:`aeronet.envs.sharded`) runs this; their parent keeps the one episode tracker."""
        e, u = self.sim.num_envs, self.num_uavs
        disp = policy_displacement(
            actions.reshape(e, u, 2), self.sim, self.sim.scenario.action, self.sim.observer
        )
        res = self.sim.step(disp)
        metrics = self.sim.metrics()  # fresh tensors: the reset below leaves them as they are
        done = res.terminated | res.truncated
        rewards = res.reward.reshape(-1).to(torch.float32)
        if self.correction_weight > 0.0:
            # Training-only shaping: a correction costs its squared length in units of the
            # unit disc, so noise in PPO's advantages cannot drift the mean off greedy for free.
            unit = unit_disc(actions)
            rewards = rewards - self.correction_weight * unit.pow(2).sum(-1).to(torch.float32)
        time_outs = res.truncated.repeat_interleave(u)
        dones = done.repeat_interleave(u)
        if bool(done.any()):
            self.sim.reset(done)
        self._refresh()
        return rewards, dones, time_outs, metrics, done

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """``actions (E*U, 2)`` raw policy outputs -> obs, rewards ``(E*U,)``, dones, extras."""
        rewards, dones, time_outs, metrics, done = self.advance(actions)
        return (
            self.get_observations(),
            rewards,
            dones,
            episode_extras(self.tracker, metrics, done, time_outs),
        )


def episode_extras(
    tracker: EpisodeTracker,
    metrics: dict[str, torch.Tensor],
    done: torch.Tensor,
    time_outs: torch.Tensor,
) -> dict[str, Any]:
    """rsl-rl's ``extras`` of one slot: ``time_outs``, and the means of the episodes that
    ended (``log``), after adding the slot's ``metrics (E,)`` to ``tracker``."""
    finished = tracker.add(metrics, done)
    extras: dict[str, Any] = {"time_outs": time_outs}
    if finished:
        extras["log"] = {f"/episode/{k}": v for k, v in finished.items()}
    return extras
