"""Run any planner on fixed seeds and collect per-slot metrics and traces.

Every planner of a comparison sees the same episode seeds, hence the same city, the same user
trajectories (users do not react to the UAV) and the same fading streams. Episodes are batched:
``num_envs`` seeds run side by side in one simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from aeronet.config import PluginSpec, Scenario
from aeronet.core.simulator import Simulator
from aeronet.planners.base import make_planner

#: Per-slot arrays of a trace (the README documents them), with their per-slot shapes.
TRACE_FIELDS = (
    "uav_xy",  # (U,2) m
    "user_xy",  # (K,2) m
    "group",  # (K,) int, -1 = individual
    "rp_xy",  # (G,2) m
    "serving_uav",  # (K,) int
    "los",  # (K,) bool, link to the serving UAV
    "pathloss_gain",  # (K,) beta_k to the serving UAV
    "fading_power",  # (K,) |g_k|^2 to the serving UAV
    "bandwidth_hz",  # (K,)
    "power_w",  # (K,)
    "slack_bps",  # (K,)
    "rate_bps",  # (K,) delivered
    "planned_rate_bps",  # (K,) the allocator's rate (= rate_bps except under statistical CSI)
    "outage",  # (K,) bool, plan met QoS, delivery did not (statistical CSI)
    "feasible",  # () bool, every UAV's allocation met QoS (with slack)
    "reward",  # (U,)
    "alive",  # () bool, the episode had not terminated before this slot
)


@dataclass
class Rollout:
    """Per-slot arrays ``(S, N, ...)`` for S seeds and N slots, plus the scenario scalars."""

    planner: str
    seeds: list[int]
    arrays: dict[str, np.ndarray]
    scalars: dict[str, Any]

    def trace(self, i: int) -> dict[str, np.ndarray]:
        """Seed i's trace: every field ``(N, ...)`` plus the scalars."""
        out = {k: v[i] for k, v in self.arrays.items()}
        out.update({k: np.asarray(v) for k, v in self.scalars.items()})
        return out


def scenario_scalars(scenario: Scenario) -> dict[str, Any]:
    a = scenario.allocation
    return {
        "dt_s": scenario.world.dt_s,
        "altitude_m": scenario.uav.altitude_m,
        "v_max_mps": scenario.uav.speed_max_mps,
        "area_m": np.asarray(scenario.world.area_m, dtype=np.float64),
        "bandwidth_max_hz": a.bandwidth_max_hz,
        "power_max_w": a.power_max_w,
        "rate_min_bps": a.rate_min_bps,
        "fronthaul_bps": a.fronthaul_bps,
        "noise_psd_w_per_hz": scenario.channel.noise_psd_w_per_hz,
        "csi": scenario.channel.csi,  # a 0-d unicode array in the .npz (no pickle needed)
    }


def _serving(x: torch.Tensor, serving: torch.Tensor) -> torch.Tensor:
    """Pick ``x (E,U,K)`` at the serving UAV of each user -> ``(E,K)``."""
    return torch.gather(x, 1, serving[:, None, :]).squeeze(1)


def _snapshot(sim: Simulator, alive: torch.Tensor) -> dict[str, torch.Tensor]:
    r = sim.record
    return {
        "uav_xy": sim.uav_xy_m.clone(),
        "user_xy": sim.mob.user_xy_m.clone(),
        "group": sim.mob.user_group.clone(),
        "rp_xy": sim.mob.rp_xy_m.clone(),
        "serving_uav": r.serving_uav.clone(),
        "los": _serving(r.los, r.serving_uav),
        "pathloss_gain": _serving(r.pathloss_gain, r.serving_uav),
        "fading_power": _serving(r.fading_power, r.serving_uav),
        "bandwidth_hz": r.bandwidth_hz.clone(),
        "power_w": r.power_w.clone(),
        "slack_bps": r.slack_bps.clone(),
        "rate_bps": r.rate_bps.clone(),
        "planned_rate_bps": r.planned_rate_bps.clone(),
        "outage": r.outage.clone(),
        "feasible": r.feasible.all(-1),
        "reward": r.reward.clone(),
        "alive": alive.clone(),
    }


def rollout(
    scenario: Scenario,
    planner: PluginSpec | str,
    seeds: Sequence[int],
    num_envs: int | None = None,
    planner_params: dict[str, Any] | None = None,
    device: str | None = None,
    on_slot: Callable[[int], None] | None = None,
) -> Rollout:
    """Fly ``planner`` on every seed for the scenario's horizon; returns the per-slot arrays.

    ``planner_params`` override the planner's params (e.g. ``policy_path`` for ``ppo``).
    ``on_slot(n)`` is called after every batched slot (progress bars).
    """
    spec = PluginSpec(name=planner) if isinstance(planner, str) else planner
    seeds = [int(s) for s in seeds]
    batch = min(num_envs or len(seeds), len(seeds))
    chunks: list[dict[str, np.ndarray]] = []
    sim: Simulator | None = None
    for start in range(0, len(seeds), batch):
        chunk = seeds[start : start + batch]
        if sim is None or sim.num_envs != len(chunk):
            sim = Simulator(scenario, num_envs=len(chunk), device=device)
        sim.reset(seeds=torch.tensor(chunk, dtype=torch.int64, device=sim.device))
        chunks.append(_fly(sim, [make_planner(spec, sim, **(planner_params or {}))], on_slot))
    arrays = {k: np.concatenate([c[k] for c in chunks], 0) for k in TRACE_FIELDS}
    return Rollout(spec.name, seeds, arrays, scenario_scalars(scenario))


