"""Record the golden traces that ``tests/test_golden_trace.py`` compares against.

Run from the repository root, only when a change of the simulator's numbers is intended (and
say so in the commit): ``python tests/golden/record.py [CASE ...]`` (all cases by default). Each case is a scenario plus
overrides, stepped with seeded pseudo-random displacements; every persistent tensor of every
slot is kept.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

# name -> (scenario file, overrides, num_envs, slots)
# The first cases pin what they were recorded with: eq. (13) observations (the scenarios now add
# the look-ahead map) and, for `paper`/`paper_exact`, the instantaneous CSI that predates
# paper.yaml's default `channel.csi: mean` (issue 11); `*_lookahead` cases record the map.
EQ13 = ("observation.lookahead.enabled=false", "action.mode=displacement", "action.deadzone=0.0")
CASES: dict[str, tuple[str, tuple[str, ...], int, int]] = {
    "paper": ("scenarios/paper.yaml", (*EQ13, "channel.csi=instantaneous"), 3, 25),
    "paper_mean": ("scenarios/paper.yaml", (*EQ13, "channel.csi=mean"), 2, 15),
    "paper_exact": (
        "scenarios/paper.yaml",
        (*EQ13, "channel.csi=instantaneous", "allocation.allocator.name=exact"),
        2,
        15,
    ),
    "paper_statistical": ("scenarios/paper.yaml", (*EQ13, "channel.csi=statistical"), 2, 15),
    "multi_uav": ("scenarios/multi_uav.yaml", (*EQ13, "channel.csi=instantaneous"), 2, 15),
    # recorded with the `equal` stand-in allocator (paper.yaml now scores with its own)
    "paper_lookahead": (
        "scenarios/paper.yaml",
        (
            "channel.csi=instantaneous",
            "observation.lookahead.allocator=equal",
            "observation.lookahead.step_fractions=[0.5,1.0,2.0]",
            "observation.lookahead.pursue_far=false",  # recorded before the option
        ),
        2,
        10,
    ),
    "multi_uav_lookahead": (
        "scenarios/multi_uav.yaml",
        (
            "channel.csi=instantaneous",
            "observation.lookahead.allocator=equal",
            "observation.lookahead.step_fractions=[1.0,2.0]",
            "observation.lookahead.pursue_far=false",  # recorded before the option
        ),
        1,
        6,
    ),
    # the shipped scenarios as they are (look-ahead scored with the scenario's own allocator,
    # the far rings pursued): recorded before issue 13's look-ahead speed-ups of session 6
    "paper_shipped": ("scenarios/paper.yaml", (), 4, 16),
    "paper_fading_shipped": ("scenarios/paper_fading.yaml", (), 3, 12),
    "paper_shipped_exact": ("scenarios/paper.yaml", ("allocation.allocator.name=exact",), 2, 8),
    "multi_uav_shipped": ("scenarios/multi_uav.yaml", (), 2, 8),
}
#: Fields recorded only for the cases that have them (added after the first recordings).
CASE_FIELDS: dict[str, tuple[str, ...]] = {"paper_statistical": ("planned_rate_bps", "outage")}


def run_case(
    scenario: str,
    overrides: tuple[str, ...],
    num_envs: int,
    slots: int,
    extra_fields: tuple[str, ...] = (),
) -> dict:
    """Step ``num_envs`` worlds for ``slots`` slots; return ``{field: (T, ...) array}``."""
    from aeronet.core.simulator import Simulator

    torch.manual_seed(0)
    sim = Simulator.from_scenario(ROOT / scenario, num_envs=num_envs, overrides=overrides)
    gen = torch.Generator().manual_seed(1234)
    out: dict[str, list[np.ndarray]] = {}

    def keep(name: str, x: torch.Tensor) -> None:
        out.setdefault(name, []).append(x.detach().cpu().numpy().copy())

    keep("uav_xy_m", sim.uav_xy_m)
    keep("user_xy_m", sim.mob.user_xy_m)
    keep("observation", sim.observations())
    for _ in range(slots):
        step = (torch.rand((num_envs, sim.num_uavs, 2), generator=gen) * 2 - 1) * sim.step_max_m
        res = sim.step(step.to(sim.dtype))
        keep("uav_xy_m", sim.uav_xy_m)
        keep("user_xy_m", sim.mob.user_xy_m)
        keep("user_group", sim.mob.user_group)
        keep("observation", sim.observations())
        keep("terminated", res.terminated)
        keep("truncated", res.truncated)
        for f in (
            "los",
            "pathloss_gain",
            "fading_power",
            "serving_uav",
            "bandwidth_hz",
            "power_w",
            "slack_bps",
            "rate_bps",
            "feasible",
            "reward",
            "displacement_m",
            *extra_fields,
        ):
            keep(f, getattr(sim.record, f))
    return {k: np.stack(v) for k, v in out.items()}


def main(only: list[str]) -> int:
    """Record every case, or only the named ones (``python tests/golden/record.py NAME``)."""
    for name, (scenario, overrides, e, t) in CASES.items():
        if only and name not in only:
            continue
        arrays = run_case(scenario, overrides, e, t, CASE_FIELDS.get(name, ()))
        np.savez_compressed(HERE / f"{name}.npz", **arrays)
        print(f"{name}: {len(arrays)} fields, {t} slots x {e} envs")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main(sys.argv[1:]))
