"""The look-ahead map's cost per slot: ``Lookahead.scores()`` of ``paper.yaml`` (33 candidate
worlds per UAV, each scored with Algorithm 1), the learned planner's observation and greedy's
decision, against E and K.

The UAV flies random moves of up to half a step from its k-means start, near the users as a
trained policy flies (``bench_env.py`` flies full random steps, where more candidate worlds
never fit and Algorithm 1 runs all its iterations). Prints min and median ms per batched
call over 25 slots, one torch thread.

    python benchmarks/bench_lookahead.py [--envs 1 128 256] [--users 22 50] [--threads 1]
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


def scores_ms(e: int, k: int, slots: int = 25) -> tuple[float, float]:
    """(min, median) ms of one ``scores()`` call at E envs and K users."""
    sc = load_scenario(ROOT / "scenarios" / "paper.yaml", [f"users.num_users={k}"])
    sim = Simulator(sc, num_envs=e)
    sim.reset()
    la = sim.observer.lookahead
    gen = torch.Generator().manual_seed(0)
    times = []
    for i in range(slots + 5):
        step = (torch.rand(e, sim.num_uavs, 2, generator=gen) * 2 - 1) * (0.5 * sim.step_max_m)
        sim.step(step.to(sim.dtype))
        if i >= 5:  # the city's indices are built on first use
            t0 = time.perf_counter()
            la.scores()
            times.append(1e3 * (time.perf_counter() - t0))
    return min(times), statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 128, 256])
    ap.add_argument("--users", type=int, nargs="+", default=[22, 50])
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} thread(s); paper.yaml look-ahead, 33 candidates"
    )
    print(f"{'E':>5} {'K':>4} {'min ms':>8} {'median ms':>10} {'per env, ms':>12}")
    for k in args.users:
        for e in args.envs:
            lo, med = scores_ms(e, k)
            print(f"{e:>5} {k:>4} {lo:>8.1f} {med:>10.1f} {med / e:>12.3f}")
    print("(contended machines: compare within one run; re-measure absolute figures idle)")


if __name__ == "__main__":
    main()