def _fly(
    sim: Simulator,
    agents: list[Any],
    on_slot: Callable[[int], None] | None = None,
    memo: Any = None,
) -> dict[str, np.ndarray]:
    """Fly the reset ``sim`` for its scenario's horizon, agent ``i`` moving the ``i``-th of
    ``len(agents)`` equal blocks of environments; the per-slot arrays ``(E, N, ...)``. With a
    ``memo`` (:class:`~aeronet.core.lookahead.LookaheadMemo`), it is cleared before every
    slot's planners act."""
    every = torch.ones(sim.num_envs, dtype=torch.bool, device=sim.device)
    for agent in agents:
        agent.reset(every)
    n = sim.num_envs // len(agents)
    alive = every.clone()
    slots = []
    with torch.no_grad():
        for t in range(sim.horizon):
            if memo is not None:
                memo.clear()  # a new state: its maps are scored once, by the first planner
            moves = [agent.act() for agent in agents]
            if len(moves) > 1:  # each planner's move on its own block
                moves = [torch.cat([m[i * n : (i + 1) * n] for i, m in enumerate(moves)])]
            res = sim.step(moves[0])
            slots.append(_snapshot(sim, alive))
            alive = alive & ~res.terminated
            if on_slot is not None:
                on_slot(t)
    return {k: torch.stack([s[k] for s in slots], 1).cpu().numpy() for k in TRACE_FIELDS}


def rollout_joint(
    scenario: Scenario,
    planners: Sequence[tuple[PluginSpec | str, dict[str, Any] | None]],
    seeds: Sequence[int],
    device: str | None = None,
) -> list[Rollout]:
    """Fly several planners on the same seeds side by side in one simulator: planner ``i``
    ``(spec, params)`` on environments ``[i S, (i + 1) S)`` for ``S`` seeds. Returns one
    :class:`Rollout` per planner, bit for bit the one :func:`rollout` gives it alone (the
    simulator and every planner are batch-invariant: an environment's trajectory does not
    depend on the environments beside it).

    Every planner acts on the whole batch and keeps its own block's moves; the look-ahead
    maps of a slot are scored once for all of them (:class:`~aeronet.core.lookahead.
    LookaheadMemo`): ``ppo``'s observation and ``greedy_far`` score the same candidates, and
    ``greedy``'s are a subset (shared where the candidate worlds draw nothing, as with the
    geometric LoS). For small batches, whose slots cost per-operation overhead
    rather than arithmetic, two planners then cost about one.
    """
    from aeronet.core.lookahead import LookaheadMemo, candidates_draw

    specs = [PluginSpec(name=p) if isinstance(p, str) else p for p, _ in planners]
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    sim = Simulator(scenario, num_envs=len(specs) * n, device=device)
    sim.reset(seeds=torch.tensor(seeds * len(specs), dtype=torch.int64, device=sim.device))
    agents = [
        make_planner(spec, sim, **(params or {})) for spec, (_, params) in zip(specs, planners)
    ]
    # a subset of a map is its columns only where no candidate's link draws (see the memo)
    memo = sim.lookahead_memo = LookaheadMemo(subsets=not candidates_draw(sim))
    try:
        arrays = _fly(sim, agents, memo=memo)
    finally:
        memo.clear()
        sim.lookahead_memo = None
    scalars = scenario_scalars(scenario)
    return [
        Rollout(spec.name, seeds, {k: v[i * n : (i + 1) * n] for k, v in arrays.items()}, scalars)
        for i, spec in enumerate(specs)
    ]


def summarize(ro: Rollout) -> dict[str, float]:
    """Means over seeds and live slots: reward, sum rate, Jain, QoS satisfaction, infeasible
    slot share, outage share (of users per slot)."""
    alive = ro.arrays["alive"].astype(bool)  # (S,N)
    rate = ro.arrays["rate_bps"].astype(np.float64)  # (S,N,K)
    k = rate.shape[-1]
    total = rate.sum(-1)
    jain = total**2 / np.maximum(k * (rate**2).sum(-1), 1e-30)
    qos = (rate >= ro.scalars["rate_min_bps"] * (1 - 1e-4)).mean(-1)
    reward = ro.arrays["reward"].astype(np.float64).sum(-1)

    def mean(x: np.ndarray) -> float:
        return float(x[alive].mean()) if alive.any() else float("nan")

    return {
        "mean_reward": mean(reward),
        "mean_return": float((reward * alive).sum(-1).mean()),
        "mean_sum_rate_mbps": mean(total) / 1e6,
        "jain": mean(jain),
        "qos_satisfaction": mean(qos),
        "infeasible_share": mean(1.0 - ro.arrays["feasible"].astype(np.float64)),
        # users per slot whose plan met QoS but whose delivery missed it (statistical CSI)
        "outage_share": mean(ro.arrays["outage"].astype(np.float64).mean(-1)),
        "episodes": float(len(ro.seeds)),
    }


def save_traces(ro: Rollout, out_dir: str | Path) -> list[Path]:
    """One ``<planner>_seed<k>.npz`` per episode (schema: README, 'Traces')."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, seed in enumerate(ro.seeds):
        p = out / f"{ro.planner}_seed{seed}.npz"
        np.savez_compressed(p, **ro.trace(i))
        paths.append(p)
    return paths
