"""The learned planner against its baselines, over several training seeds, paired over seeds.

For each training seed, PPO is trained on the scenario (its own ``observation`` section: by
default eq. (13) plus the one-step look-ahead map) and, with ``--eq13``, a second PPO on eq. (13)
alone; then every planner flies the same held-out evaluation seeds. Printed side by side:

- mean reward per slot of each planner (mean and spread over the training seeds for PPO);
- PPO - greedy per evaluation seed (paired), its mean and 95 % confidence interval, pooled
  over training seeds (seed-level means; the CI is a t-interval over the evaluation seeds);
- the headroom share ``(ppo - hover) / (greedy - hover)``;
- training wall time, training env-steps/s and PPO's update time per iteration;
- the cost of one decision per UAV and slot for ppo and greedy, batched at E = 100 and E = 1.

    python benchmarks/bench_learning.py scenarios/paper.yaml --train-seeds 0 1 2 --eq13
    python benchmarks/bench_learning.py scenarios/paper.yaml --set channel.csi=instantaneous

Nothing else may run beside it (2 cores: a second busy process slows torch 10-26x).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from aeronet.config import load_scenario, with_overrides
from aeronet.core.simulator import Simulator
from aeronet.experiments.evaluate import rollout
from aeronet.experiments.paired import headroom_share, paired_difference, per_seed_reward
from aeronet.planners.base import make_planner
from aeronet.planners.ppo import EQ13_OVERRIDES
from aeronet.train import train_policy


def per_seed(scenario, planner: str, seeds: list[int], **params) -> np.ndarray:
    """``(S,)`` mean reward per slot (summed over UAVs) of each evaluation episode."""
    ro = rollout(scenario, planner, seeds, num_envs=min(100, len(seeds)), planner_params=params)
    return per_seed_reward(ro)


def decision_cost_ms(scenario, planner: str, num_envs: int, repeats: int, **params) -> float:
    """Milliseconds per decision per UAV and slot, batched over ``num_envs`` worlds."""
    sim = Simulator(scenario, num_envs=num_envs)
    agent = make_planner(planner, sim, **params)
    with torch.no_grad():
        sim.step(agent.act())
        t = time.perf_counter()
        for _ in range(repeats):
            agent.act()
        dt = (time.perf_counter() - t) / repeats
    return dt * 1e3 / (num_envs * sim.num_uavs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=None, help="default: the scenario's")
    ap.add_argument("--num-envs", type=int, default=None, help="default: the scenario's")
    ap.add_argument("--eval-seeds", type=int, default=None, help="default: the scenario's")
    ap.add_argument("--eq13", action="store_true", help="also train and fly ppo_eq13")
    ap.add_argument(
        "--eq13-only", action="store_true", help="train and fly ppo_eq13 alone (not ppo)"
    )
    ap.add_argument(
        "--baselines",
        nargs="*",
        default=["greedy_far"],
        help="further baseline planners, each paired with greedy and with ppo",
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="policies folder (default: temp)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    base = load_scenario(args.scenario, args.overrides)
    ev = base.evaluation
    n_eval = args.eval_seeds or ev.num_seeds
    seeds = list(range(ev.seed_start, ev.seed_start + n_eval))
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_learning_"))
    print(f"scenario {base.name} {args.overrides}: {len(seeds)} evaluation seeds", flush=True)

    rows: dict[str, list[np.ndarray]] = {"ppo": [], "ppo_eq13": []}
    train_info: dict[str, list[dict]] = {"ppo": [], "ppo_eq13": []}
    policies: dict[str, list[Path]] = {"ppo": [], "ppo_eq13": []}
    variants = [] if args.eq13_only else [("ppo", [])]
    if args.eq13 or args.eq13_only:
        variants.append(("ppo_eq13", list(EQ13_OVERRIDES)))
    for name, extra in variants:
        for ts in args.train_seeds:
            sc = with_overrides(base, [*extra, f"train.seed={ts}"])
            t = time.time()
            res = train_policy(
                sc,
                out / f"{name}_seed{ts}",
                iterations=args.iterations,
                num_envs=args.num_envs,
                resume=False,
            )
            wall = time.time() - t
            curve = res.curve
            steps = sum(r["env_steps_per_s"] * r["iteration_s"] for r in curve)
            info = {
                "train_seed": ts,
                "wall_s": wall,
                "iterations": len(curve),
                "env_steps_per_s": steps / max(sum(r["iteration_s"] for r in curve), 1e-9),
                "collect_s_per_it": statistics.mean(r["collect_s"] for r in curve),
                "update_s_per_it": statistics.mean(r["update_s"] for r in curve),
                "final_action_std": curve[-1]["action_std"],
                "selected_iteration": res.selected_iteration,
            }
            train_info[name].append(info)
            policies[name].append(res.policy)
            rows[name].append(per_seed(base, name, seeds, policy_path=str(res.policy)))
            print(
                f"  trained {name} seed {ts}: {wall:.0f} s, {info['env_steps_per_s']:.0f} "
                f"env-steps/s, update {info['update_s_per_it'] * 1e3:.0f} ms/it, "
                f"reward/slot {rows[name][-1].mean():.4f} (kept iteration {res.selected_iteration})",
                flush=True,
            )
    names = dict.fromkeys(["kmeans_hover", "greedy", *args.baselines])
    base_rows = {p: per_seed(base, p, seeds) for p in names}
    hover, greedy = base_rows["kmeans_hover"], base_rows["greedy"]

    print(
        "\nplanner          reward/slot (mean over eval seeds; PPO: mean +- std over training seeds)"
    )
    summary: dict[str, dict] = {}
    for name in ("ppo", "ppo_eq13"):
        if not rows[name]:
            continue
        means = [float(r.mean()) for r in rows[name]]
        pooled = np.mean(np.stack(rows[name]), 0)  # (S,) averaged over training seeds
        d, half = paired_difference(pooled, greedy)
        per_seed_ci = [paired_difference(r, greedy) for r in rows[name]]
        head = [headroom_share(m, float(hover.mean()), float(greedy.mean())) for m in means]
        spread = statistics.stdev(means) if len(means) > 1 else 0.0
        summary[name] = {
            "reward_per_slot": means,
            "headroom_share": head,
            "minus_greedy": d,
            "minus_greedy_ci95": half,
            "minus_greedy_per_training_seed": per_seed_ci,
            "training": train_info[name],
        }
        print(
            f"{name:14s}   {statistics.mean(means):.4f} +- {spread:.4f}   "
            f"headroom {statistics.mean(head):.3f} (per seed {', '.join(f'{h:.3f}' for h in head)})"
            f"   vs greedy {d:+.4f} +- {half:.4f} (95 % CI, paired)"
        )
    for p, r in base_rows.items():
        summary[p] = {"reward_per_slot": float(r.mean())}
        line = f"{p:14s}   {r.mean():.4f}"
        if p not in ("kmeans_hover", "greedy"):
            d, half = paired_difference(r, greedy)
            summary[p].update(minus_greedy=d, minus_greedy_ci95=half)
            line += f"   vs greedy {d:+.4f} +- {half:.4f}"
            if rows["ppo"]:
                dp, hp = paired_difference(np.mean(np.stack(rows["ppo"]), 0), r)
                summary["ppo"][f"minus_{p}"], summary["ppo"][f"minus_{p}_ci95"] = dp, hp
                line += f"   ppo - {p} {dp:+.4f} +- {hp:.4f}"
        print(line)

    print("\ndecision cost per UAV and slot [ms] (CPU, batched)")
    cost: dict[str, dict[int, float]] = {}
    costed = [(n, {"policy_path": str(policies[n][0])}) for n in ("ppo", "ppo_eq13") if policies[n]]
    for name, params in [*costed[:1], ("greedy", {}), *costed[1:]]:
        cost[name] = {
            e: decision_cost_ms(base, name, e, 20 if e == 1 else 5, **params) for e in (100, 1)
        }
        print(f"{name:14s}   E=100 {cost[name][100]:.3f}   E=1 {cost[name][1]:.3f}")
    summary["decision_cost_ms"] = cost
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
