"""Benchmark of the batched radio front end: geometric LoS + path loss and fading.

Builds the paper city from ``scenarios/paper.yaml``'s city section (the ITU-R P.1410 grid,
alpha=0.3, beta=500, gamma=15, seed 7: 49 buildings), one UAV at the scenario's altitude and
K = 22 ground users per environment at random free positions, and times one slot of
``GeometricLoS.los`` and ``RicianRayleighChannel.sample`` for several batch sizes E.

    python benchmarks/bench_channel.py [--envs 1 64 1024] [--repeats 50] [--threads 2] [--compile]

``--compile`` (or ``AERONET_COMPILE=1``) runs the LoS slab stage compiled by ``torch.compile``
(its one-off compile time is reported apart, not in the timings).

Reports per batched step: milliseconds, environment-steps per second (E / time) and links per
second (E * U * K / time).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

import torch
import yaml

from aeronet.channel.fading import RicianRayleighChannel
from aeronet.channel.los_geometric import GeometricLoS
from aeronet.city import geometry
from aeronet.city.geometry import CityGeometry
from aeronet.city.itu_p1410 import ItuP1410City
from aeronet.config import Scenario
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, UserLayout, WorldSpec

ROOT = Path(__file__).resolve().parents[1]


def build(scenario: Scenario) -> tuple[BuildContext, CityGeometry]:
    assert scenario.city.name == "itu_p1410", "the benchmark city is the paper's P.1410 grid"
    city_model = ItuP1410City(ItuP1410City.Params.model_validate(scenario.city.params))
    area = tuple(scenario.world.area_m)
    geo = CityGeometry.from_buildings(city_model.buildings(area))
    users = scenario.users
    layout = UserLayout(users.num_groups, users.group_size, users.num_individuals)
    world = WorldSpec(area, scenario.world.dt_s, scenario.world.horizon_slots,
                      scenario.uav.altitude_m, scenario.uav.count, layout)  # fmt: skip
    return BuildContext(world=world, city=geo), geo


def free_users(
    geo: CityGeometry, num_envs: int, k: int, area: tuple, gen: torch.Generator
) -> torch.Tensor:
    """``(E, K, 2)`` uniform positions outside every footprint (rejection sampling)."""
    xy = torch.rand(num_envs, k, 2, generator=gen) * torch.tensor(area)
    for _ in range(50):
        bad = geo.contains(xy)
        if not bool(bad.any()):
            break
        xy[bad] = torch.rand(int(bad.sum()), 2, generator=gen) * torch.tensor(area)
    return xy


def time_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.yaml"))
    ap.add_argument("--compile", action="store_true", help="torch.compile the LoS slab stage")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.compile:
        geometry.set_compiled(True)
    scenario = Scenario.model_validate(yaml.safe_load(Path(args.scenario).read_text()))
    ctx, geo = build(scenario)
    los_model = GeometricLoS(GeometricLoS.Params(), ctx)
    channel = RicianRayleighChannel(
        RicianRayleighChannel.Params.model_validate(scenario.channel.model.params), ctx
    )
    u, k = scenario.uav.count, scenario.users.num_users
    compiled = bool(geometry._FUSED["enabled"])
    if compiled:  # compile (or load from the on-disk cache) before timing
        t0 = time.perf_counter()
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        bench_envs(los_model, channel, geo, scenario, 64, 1, torch.Generator().manual_seed(1))
        print(f"torch.compile warm-up: {time.perf_counter() - t0:.1f} s")
    print(f"city: {geo.num_buildings} buildings, {geo.num_pieces} convex pieces; U={u}, K={k}; "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"LoS {'compiled' if compiled else 'eager'}")  # fmt: skip
    print(
        f"{'E':>6} {'LoS ms':>8} {'chan ms':>8} {'both ms':>8} {'env-steps/s':>12} {'links/s':>10}"
    )
    gen = torch.Generator().manual_seed(0)
    for e in args.envs:
        t_los, t_ch, t_both = bench_envs(los_model, channel, geo, scenario, e, args.repeats, gen)
        steps = e / (t_both * 1e-3)
        print(f"{e:>6} {t_los:>8.3f} {t_ch:>8.3f} {t_both:>8.3f} {steps:>12,.0f} "
              f"{steps * u * k:>10.3g}")  # fmt: skip


def bench_envs(
    los_model: GeometricLoS,
    channel: RicianRayleighChannel,
    geo: CityGeometry,
    scenario: Scenario,
    e: int,
    repeats: int,
    gen: torch.Generator,
) -> tuple[float, float, float]:
    """Median ms of one batched LoS call, one channel call, and one slot of both, for E = e."""
    u, k = scenario.uav.count, scenario.users.num_users
    area = tuple(scenario.world.area_m)
    user = torch.cat([free_users(geo, e, k, area, gen), torch.zeros(e, k, 1)], -1)
    uav_xy = torch.rand(e, u, 2, generator=gen) * torch.tensor(area)
    uav = torch.cat([uav_xy, torch.full((e, u, 1), scenario.uav.altitude_m)], -1)
    rng = BatchedRNG(e)
    rng.reseed(torch.arange(e))
    los = los_model.los(uav, user, rng)

    def step_both() -> None:
        rng.advance()
        channel.sample(uav, user, los_model.los(uav, user, rng), rng)

    return (
        time_ms(lambda: los_model.los(uav, user, rng), repeats),
        time_ms(lambda: channel.sample(uav, user, los, rng), repeats),
        time_ms(step_both, repeats),
    )


if __name__ == "__main__":
    main()
