"""Multi-UAV association: which UAV serves each user, checked against the test's own oracles.

In a simulation: ``strongest_gain`` serves every user from the UAV of largest recorded
large-scale gain, ``nearest`` from the horizontally nearest UAV (distances computed here). Then
one hand-built two-UAV case per rule where the two rules disagree, so a rule that picks the
weakest (or farthest) UAV, or one rule standing in for the other, fails.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from aeronet.core.simulator import Simulator
from aeronet.registry import get_plugin

ROOT = Path(__file__).resolve().parents[1]
MULTI = ROOT / "scenarios" / "multi_uav.yaml"
SHORT = ["world.horizon_slots=20", "train.num_envs=4"]


def run_multi(rule: str, slots: int = 6, num_envs: int = 3):
    sim = Simulator.from_scenario(
        MULTI, num_envs=num_envs, overrides=[*SHORT, f"uav.association={{name: {rule}}}"]
    )
    g = torch.Generator().manual_seed(3)
    for _ in range(slots):
        # UAVs wander so that the serving UAV of many users changes during the run.
        sim.step((torch.rand((num_envs, sim.num_uavs, 2), generator=g) - 0.5) * 40.0)
        yield sim


def test_strongest_gain_serves_from_the_largest_recorded_gain() -> None:
    changed = 0
    first = None
    for sim in run_multi("strongest_gain"):
        rec = sim.record
        gain = rec.pathloss_gain.double()  # (E, U, K)
        serving = rec.serving_uav
        chosen = torch.gather(gain, 1, serving[:, None]).squeeze(1)  # (E, K)
        assert bool((chosen >= gain.max(1).values).all())
        assert torch.equal(serving, gain.argmax(1))
        # Each user is allocated by its serving UAV only: per-user rates come from one cell.
        assert bool((rec.rate_bps > 0).float().mean() > 0.9)
        first = serving.clone() if first is None else first
        changed += int((serving != first).sum())
    # The UAVs share the users (every UAV serves someone) and the serving UAV is not constant.
    for u in range(sim.num_uavs):
        assert bool((serving == u).any(1).all()), u
    assert changed > 0


def test_nearest_serves_from_the_nearest_uav() -> None:
    for sim in run_multi("nearest"):
        uav, users = sim.uav_xy_m.double(), sim.mob.user_xy_m.double()  # positions of this slot
        d = torch.sqrt(((uav[:, :, None, :] - users[:, None, :, :]) ** 2).sum(-1))  # (E, U, K)
        serving = sim.record.serving_uav
        chosen = torch.gather(d, 1, serving[:, None]).squeeze(1)
        assert bool((chosen <= d.min(1).values + 1e-4).all())
    for u in range(sim.num_uavs):
        assert bool((serving == u).any(1).all()), u


# Two UAVs, three users. UAV 0 at the origin, UAV 1 at (100, 0). User 0 stands next to UAV 1
# but its link to UAV 1 is shadowed (low gain); user 1 is nearest UAV 0 and strongest there;
# user 2 is nearest UAV 1 and strongest there.
UAV_XY = torch.tensor([[[0.0, 0.0], [100.0, 0.0]]], dtype=torch.float64)
USER_XY = torch.tensor([[[90.0, 0.0], [10.0, 5.0], [80.0, -5.0]]], dtype=torch.float64)
GAIN = torch.tensor([[[3e-9, 8e-8, 1e-10], [1e-10, 1e-9, 6e-8]]], dtype=torch.float64)


@pytest.mark.parametrize(
    ("rule", "expected"), [("strongest_gain", [0, 0, 1]), ("nearest", [1, 0, 1])]
)
def test_two_uavs_by_hand(rule: str, expected: list[int]) -> None:
    cls = get_plugin("association", rule)
    plugin = cls(cls.Params(), None)
    got = plugin.associate(GAIN, UAV_XY, USER_XY)
    assert got.dtype == torch.int64 and got.shape == (1, 3)
    assert got.tolist() == [expected]
    # Swapping the two UAVs swaps the answer.
    swapped = plugin.associate(GAIN.flip(1), UAV_XY.flip(1), USER_XY)
    assert swapped.tolist() == [[1 - i for i in expected]]


def test_nearest_uses_both_coordinates() -> None:
    """A user at (50, 40) is nearer UAV 1 at (50, 60) than UAV 0 at (20, 40) although UAV 0 is
    level with it: the rule measures Euclidean distance, not one axis."""
    cls = get_plugin("association", "nearest")
    uav = torch.tensor([[[20.0, 40.0], [50.0, 60.0]]])
    user = torch.tensor([[[50.0, 40.0], [21.0, 10.0]]])
    got = cls(cls.Params(), None).associate(torch.ones(1, 2, 2), uav, user)
    assert got.tolist() == [[1, 0]]


def test_strongest_gain_breaks_ties_to_the_lowest_index() -> None:
    cls = get_plugin("association", "strongest_gain")
    gain = torch.tensor([[[2e-9, 1e-9], [2e-9, 3e-9], [1e-9, 3e-9]]])
    got = cls(cls.Params(), None).associate(gain, torch.zeros(1, 3, 2), torch.zeros(1, 2, 2))
    assert got.tolist() == [[0, 1]]


@pytest.mark.parametrize("rule", ["strongest_gain", "nearest"])
def test_the_rules_keep_their_params(rule: str) -> None:
    cls = get_plugin("association", rule)
    p = cls.Params()
    assert cls(p, None).params is p
    assert cls(None, None).params == cls.Params()
