"""World-steps per second: mobility + LoS + channel (K = 22, the paper city), batched vs a loop.

A world-step is one slot of one environment: the UAV move (motion rules), the users' hybrid
mobility with join/leave, the geometric LoS of every link and the path loss + fading draw.
The allocation is benchmarked apart (bench_allocation.py, bench_env.py). The baseline is a
plain single-environment Python/numpy implementation of the same model
(``benchmarks/numpy_world.py``: one world per object, numpy over buildings and links, Python
loops over movers), and,
for reference, the batched simulator at E = 1. Everything is measured in this one run and
printed side by side.

    python benchmarks/bench_world.py [--threads 2] [--seconds 3] [--envs 1 64 1024]
        [--set key=value ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_world import NumpyWorld  # noqa: E402


def world_step(sim: Simulator, disp: torch.Tensor) -> None:
    """One slot of every environment without the allocator."""
    sim.move_world(disp)
    uav = torch.cat(
        [sim.uav_xy_m, torch.full_like(sim.uav_xy_m[..., :1], sim.scenario.uav.altitude_m)], -1
    )
    users = torch.cat(
        [
            sim.mob.user_xy_m,
            torch.full_like(sim.mob.user_xy_m[..., :1], sim.scenario.users.height_m),
        ],
        -1,
    )
    los = sim.los_model.los(uav, users, sim.rng)
    sim.channel.sample(uav, users, los, sim.rng)
    sim.rng.advance()


def rate(fn, seconds: float) -> float:
    """Calls per second of ``fn`` over about ``seconds`` (after three warm-up calls: the
    city's query indices are built on first use)."""
    for _ in range(3):
        fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def displacements(e: int, u: int, step_m: float, seed: int = 0) -> list[torch.Tensor]:
    """A cycle of 16 random UAV displacements ``(E, U, 2)`` (the UAVs move)."""
    gen = torch.Generator().manual_seed(seed)
    return [(torch.rand(e, u, 2, generator=gen) * 2 - 1) * step_m for _ in range(16)]


def numpy_loop_rate(scenario, seconds: float) -> float:
    """World-steps/s of the single-env numpy implementation on the scenario's city."""
    sim = Simulator(scenario, num_envs=1)
    city = sim.city
    boxes = city.bbox_m.double().numpy()
    heights = city.height_m.double().numpy()
    world = NumpyWorld(scenario, boxes, heights, seed=0)
    gen = np.random.default_rng(1)
    step = sim.step_max_m

    def one() -> None:
        world.step(gen.uniform(-step, step, 2))

    return rate(one, seconds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--set", nargs="*", default=[], help="scenario overrides, key=value")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # The allocator is not part of a world-step (see bench_allocation.py).
    scenario = load_scenario(
        ROOT / "scenarios" / "paper.yaml", ["allocation.allocator.name=equal", *args.set]
    )
    print(
        f"torch {torch.__version__}, {args.threads} threads, K = {scenario.users.num_users}, "
        f"U = {scenario.uav.count}; UAVs move (random displacements)"
    )
    loop = numpy_loop_rate(scenario, args.seconds)
    print(f"single-env Python/numpy loop (benchmarks/numpy_world.py): {loop:,.0f} world-steps/s")
    print(f"{'E':>6} {'batched steps/s':>16} {'world-steps/s':>14} {'x numpy loop':>13} "
          f"{'x batched E=1':>14}")  # fmt: skip
    base_e1 = None
    for e in args.envs:
        sim = Simulator(scenario, num_envs=e)
        disps = displacements(e, sim.num_uavs, sim.step_max_m)

        def one(sim: Simulator = sim, disps: list = disps, i: list = [0]) -> None:  # noqa: B006
            world_step(sim, disps[i[0] % len(disps)])
            i[0] += 1

        batched = rate(one, args.seconds)
        ws = batched * e
        if e == 1:
            base_e1 = ws
        rel = f"{ws / base_e1:>14.1f}" if base_e1 else f"{'-':>14}"
        print(f"{e:>6} {batched:>16.1f} {ws:>14,.0f} {ws / loop:>13.1f} {rel}")
    print("(contended machines: compare the ratios of one run; re-measure absolute figures idle)")


if __name__ == "__main__":
    main()
