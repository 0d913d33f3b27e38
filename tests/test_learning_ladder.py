"""The learning ladder: PPO must learn the easy tasks quickly before the paper's is judged.

Rung 1 (`scenarios/sanity_fly_to_point.yaml`): fly to a fixed point, observing eq. (13). Rung 2
(`test_train.py`): the paper's reward on a tiny world, against the hover baseline.
"""

from __future__ import annotations

import numpy as np

from aeronet.config import load_scenario
from aeronet.experiments.evaluate import rollout
from aeronet.train import train_policy
from tests.conftest import ROOT


def test_ppo_learns_to_fly_to_a_point_in_a_few_dozen_iterations(tmp_path):
    sc = load_scenario(ROOT / "scenarios" / "sanity_fly_to_point.yaml")
    res = train_policy(sc, tmp_path / "p", tensorboard=False)
    seeds = list(range(500, 516))
    target = np.array(sc.reward.params["target_m"])

    def final_distance(planner: str, **params: str) -> float:
        ro = rollout(sc, planner, seeds, planner_params=params or None)
        xy = ro.arrays["uav_xy"][:, -10:, 0]  # (S, 10, 2): the last 10 slots, UAV 0
        return float(np.linalg.norm(xy - target, axis=-1).mean())

    ppo = final_distance("ppo", policy_path=str(res.policy))
    rand = final_distance("random")
    # 40 slots at 16 m/s reach any point of the 300 m square; random stays ~150 m away.
    assert rand > 80.0
    assert ppo < 25.0, f"PPO ends {ppo:.1f} m from the target (random: {rand:.1f} m)"
