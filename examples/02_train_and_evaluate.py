"""Train a PPO planner on a small budget, then compare it with the baselines on held-out seeds.

python examples/02_train_and_evaluate.py
"""

from __future__ import annotations

import aeronet
from aeronet.experiments.evaluate import rollout, summarize
from aeronet.train import train_policy

scenario = aeronet.load_scenario(
    "scenarios/paper.yaml", ["train.iterations=20", "train.num_envs=64", "world.horizon_slots=60"]
)
result = train_policy(
    scenario,
    "runs/example_policy",
    progress=lambda row: print(
        f"it {row['iteration']}/{row['total']} reward {row['slot_reward']:.2f}"
    ),
)
print(f"trained in {result.wall_s:.0f} s -> {result.policy}")

seeds = range(10_000, 10_008)  # held out: training never uses these
for name in ("ppo", "kmeans_hover", "centroid", "greedy", "random"):
    params = {"policy_path": str(result.policy)} if name == "ppo" else {}
    s = summarize(rollout(scenario, name, seeds, planner_params=params))
    print(
        f"{name:>13}: reward {s['mean_reward']:7.3f}  sum rate {s['mean_sum_rate_mbps']:6.1f} Mbps"
    )
