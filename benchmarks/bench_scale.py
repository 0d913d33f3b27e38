"""How cost grows: world-steps/s and env-steps/s against E and against K, side by side.

- world-step: mobility + LoS + channel (``bench_world.world_step``, no allocator);
- env-step: the full ``Simulator.step`` with the scenario's allocator + observations (as
  training collects them), UAVs moving.

Two sweeps on the paper scenario: E in ``--envs`` (default 64 ... 16384) at K = 22, and K in
``--users`` (default 22, 60, 200; 3 groups of 4, the rest individuals) at E = ``--k-envs``.
Each row also prints the time per batched step and its growth against the previous row
(ideal batching: time x E-ratio; flat per-env cost). ``--train`` adds PPO env-steps/s
(collection + update, ``train_policy`` for ``--iterations`` iterations) per row.

    python benchmarks/bench_scale.py [--threads 2] [--seconds 2] [--envs 64 256 1024 4096 16384]
        [--users 22 60 200] [--k-envs 1024] [--set key=value ...] [--train] [--device cpu]

On a GPU machine pass ``--device cuda`` (every tensor follows the scenario's device).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_world import world_step  # noqa: E402


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed_rate(fn, seconds: float, device: torch.device) -> float:
    """Calls/s of ``fn`` after 3 warm-up calls, for about ``seconds`` (at least 3 calls)."""
    for _ in range(3):
        fn()
    sync(device)
    n, t0 = 0, time.perf_counter()
    while n < 3 or time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    sync(device)
    return n / (time.perf_counter() - t0)


def measure(scenario, e: int, seconds: float, train: bool, iterations: int) -> dict[str, float]:
    sim = Simulator(scenario, num_envs=e)
    gen = torch.Generator().manual_seed(0)
    disps = [
        ((torch.rand(e, sim.num_uavs, 2, generator=gen) * 2 - 1) * sim.step_max_m).to(sim.device)
        for _ in range(8)
    ]
    i = [0]

    def world() -> None:
        world_step(sim, disps[i[0] % 8])
        i[0] += 1

    def env() -> None:
        sim.step(disps[i[0] % 8])
        sim.observations()
        i[0] += 1

    out = {
        "world": timed_rate(world, seconds, sim.device) * e,
        "env": timed_rate(env, seconds, sim.device) * e,
    }
    if train:
        with tempfile.TemporaryDirectory() as tmp:
            res = train_policy_quiet(scenario, tmp, iterations, e)
        out["train"] = iterations * e * scenario.train.num_steps_per_env / res.wall_s
    return out


def train_policy_quiet(scenario, out_dir: str, iterations: int, e: int):
    from aeronet.train import train_policy

    return train_policy(scenario, out_dir, iterations=iterations, num_envs=e)


def users_overrides(k: int) -> list[str]:
    return [f"users.num_users={k}", "users.num_groups=3", "users.group_size=4"]


def table(title: str, key: str, rows: list[tuple[int, int, dict]], train: bool) -> None:
    print(f"\n{title}")
    head = (
        f"{key:>6} {'world-steps/s':>14} {'ms/batched':>11} {'env-steps/s':>12} {'ms/batched':>11}"
    )
    head += f" {'env growth':>11}" + (f" {'PPO env-steps/s':>16}" if train else "")
    print(head)
    prev = None
    for value, e, r in rows:
        ms_w, ms_e = 1e3 * e / r["world"], 1e3 * e / r["env"]
        growth = f"{ms_e / prev:>10.2f}x" if prev else f"{'-':>11}"
        line = f"{value:>6} {r['world']:>14,.0f} {ms_w:>11.2f} {r['env']:>12,.0f} {ms_e:>11.2f} {growth}"
        if train:
            line += f" {r['train']:>16,.0f}"
        print(line)
        prev = ms_e


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--envs", type=int, nargs="+", default=[64, 256, 1024, 4096, 16384])
    ap.add_argument("--users", type=int, nargs="+", default=[22, 60, 200])
    ap.add_argument("--k-envs", type=int, default=1024, help="E of the K sweep")
    ap.add_argument("--set", nargs="*", default=[], help="scenario overrides, key=value")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--train", action="store_true", help="also PPO env-steps/s per row")
    ap.add_argument("--iterations", type=int, default=2, help="PPO iterations per --train row")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    base = load_scenario(ROOT / "scenarios" / "paper.yaml", [f"device={args.device}", *args.set])
    print(f"torch {torch.__version__}, {args.threads} threads, device {args.device}, "
          f"allocator {base.allocation.allocator.name}, csi {base.channel.csi}")  # fmt: skip
    rows = [(e, e, measure(base, e, args.seconds, args.train, args.iterations)) for e in args.envs]
    table("against E (K = 22):", "E", rows, args.train)
    rows = []
    for k in args.users:
        scenario = load_scenario(base, users_overrides(k))
        rows.append((k, args.k_envs, measure(scenario, args.k_envs, args.seconds, args.train, args.iterations)))  # fmt: skip
    table(f"against K (E = {args.k_envs}):", "K", rows, args.train)
    print("\n(growth: this row's ms per batched step over the previous row's; contended machines:"
          " compare within one run, re-measure absolute figures idle)")  # fmt: skip


if __name__ == "__main__":
    main()
