"""A sweep (altitude x v_max x planners) on serial, local and ray, side by side.

    python benchmarks/bench_sweep.py [--seeds 2] [--horizon 40] [--workers 2]
                                     [--planners greedy_far greedy]

Each cell runs with one torch thread; the local pool and Ray use one worker per core. The
ratios are wall-time speed-ups over the serial run with every cell alone (``joint_envs = 0``),
in this process; the other executors join each grid point's planners into one rollout (joint
cells: one look-ahead map per slot for ``greedy_far`` and ``greedy``). Every row must print
the same result table hash.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

from aeronet.config import load_scenario
from aeronet.experiments.executor import Cell, make_executor

ROOT = Path(__file__).resolve().parents[1]


def sweep(seeds: int, horizon: int, planners: list[str]) -> list[Cell]:
    base = load_scenario(ROOT / "scenarios" / "paper.yaml", [f"world.horizon_slots={horizon}"])
    cells = []
    for h in (50, 100, 150, 200):
        for v in (5, 10, 20, 30):
            s = load_scenario(base, [f"uav.altitude_m={h}", f"uav.speed_max_mps={v}"])
            cells += [
                Cell(
                    "bench",
                    {"altitude_m": h, "speed_mps": v, "planner": planner},
                    s.to_dict(),
                    {"name": planner, "params": {}},
                    tuple(range(10_000, 10_000 + seeds)),
                )
                for planner in planners
            ]
    return cells


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--horizon", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--planners", nargs="+", default=["greedy_far", "greedy"])
    args = ap.parse_args()
    cells = sweep(args.seeds, args.horizon, args.planners)
    results = {}
    for name in ("alone", "serial", "local", "ray"):
        try:
            ex = make_executor("serial" if name == "alone" else name, workers=args.workers)
        except Exception as exc:  # ray not installed
            print(f"{name:>7}: skipped ({exc})")
            continue
        if name == "alone":
            ex.joint_envs = 0  # every cell its own rollout
        t0 = time.perf_counter()
        rows = ex.map(cells)
        wall = time.perf_counter() - t0
        ex.close()
        digest = hashlib.sha256(json.dumps([r["summary"] for r in rows]).encode()).hexdigest()[:12]
        results[name] = (wall, digest)
    base = results["alone"][0]
    print(
        f"{len(cells)} cells (16 grid points x {', '.join(args.planners)}) x {args.seeds} seeds"
        f" x {args.horizon} slots; 'alone': serial, every cell its own rollout"
    )
    print(f"{'executor':>9} {'wall [s]':>9} {'speed-up':>9} {'table hash':>12}")
    for name, (wall, digest) in results.items():
        print(f"{name:>9} {wall:>9.1f} {base / wall:>9.2f} {digest:>12}")


if __name__ == "__main__":
    main()
