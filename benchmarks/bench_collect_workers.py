"""PPO training with collection workers against one process, side by side in one run.

Trains the scenario's policy for ``--iterations`` with 1 and with each ``--workers`` count,
alternating for ``--rounds`` rounds (the machine's speed drifts: compare within a round).
Prints per run the collection and update seconds (summed from the training curve), the
end-to-end env-steps/s, the workers' start-up (process spawn, imports, first observations)
and the speed-up of collection over the one-process run of the same round; then checks
that every run trained the same weights, bit for bit (``aeronet.envs.sharded``).

    python benchmarks/bench_collect_workers.py [--workers 2] [--iterations 12] [--rounds 2]
        [--set key=value ...]

Collection workers pay off where the cores do not share what the simulator leans on: on
this project's 2-core VM the two processes slow each other (see the README's Benchmarks).
Nothing else may run beside it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from aeronet.config import load_scenario
from aeronet.train import train_policy

ROOT = Path(__file__).resolve().parents[1]


def one_run(scenario, out: Path, iterations: int, workers: int) -> dict[str, float]:
    t0 = time.perf_counter()
    res = train_policy(
        scenario,
        out,
        iterations=iterations,
        resume=False,
        tensorboard=False,
        collect_workers=workers,
    )
    wall = time.perf_counter() - t0
    collect = sum(r["collect_s"] for r in res.curve)
    update = sum(r["update_s"] for r in res.curve)
    steps = iterations * scenario.train.num_envs * scenario.train.num_steps_per_env
    steps *= scenario.uav.count
    return {
        "collect_s": collect,
        "update_s": update,
        "env_steps_per_s": steps / (collect + update),
        "startup_s": wall - res.wall_s,
        "checkpoint": res.checkpoint,
    }


def same_weights(a: Path, b: Path) -> bool:
    ca, cb = (torch.load(p, weights_only=False) for p in (a, b))
    return all(
        torch.equal(ca[net][k], cb[net][k])
        for net in ("actor_state_dict", "critic_state_dict")
        for k in ca[net]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "scenarios" / "paper.yaml"))
    ap.add_argument("--workers", type=int, nargs="+", default=[2])
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[], help="scenario overrides, key=value")
    args = ap.parse_args()
    sc = load_scenario(args.scenario, args.set)
    print(
        f"torch {torch.__version__}, E = {sc.train.num_envs}, K = {sc.users.num_users}, "
        f"{args.iterations} iterations x {sc.train.num_steps_per_env} steps, "
        f"{sc.train.torch_threads} torch thread(s) per process"
    )
    print(f"{'round':>5} {'workers':>7} {'collect s':>10} {'update s':>9} {'env-steps/s':>12} "
          f"{'start-up s':>10} {'x collect':>9}")  # fmt: skip
    checkpoints = []
    with tempfile.TemporaryDirectory() as tmp:
        for rnd in range(args.rounds):
            base = None
            for w in [1, *args.workers]:
                row = one_run(sc, Path(tmp) / f"r{rnd}w{w}", args.iterations, w)
                checkpoints.append(row["checkpoint"])
                base = base or row["collect_s"]
                print(f"{rnd:>5} {w:>7} {row['collect_s']:>10.1f} {row['update_s']:>9.1f} "
                      f"{row['env_steps_per_s']:>12,.0f} {row['startup_s']:>10.1f} "
                      f"{base / row['collect_s']:>9.2f}")  # fmt: skip
        same = all(same_weights(checkpoints[0], c) for c in checkpoints[1:])
    print(f"every run trained the same weights, bit for bit: {same}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
