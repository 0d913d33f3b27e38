"""Simulator env-steps/s and PPO iterations/s at large E, on a GPU when there is one.

    python benchmarks/bench_gpu.py [--device cuda] [--envs 16384 65536] [--iterations 3]

On a machine without CUDA it says so and exits 0 (CI never has a GPU). The simulator figure
is the full slot (motion, mobility, LoS, channel, the scenario's allocator, reward).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.train import train_policy

ROOT = Path(__file__).resolve().parents[1]


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--envs", type=int, nargs="+", default=[16384, 65536])
    ap.add_argument("--iterations", type=int, default=3)
    args = ap.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("no CUDA device here: nothing to measure (run this on a GPU machine)")
        return
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml", [f"device={args.device}"])
    print(f"device: {name}, torch {torch.__version__}")
    print(f"{'E':>7} {'env-steps/s':>12} {'PPO it/s':>9} {'samples/s':>10}")
    for e in args.envs:
        sim = Simulator(scenario, num_envs=e)
        disp = torch.zeros((e, 1, 2), device=device)
        for _ in range(3):
            sim.step(disp)
        sync(device)
        t0, n = time.perf_counter(), 10
        for _ in range(n):
            sim.step(disp)
        sync(device)
        steps = n * e / (time.perf_counter() - t0)
        del sim
        with tempfile.TemporaryDirectory() as tmp:
            res = train_policy(scenario, tmp, iterations=args.iterations, num_envs=e)
        it_s = args.iterations / res.wall_s
        samples = it_s * e * scenario.train.num_steps_per_env
        print(f"{e:>7} {steps:>12.0f} {it_s:>9.2f} {samples:>10.0f}")


if __name__ == "__main__":
    main()
