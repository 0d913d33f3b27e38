"""The batched simulator: determinism, batch independence, masked resets, motion bounds."""

from __future__ import annotations

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.errors import DeviceError
from tests.conftest import SCENARIOS

SHORT = ["world.horizon_slots=12"]


def run(sim: Simulator, seeds: list[int], slots: int = 10) -> dict[str, torch.Tensor]:
    sim.reset(seeds=torch.tensor(seeds))
    g = torch.Generator().manual_seed(1)
    out = {"uav": [], "users": [], "rate": [], "group": [], "reward": []}
    for _ in range(slots):
        # The same action sequence in every env: a fixed pseudo-random walk.
        a = (torch.rand((1, sim.num_uavs, 2), generator=g) - 0.5) * 40
        sim.step(a.expand(sim.num_envs, -1, -1))
        out["uav"].append(sim.uav_xy_m.clone())
        out["users"].append(sim.mob.user_xy_m.clone())
        out["rate"].append(sim.record.rate_bps.clone())
        out["group"].append(sim.mob.user_group.clone())
        out["reward"].append(sim.record.reward.clone())
    return {k: torch.stack(v, 1) for k, v in out.items()}


@pytest.fixture(scope="module")
def paper():
    return load_scenario(SCENARIOS[0].parent / "paper.yaml", SHORT)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_scenario_loads_builds_and_steps(path):
    s = load_scenario(path, SHORT)
    sim = Simulator(s, num_envs=2)
    for _ in range(3):
        res = sim.step(torch.zeros((2, sim.num_uavs, 2)))
    assert res.reward.shape == (2, sim.num_uavs) and torch.isfinite(res.reward).all()
    assert torch.isfinite(sim.record.rate_bps).all()


def test_same_seed_same_trajectory_bit_for_bit(paper):
    a = run(Simulator(paper, num_envs=2), [3, 4])
    b = run(Simulator(paper, num_envs=2), [3, 4])
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_env_trajectory_does_not_depend_on_other_envs(paper):
    small = run(Simulator(paper, num_envs=1), [7])
    big = run(Simulator(paper, num_envs=4), [1, 2, 7, 9])
    for k in small:
        assert torch.equal(small[k][0], big[k][2]), k


def test_masked_reset_touches_only_masked_envs(paper):
    sim = Simulator(paper, num_envs=3)
    sim.reset(seeds=torch.tensor([1, 2, 3]))
    for _ in range(4):
        sim.step(torch.full((3, 1, 2), 5.0))
    before = (sim.uav_xy_m.clone(), sim.mob.user_xy_m.clone(), sim.slot.clone())
    mask = torch.tensor([False, True, False])
    sim.reset(mask=mask, seeds=torch.tensor([0, 2, 0]))
    assert torch.equal(sim.uav_xy_m[~mask], before[0][~mask])
    assert torch.equal(sim.mob.user_xy_m[~mask], before[1][~mask])
    assert sim.slot.tolist() == [4, 0, 4]
    # The reset env restarts exactly as a fresh episode of seed 2 does.
    fresh = Simulator(paper, num_envs=1)
    fresh.reset(seeds=torch.tensor([2]))
    assert torch.equal(sim.mob.user_xy_m[1], fresh.mob.user_xy_m[0])
    assert torch.equal(sim.uav_xy_m[1], fresh.uav_xy_m[0])


def test_uav_speed_bound_and_area(paper):
    sim = Simulator(paper, num_envs=8)
    step_max = sim.step_max_m
    for _ in range(10):
        old = sim.uav_xy_m.clone()
        sim.step(torch.randn((8, 1, 2)) * 100)  # far beyond v_max: clipped
        moved = (sim.uav_xy_m - old).norm(dim=-1)
        assert (moved <= step_max * (1 + 1e-5)).all()
        assert ((sim.uav_xy_m >= 0) & (sim.uav_xy_m <= 300)).all()
        assert not sim.city.contains(sim.mob.user_xy_m).any()


def test_allocation_respects_budgets(paper):
    sim = Simulator(paper, num_envs=4)
    for _ in range(5):
        sim.step(torch.zeros((4, 1, 2)))
        r = sim.record
        assert (r.bandwidth_hz.sum(-1) <= sim.budget.bandwidth_hz * (1 + 1e-5)).all()
        assert (r.power_w.sum(-1) <= sim.budget.power_w * (1 + 1e-5)).all()
        assert (r.rate_bps.sum(-1) <= sim.budget.fronthaul_bps * (1 + 1e-4)).all()


def test_cuda_request_on_a_cpu_machine_is_one_clear_error(paper):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(DeviceError, match="CUDA is not available"):
        Simulator(paper, num_envs=1, device="cuda")


def test_multi_uav_cells_budgets_association_and_separation():
    s = load_scenario(SCENARIOS[0].parent / "multi_uav.yaml", SHORT)
    sim = Simulator(s, num_envs=3)
    sep = s.uav.min_separation_m
    for _ in range(8):
        old = sim.uav_xy_m.clone()
        d_old = torch.cdist(old, old)
        sim.step(torch.randn((3, 3, 2)) * 20)
        r = sim.record
        serving = r.serving_uav  # (E,K): exactly one UAV per user
        assert ((serving >= 0) & (serving < 3)).all()
        for u in range(3):  # each UAV's own budgets over its own users
            mine = (serving == u).to(r.bandwidth_hz.dtype)
            assert (
                (r.bandwidth_hz * mine).sum(-1) <= s.allocation.bandwidth_max_hz * (1 + 1e-5)
            ).all()
            assert ((r.power_w * mine).sum(-1) <= s.allocation.power_max_w * (1 + 1e-5)).all()
            assert ((r.rate_bps * mine).sum(-1) <= s.allocation.fronthaul_bps * (1 + 1e-4)).all()
        d = torch.cdist(sim.uav_xy_m, sim.uav_xy_m) + torch.eye(3) * 1e9
        # Separation: never closer than min_separation_m unless they already were (and then
        # not closer than before).
        assert ((d >= sep - 1e-4) | (d >= d_old - 1e-4)).all()
