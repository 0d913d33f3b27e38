"""Batched mobility throughput on the paper's world (K = 22 users, G = 3 groups, 300 m x 300 m).

Prints, for E = 1, 64 and 1024 environments, the time of one batched ``HybridRpgm.step`` and
the environment-steps per second it gives, with ``torch.set_num_threads(2)`` (the CPU budget
of the project). The city is the ITU-R P.1410 grid of ``scenarios/paper.yaml`` when
``aeronet.city.itu_p1410`` is available, else a hand-made grid of 24.5 m blocks with 20 m
streets. Usage::

    python benchmarks/bench_mobility.py [--envs 1 64 1024] [--slots 200] [--threads 2]
"""

from __future__ import annotations

import argparse
import math
import time

import torch
from shapely.geometry import box

from aeronet.city.geometry import CityGeometry
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, Building, UserLayout, WorldSpec
from aeronet.mobility.hybrid import HybridRpgm

AREA_M = (300.0, 300.0)


def paper_buildings() -> tuple[list[Building], str]:
    """The paper city's buildings, and where they came from."""
    try:
        from aeronet.city.itu_p1410 import ItuP1410City

        city = ItuP1410City(ItuP1410City.Params(alpha=0.3, beta=500.0, gamma_m=15.0, seed=7))
        return city.buildings(AREA_M), "ITU-R P.1410 grid (alpha 0.3, beta 500, gamma 15, seed 7)"
    except ImportError:
        width, street = 24.5, 20.0
        n = int((AREA_M[0] + street) // (width + street))
        margin = (AREA_M[0] - n * width - (n - 1) * street) / 2
        out = []
        for i in range(n):
            for j in range(n):
                x0, y0 = margin + i * (width + street), margin + j * (width + street)
                out.append(Building(box(x0, y0, x0 + width, y0 + width), 10.0 + (i * n + j) % 30))
        return out, f"hand-made {n}x{n} grid of {width} m blocks, {street} m streets"


def bench(model: HybridRpgm, num_envs: int, slots: int, repeats: int = 3) -> float:
    """Best seconds per batched step over ``repeats`` runs of ``slots`` slots."""
    rng = BatchedRNG(num_envs)
    rng.reseed(torch.arange(num_envs, dtype=torch.int64))
    state = model.reset(num_envs, rng)
    for _ in range(10):  # warm-up
        state = model.step(state, rng)
        rng.advance()
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(slots):
            state = model.step(state, rng)
            rng.advance()
        best = min(best, (time.perf_counter() - start) / slots)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--slots", type=int, default=200)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    buildings, source = paper_buildings()
    city = CityGeometry.from_buildings(buildings)
    world = WorldSpec(
        area_m=AREA_M,
        dt_s=1.0,
        horizon_slots=120,
        altitude_m=100.0,
        num_uavs=1,
        layout=UserLayout(num_groups=3, group_size=4, num_individuals=10),
    )
    model = HybridRpgm(HybridRpgm.Params(), BuildContext(world=world, city=city))
    print(f"city: {source}, {len(buildings)} buildings; torch {torch.__version__}, "
          f"{args.threads} threads")  # fmt: skip
    for num_envs in args.envs:
        slots = max(20, args.slots if num_envs < 1024 else args.slots // 2)
        sec = bench(model, num_envs, slots)
        print(f"E={num_envs:5d}: {sec * 1e3:8.3f} ms per batched step, "
              f"{num_envs / sec:10.0f} env-steps/s, {1 / sec:8.1f} batched steps/s")  # fmt: skip


if __name__ == "__main__":
    main()
