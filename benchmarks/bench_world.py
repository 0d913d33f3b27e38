"""World-steps per second: mobility + LoS + channel (K = 22, the paper city), batched vs a loop.

A world-step is one slot of one environment: the UAV move (motion rules), the users' hybrid
mobility with join/leave, the geometric LoS of every link and the path loss + fading draw.
The allocation is benchmarked apart (bench_allocation.py). The loop baseline does the same work
with a straightforward per-environment Python loop over E = 1 simulators.

    python benchmarks/bench_world.py [--threads 2] [--seconds 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]


def world_step(sim: Simulator, disp: torch.Tensor) -> None:
    """One slot of every environment without the allocator."""
    sim.move_world(disp)
    uav = torch.cat(
        [sim.uav_xy_m, torch.full_like(sim.uav_xy_m[..., :1], sim.scenario.uav.altitude_m)], -1
    )
    users = torch.cat([sim.mob.user_xy_m, torch.zeros_like(sim.mob.user_xy_m[..., :1])], -1)
    los = sim.los_model.los(uav, users, sim.rng)
    sim.channel.sample(uav, users, los, sim.rng)
    sim.rng.advance()


def rate(fn, seconds: float) -> float:
    fn()  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # The allocator is not part of a world-step (see bench_allocation.py).
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml", ["allocation.allocator.name=equal"])
    print(f"torch {torch.__version__}, {args.threads} threads, K = {scenario.users.num_users}")
    print(
        f"{'E':>6} {'batched steps/s':>16} {'world-steps/s':>14} {'loop world-steps/s':>19} {'ratio':>7}"
    )
    single = Simulator(scenario, num_envs=1)
    d1 = torch.full((1, 1, 2), 3.0)
    loop_one = rate(lambda: world_step(single, d1), args.seconds)  # one env per call
    for e in (1, 64, 1024):
        sim = Simulator(scenario, num_envs=e)
        d = torch.full((e, 1, 2), 3.0)
        batched = rate(lambda sim=sim, d=d: world_step(sim, d), args.seconds)
        print(
            f"{e:>6} {batched:>16.1f} {batched * e:>14.0f} {loop_one:>19.0f} {batched * e / loop_one:>7.1f}"
        )


if __name__ == "__main__":
    main()
