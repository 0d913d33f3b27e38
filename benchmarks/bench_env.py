"""Env-steps per second of the full slot: ``Simulator.step`` + observations, with allocation.

An env-step is one slot of one environment as training sees it: UAV move, users' mobility,
LoS, channel, association, the scenario's allocator on every cell, reward, record, and the
observation (eq. 13). The UAVs move (random displacements). For every (allocator, CSI) pair
it prints env-steps/s side by side with the issue's target, and a breakdown of one slot's time
(stages timed separately in the same run) so it is plain where the time goes.

    python benchmarks/bench_env.py [--envs 256] [--threads 1] [--seconds 3]
        [--allocators qos_heuristic exact] [--csi instantaneous mean] [--profile]

``--profile`` adds torch.profiler's top operators for each case.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
TARGET = {"mean": 50_000, "instantaneous": 30_000}


def make_sim(allocator: str, csi: str, e: int, extra: list[str]) -> Simulator:
    scenario = load_scenario(
        ROOT / "scenarios" / "paper.yaml",
        [f"allocation.allocator.name={allocator}", f"channel.csi={csi}", *extra],
    )
    return Simulator(scenario, num_envs=e)


def displacements(sim: Simulator, n: int = 16) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    shape = (sim.num_envs, sim.num_uavs, 2)
    return [(torch.rand(shape, generator=gen) * 2 - 1) * sim.step_max_m for _ in range(n)]


def env_rate(sim: Simulator, seconds: float) -> float:
    """Env-steps/s of ``sim.step`` + ``sim.observations()`` over about ``seconds``."""
    disps = displacements(sim)
    for i in range(3):  # warm-up: the city's query indices are built on first use
        sim.step(disps[i])
        sim.observations()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.step(disps[n % len(disps)])
        sim.observations()
        n += 1
    return n * sim.num_envs / (time.perf_counter() - t0)


def breakdown(sim: Simulator, slots: int = 20) -> dict[str, float]:
    """Median ms per slot of each stage of ``Simulator.step`` (re-run stage by stage)."""
    disps = displacements(sim)
    out: dict[str, list[float]] = {}

    def tick(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        out.setdefault(name, []).append(1e3 * (t1 - t0))
        return t1

    for i in range(slots):
        t = time.perf_counter()
        moved = sim.move_world(disps[i % len(disps)])
        t = tick("move (UAV + users)", t)
        e, u, k = sim.num_envs, sim.num_uavs, sim.num_users
        uav = torch.cat([sim.uav_xy_m, torch.full_like(sim.uav_xy_m[..., :1], sim.scenario.uav.altitude_m)], -1)  # fmt: skip
        usr = torch.cat([sim.mob.user_xy_m, torch.full_like(sim.mob.user_xy_m[..., :1], sim.scenario.users.height_m)], -1)  # fmt: skip
        los = sim.los_model.los(uav, usr, sim.rng)
        t = tick("LoS", t)
        sample = sim.channel.sample(uav, usr, los, sim.rng)
        t = tick("channel", t)
        serving = sim.association.associate(sample.pathloss_gain, sim.uav_xy_m, sim.mob.user_xy_m)
        served = torch.nn.functional.one_hot(serving, u).permute(0, 2, 1).bool()
        fading = sample.fading_power
        if sim.scenario.channel.csi == "mean":
            fading = torch.ones_like(fading)
        gain = sample.pathloss_gain * fading / sim.noise_psd_w_per_hz
        t = tick("association + gains", t)
        sim.allocator.allocate(gain.reshape(e * u, k), served.reshape(e * u, k), sim.budget)
        t = tick("allocation", t)
        # The rest of a slot (the radio again inside step is not timed twice): reward,
        # record, flags, observations, measured as step minus its radio.
        t0 = time.perf_counter()
        radio = sim.radio(sim.uav_xy_m, sim.mob.user_xy_m, sim.rng)
        t_radio = time.perf_counter() - t0
        t0 = time.perf_counter()
        outcome = sim.outcome(radio, moved)
        reward = sim.reward_model(outcome)
        sim._record(radio, reward, moved)
        sim.slot.add_(1)
        sim.reward_model.terminates(outcome)
        sim.rng.advance()
        t = tick("reward + record", t0)
        sim.observations()
        tick("observations", t)
        out.setdefault("(radio() as a whole)", []).append(1e3 * t_radio)
    return {k: statistics.median(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--allocators", nargs="+", default=["qos_heuristic", "exact"])
    ap.add_argument("--csi", nargs="+", default=["instantaneous", "mean"])
    ap.add_argument("--set", nargs="*", default=[], help="more scenario overrides, key=value")
    ap.add_argument("--profile", action="store_true", help="torch.profiler top operators")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), E = {args.envs}, paper city, "
          f"K = 22, UAVs moving")  # fmt: skip
    rows = []
    for alloc in args.allocators:
        for csi in args.csi:
            sim = make_sim(alloc, csi, args.envs, args.set)
            rate = env_rate(sim, args.seconds)
            parts = breakdown(sim)
            rows.append((alloc, csi, rate, parts))
            if args.profile:
                from torch.profiler import ProfilerActivity, profile

                disps = displacements(sim)
                with profile(activities=[ProfilerActivity.CPU]) as prof:
                    for i in range(10):
                        sim.step(disps[i])
                        sim.observations()
                print(f"--- {alloc}, csi {csi}: top operators over 10 slots")
                print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    width = max(15, *(len(a) + 1 for a in args.allocators))  # ("proportional_fair" is 17)
    print(f"{'allocator':<{width}}{'csi':<15}{'env-steps/s':>12}{'target':>9}{'x target':>9}")
    for alloc, csi, rate, _ in rows:
        tgt = TARGET[csi]
        print(f"{alloc:<{width}}{csi:<15}{rate:>12,.0f}{tgt:>9,}{rate / tgt:>9.2f}")
    names = list(rows[0][3])
    print("\nwhere one slot's time goes [ms per batched slot, median of 20]:")
    print(f"{'stage':<24}" + "".join(f"{a[:8] + '/' + c[:4]:>15}" for a, c, _, _ in rows))
    for name in names:
        print(f"{name:<24}" + "".join(f"{r[3][name]:>15.2f}" for r in rows))
    print("(contended machines: compare within one run; re-measure absolute figures idle)")


if __name__ == "__main__":
    main()
