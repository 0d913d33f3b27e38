"""Build a scenario's batched simulator from Python and fly it with a baseline planner.

python examples/01_step_a_scenario.py
"""

from __future__ import annotations

import torch

import aeronet
from aeronet.planners.base import make_planner

scenario = aeronet.load_scenario("scenarios/paper.yaml", ["world.horizon_slots=30"])
sim = aeronet.make_simulator(scenario, num_envs=4)  # 4 worlds stepped together
sim.reset(seeds=torch.tensor([1, 2, 3, 4]))
planner = make_planner("centroid", sim)

for slot in range(scenario.world.horizon_slots):
    result = sim.step(planner.act())  # displacements (E, U, 2) in metres
    m = sim.metrics()  # per-env metrics of this slot
    if slot % 10 == 0:
        print(
            f"slot {slot:3d}: sum rate {m['sum_rate_bps'].mean() / 1e6:6.1f} Mbps, "
            f"Jain {m['jain'].mean():.3f}, infeasible {m['infeasible'].mean():.2f}, "
            f"reward {result.reward.mean():.2f}"
        )
print("UAV positions [m]:", sim.uav_xy_m[:, 0].tolist())
